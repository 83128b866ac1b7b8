"""The conditioned RGB-D LACO's fast state query: ``prob`` / ``prob_and_grad`` within 1e-4 of
:meth:`lapp_model.rgbd.network.RgbdLacoNetwork.state_logits`, several times faster.

Why. A planner conditions once and then asks for thousands of states. The exact collision head
(step 3 of :mod:`lapp_model.rgbd.network`) compares every link point with every kept scene point
at every radius and lets autograd differentiate each of those ``R x link points x points``
sigmoids: the profile on 2 cores is ~80 % soft counts (the ``(P, N) @ (N, 2)`` products, the
sigmoids and their backward), ~10 % the head MLP. This module keeps the head (the same modules,
the same weights) and computes the counts differently:

1. **What does not depend on the state** is taken once per conditioned frame (:class:`FastQuery`):
   the kept points and their two weights, ``exp(-r / s)`` per radius, the cutoff below.
2. **Only the pairs within reach count.** A pair farther apart than the cutoff ``d_c`` is dropped
   (its proximity is not computed); the pairs within are found from one product without autograd,
   after the link points outside the points' box grown by ``d_c`` are set aside. With ``near_points``
   (when the exact path applies it) the pairs are the exact path's nearest ones that lie within
   ``d_c``: the dropped ones are still past ``d_c``, so the bound below is unchanged. A pair is
   summed into its link point's counts by one sparse (CSR) product, not a scatter.
3. **One exponential per pair, not one sigmoid per radius**: ``sigmoid((r - d) / s) =
   1 / (1 + exp(d / s) exp(-r / s))``; ``d < d_c`` keeps ``exp(d / s)`` finite in float32.
4. **An analytic backward of the counts** (:class:`_SoftCounts`): ``d sigmoid / d d = -sigma
   (1 - sigma) / s`` and ``d d / d l = (l - p) / d``, summed per link point by one sparse product;
   autograd still runs through the head (the exact path's modules); from the link points to the
   joints the revolute-joint Jacobian takes over (:mod:`lapp_model.rgbd.link_jacobian`).
5. **The link points fixed above the base** (5 of the xArm7's 29) are counted once per frame.

The bound behind the cutoff (why 1e-4 holds). Let ``W = sum_i w_y(i)`` (``w_y_l <= w_y``),
``r* = max(radii)``, ``s`` the softness. For a dropped pair, ``d >= d_c``, so each radius's
term is ``w sigmoid((r - d) / s) <= w exp(-(d_c - r*) / s)``; a count loses at most
``delta = W exp(-(d_c - r*) / s)``. ``log1p`` is 1-Lipschitz on counts >= 0, so each of the
``2R`` count features of a link point moves by at most ``delta``, its feature vector by at most
``sqrt(2R) delta`` (2-norm). The head MLP is ``L``-Lipschitz in the 2-norm with ``L`` the product
of its linear layers' spectral norms times ``max GELU' = 1.1290`` per GELU (:func:`head_lipschitz`),
so a link point's ``y_l`` logit moves by at most ``L sqrt(2R) delta``; the log-sum-exp over link
points moves by at most the largest of its inputs' moves, and ``sigmoid`` by at most a quarter of
its input's: ``|p_fast - p_exact| <= L sqrt(2R) W exp(-(d_c - r*) / s) / 4``. :class:`FastQuery`
sets ``d_c = r* + s ln(L sqrt(2R) W / (4 tol))`` (never under ``r* + 6 s``) for ``tol`` = half the
1e-4 (the other half is left to float32 rounding, ~1e-6), so the bound holds for every state;
tests/lapp_model/test_rgbd_fast_query.py checks it against the exact path, gradients included.
The gradient's neglected part is the dropped pairs' ``w sigma (1 - sigma) / s``, of the same
exponentially small order (not bounded here: the test compares it).

Training never comes here: :meth:`RgbdLacoNetwork.state_logits` is what the objective and the
predictor's ``logits`` call, and it stays the reference.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import nn

from lapp_model.rgbd.link_jacobian import LinkJacobian

__all__ = ["FastPrediction", "FastQuery", "GELU_MAX_SLOPE", "head_lipschitz"]

GELU_MAX_SLOPE = 1.1290
"""``max_x d/dx (x Phi(x))`` = 1.12899 at x ~ 0.75 (exact GELU, rounded up): its Lipschitz constant."""

PROB_TOLERANCE = 1e-4
"""What the fast path promises against the exact one, in probability (issue 29)."""


def head_lipschitz(head: nn.Sequential) -> float:
    """An upper bound on the head MLP's Lipschitz constant in the 2-norm: the product of its linear
    layers' spectral norms and of ``GELU_MAX_SLOPE`` per GELU (the module docstring's ``L``)."""
    bound = 1.0
    for layer in head:
        if isinstance(layer, nn.Linear):
            bound *= float(torch.linalg.matrix_norm(layer.weight.detach().double(), ord=2))
        elif isinstance(layer, nn.GELU):
            if layer.approximate != "none":
                raise ValueError("head_lipschitz: only the exact GELU's slope bound is known here")
            bound *= GELU_MAX_SLOPE
        else:
            raise ValueError(f"head_lipschitz: no Lipschitz bound for a {type(layer).__name__} layer")
    return bound


class _SoftCounts(torch.autograd.Function):
    """``(P, 3)`` link points -> ``(P, 2R)`` soft counts, radius-major like the exact path's, from the
    pairs within the cutoff; the backward is analytic (module docstring, step 4)."""

    @staticmethod
    def forward(ctx, links, xyz, weights, decay, softness: float, cutoff: float, box, near: int | None):
        with torch.no_grad():
            # link points outside the points' box grown by the cutoff have no pair within it
            lo, hi = box
            active = torch.nonzero(((links > lo) & (links < hi)).all(dim=1)).flatten()
            a = links[active]
            # squared distances by one product, only to choose the pairs (with a margin for its
            # rounding); the chosen pairs' distances are then taken exactly
            d2 = torch.addmm((xyz * xyz).sum(1)[None], a, xyz.T, alpha=-2.0).add_((a * a).sum(1)[:, None])
            within = d2 < (cutoff + 1e-3) ** 2
            if near is not None:
                # the exact path counts each link point's ``near`` nearest: a link point with no more than
                # ``near`` points within the cutoff has them all among those, so only a crowded one needs
                # the exact path's choice (its cdist, its mask), of which those within the cutoff count
                crowded = torch.nonzero(within.sum(1) > near).flatten()
                if len(crowded):
                    dist = torch.cdist(a[crowded], xyz).masked_fill_(weights[None, :, 1] <= 0, float("inf"))
                    index = dist.topk(near, dim=-1, largest=False, sorted=False).indices
                    chosen = torch.zeros_like(within[crowded]).scatter_(1, index, True)
                    within[crowded] = chosen & (dist < cutoff + 1e-3)
            rows, pi = torch.nonzero(within, as_tuple=True)
            lp = active.index_select(0, rows)  # non-decreasing: nonzero is row-major, active ascending
            diff = links.index_select(0, lp) - xyz.index_select(0, pi)  # (M, 3)
            d = torch.linalg.vector_norm(diff, dim=1)
            sig = torch.reciprocal(torch.exp(d / softness)[:, None] * decay[None] + 1.0)  # (M, R)
            w = weights.index_select(0, pi)  # (M, 2)
            # a link point's sum over its pairs is one sparse product: rows = link points, columns =
            # pairs (lp sorted, so the compressed rows are its run lengths), values = the pair's weight
            crow = torch.zeros(links.shape[0] + 1, dtype=torch.int64, device=links.device)
            crow[1:] = torch.bincount(lp, minlength=links.shape[0]).cumsum(0)
            cols = torch.arange(len(d), device=links.device)
            counts = torch.stack([_sparse(crow, cols, w[:, c].contiguous(), links.shape[0]) @ sig for c in (0, 1)],
                                 dim=-1).reshape(links.shape[0], -1)  # radius-major: [r0: y_l, y; r1: ...]
        ctx.save_for_backward(w, lp, crow, cols, diff, d, sig)
        ctx.softness = softness
        return counts

    @staticmethod
    def backward(ctx, grad_counts):
        w, lp, crow, cols, diff, d, sig = ctx.saved_tensors
        r = sig.shape[1]
        g = grad_counts.reshape(-1, r, 2).index_select(0, lp)  # (M, R, 2)
        per_radius = torch.einsum("mrc,mc->mr", g, w)
        grad_d = (per_radius * (sig * sig - sig)).sum(-1) / ctx.softness  # -sigma (1 - sigma) / s each
        # d |l - p| / d l = (l - p) / d; 0 at d = 0, as cdist's backward gives
        scale = torch.where(d > 0, grad_d / d.clamp_min(1e-12), torch.zeros_like(d))
        grad_links = _sparse(crow, cols, scale, len(crow) - 1) @ diff
        return grad_links, None, None, None, None, None, None, None


def _sparse(crow: torch.Tensor, cols: torch.Tensor, values: torch.Tensor, rows: int) -> torch.Tensor:
    """(rows, pairs) CSR matrix (structure known valid, so unchecked; its beta warning silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, cols, values, (rows, len(cols)), check_invariants=False)


class FastQuery:
    """One conditioned (frame, prompt)'s state query (module docstring): ``prob`` and
    ``prob_and_grad`` for validated states ``(S, state_dim)`` of the network's dtype."""

    def __init__(self, network, ctx, tolerance: float = PROB_TOLERANCE / 2) -> None:
        if ctx.xyz.shape[0] != 1:
            raise ValueError(f"FastQuery: one conditioned frame at a time; got a context of {ctx.xyz.shape[0]}")
        cfg = network.cfg
        self.network = network
        self.xyz = ctx.xyz[0].detach()
        self.weights = torch.stack([ctx.w_y_l[0], ctx.w_y[0]], dim=-1).detach()  # (N, 2)
        self.table_height = float(ctx.table_height[0])
        self.softness = float(cfg.softness)
        radii = torch.tensor(cfg.radii, dtype=torch.float64)
        self.decay = torch.exp(-radii / self.softness).to(self.xyz.dtype)  # exp(-r / s)
        near = cfg.near_points  # as the exact path: each link point's nearest only when they are few enough
        self.near = near if near is not None and 2 * near < self.xyz.shape[0] else None
        self.lipschitz = head_lipschitz(network.head)
        self.cutoff = self.cutoff_for(self.lipschitz, float(self.weights[:, 1].sum()), tolerance)
        if len(self.xyz):
            self.box = (self.xyz.min(0).values - self.cutoff - 1e-3, self.xyz.max(0).values + self.cutoff + 1e-3)
        else:
            self.box = (self.xyz.new_zeros(3), self.xyz.new_zeros(3))
        self.moving, self.fixed_logits = self._fixed_link_points()
        self.jacobian = LinkJacobian(cfg.kinematics, self.xyz.dtype)

    def cutoff_for(self, lipschitz: float, total_weight: float, tolerance: float) -> float:
        """The smallest ``d_c`` whose bound (module docstring) is ``tolerance``, at least ``r* + 6 s``."""
        cfg = self.network.cfg
        r_max, s = max(cfg.radii), self.softness
        scale = lipschitz * math.sqrt(2 * len(cfg.radii)) * max(total_weight, 1e-30) / (4.0 * tolerance)
        return r_max + s * max(math.log(scale), 6.0)

    def neglect_bound(self) -> float:
        """The module docstring's bound on ``|p_fast - p_exact|`` at this frame's cutoff."""
        cfg = self.network.cfg
        return (self.lipschitz * math.sqrt(2 * len(cfg.radii)) * float(self.weights[:, 1].sum())
                * math.exp(-(self.cutoff - max(cfg.radii)) / self.softness) / 4.0)

    def _fixed_link_points(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The link points that move with the state (indices) and the others' ``y_l`` logits, computed once.

        Why: in the xArm7's DH table the first two frames' origins (and the points between them) sit
        above the base whatever the joints: 5 of 29 link points, whose counts and head output are the
        same for every state. A point is taken as fixed when 8 random configurations put it at the same
        place (a point that moves is a trigonometric polynomial of the joints: equal at 8 random draws
        only on a set of measure zero)."""
        net = self.network
        probe = torch.rand(8, net.cfg.state_dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        with torch.no_grad():
            places = net.link_points((probe * 2 - 1) * math.pi).reshape(8, -1, 3)
            fixed = (places - places[:1]).abs().amax(dim=(0, 2)) < 1e-12
            moving = torch.nonzero(~fixed).flatten()
            if not bool(fixed.any()):
                return moving, self.xyz.new_zeros(0)
            at = places[0, fixed].to(self.xyz.dtype)
            return moving, self._per_link(at[None], torch.nonzero(fixed).flatten())[0]

    def _per_link(self, links: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
        """``(S, k)`` the head's ``y_l`` output at link points ``links`` (S, k, 3), link indices ``which``."""
        net = self.network
        s, k = links.shape[:2]
        counts = _SoftCounts.apply(links.reshape(s * k, 3), self.xyz, self.weights, self.decay, self.softness,
                                   self.cutoff, self.box, self.near).reshape(s, k, -1)
        height = links[..., 2:] - self.table_height
        embed = net.link_embed.index_select(0, which)[None].expand(s, -1, -1)
        hidden = net.head[:-1](torch.cat([torch.log1p(counts), height / 0.1, embed], dim=-1))
        last = net.head[-1]
        return torch.nn.functional.linear(hidden, last.weight[:1], last.bias[:1])[..., 0]  # y_l only

    def y_l_logit(self, q: torch.Tensor) -> torch.Tensor:
        """``(S,)`` the ``y_l`` logit, as :meth:`RgbdLacoNetwork.state_logits` computes it but for the counts."""
        return self._logit_at(self.network.link_points(q.to(self.xyz.dtype)).reshape(q.shape[0], -1, 3))

    def _logit_at(self, links: torch.Tensor) -> torch.Tensor:
        """``(S,)`` the ``y_l`` logit of the states whose link points are ``links`` (S, K, 3)."""
        s, k = links.shape[:2]
        per_link = self._per_link(links.index_select(1, self.moving), self.moving)
        if len(self.fixed_logits):
            per_link = torch.cat([per_link, self.fixed_logits[None].expand(s, -1)], dim=1)
        return torch.logsumexp(per_link, dim=1) - math.log(k)

    def prob(self, q: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return torch.sigmoid(self.y_l_logit(q))

    def prob_and_grad(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Autograd from the probability to the link points only; from there to the joints by the
        revolute-joint Jacobian (:mod:`lapp_model.rgbd.link_jacobian`)."""
        with torch.no_grad():
            points, origins, axes = self.jacobian.points_and_frames(q.detach().to(self.xyz.dtype))
        with torch.enable_grad():
            links = points.requires_grad_(True)
            p = torch.sigmoid(self._logit_at(links))
            (g_links,) = torch.autograd.grad(p.sum(), links)
        return p.detach(), self.jacobian.grad(points.detach(), origins, axes, g_links).to(q.dtype)


class FastPrediction:
    """The conditioned predictor's ``prob`` / ``prob_and_grad`` by a :class:`FastQuery` (mixed into
    :class:`lapp_model.rgbd.network.RgbdPredictor` before ``LacoPredictor``, whose checks and chunks it
    uses). The query is built at the first call (~2 ms: the head's spectral norms, the fixed link
    points), so a conditioning that only asks for ``logits`` never pays for it; ``use_fast`` False or
    :meth:`exact` answer by the exact head."""

    use_fast: bool = True
    _fast_query: FastQuery | None = None

    @property
    def fast(self) -> FastQuery | None:
        if not self.use_fast:
            return None
        if self._fast_query is None:
            self._fast_query = FastQuery(self.network, self.ctx)
        return self._fast_query

    def exact(self):
        """The same conditioning answered by the exact head: the fast path's reference."""
        return type(self)(self.network, self.ctx, self.chunk_size, fast=False)

    def prob(self, q) -> torch.Tensor:
        if not self.use_fast:
            return super().prob(q)
        q = self._as_states(q, f"{type(self).__name__}.prob")
        return torch.cat([self.fast.prob(c) for c in self._chunks(q)])

    def prob_and_grad(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.use_fast:
            return super().prob_and_grad(q)
        q = self._as_states(q, f"{type(self).__name__}.prob_and_grad")
        parts = [self.fast.prob_and_grad(c) for c in self._chunks(q)]
        return torch.cat([p for p, _ in parts]), torch.cat([g for _, g in parts])
