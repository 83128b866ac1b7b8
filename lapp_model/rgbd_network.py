"""The RGB-D LACO network: scene points + prompt tokens -> which points the arm may touch,
then the arm's link points against them -> ``y_l`` and ``y``.

Why this shape. The labels are a question of centimetres between the links and the objects,
and of which objects the prompt names. A from-scratch image tower on a few hundred frames
recovers neither (the RGB profile scores what a blind network scores). An aligned depth
image already holds the geometry: a non-learned check of the arm against one frame's points
reaches 97-99 % when it is told which points belong to an allowed object. So the network
learns the part that needs learning, *grounding*, and keeps the geometry explicit, as the
point-cloud collision networks do (SceneCollisionNet and CabiNet voxelise scene points and
query them with the robot's geometry; point transformers aggregate neighbourhoods):

1. **Point encoder** (per frame, once): each obstacle point of
   :mod:`lapp_model.scene_points` (position in the base frame, height above the table, mean
   colour) is embedded, then ``point_layers`` EdgeConv layers aggregate its ``neighbours``
   nearest points (relative positions and features), so a point's feature describes the
   local shape and colour of the surface it lies on.
2. **Grounding** (per frame and prompt, once): the point features attend to each other
   (what object a point lies on), then to the prompt's text tokens and a learned "no word
   matches" token (cross-attention), then to each other again (so the points of one object
   agree), and two per-point logits come out:
   ``obstacle`` (the point is on an object, not table noise or a leftover) and ``allowed``
   (on an object the prompt allows). The simulator's mask supervises both during training
   (``point_targets``); it is never an input. A point's weights are then
   ``w_y = p(obstacle)`` and ``w_y_l = p(obstacle) * (1 - p(allowed))``.
3. **Collision head** (per state): the configuration's link points (the DH chain of
   :mod:`lapp_model.kinematic_features`, with points between the frames) are compared
   with every weighted point: for each link point and each radius ``r`` of ``radii``, a
   soft count ``sum_i w_i sigmoid((r - |l - p_i|) / softness)``. The counts (for ``w_y_l``
   and ``w_y``), the link point's height above the table and which link point it is go
   through an MLP shared by all link points; the link points' logits are combined by a
   log-sum-exp (a soft "any link collides").

Conditioning computes steps 1-2 once; a state pays only for step 3, which is a few
thousand distances, so ``prob_and_grad`` stays batched and cheap, and its gradient flows
through the distances into the DH chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from lapp_model.kinematic_features import KinematicChain, LinkPoints
from lapp_model.network import ConditionedPredictor, LacoLogits
from lapp_model.scene_points import ScenePointsConfig

__all__ = ["PointLogits", "RgbdLacoNetwork", "RgbdNetworkConfig", "SceneContext"]

XARM7_CHAIN = KinematicChain(
    d=(0.267, 0.0, 0.293, 0.0, 0.3425, 0.0, 0.097), a=(0.0, 0.0, 0.0, 0.0525, 0.0775, 0.0, 0.076),
    alpha=(0.0, -math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2),
    tool_length=0.12, subdivisions=4)
"""The xArm7's modified-DH table (a test checks it against ``lapp_sim``'s robot)."""


@dataclass(frozen=True)
class RgbdNetworkConfig:
    """Sizes of the RGB-D network (module docstring); lengths in metres."""

    text_token_dim: int = 384
    d_point: int = 64
    neighbours: int = 10
    point_layers: int = 2
    n_heads: int = 4
    radii: tuple[float, ...] = (0.02, 0.035, 0.05, 0.07, 0.09, 0.12, 0.16)
    softness: float = 0.008
    head_hidden: tuple[int, ...] = (128, 64)
    use_language: bool = True
    """False: the no-language baseline (no text tokens; ``allowed`` is never predicted)."""
    kinematics: KinematicChain = field(default_factory=lambda: XARM7_CHAIN)
    points: ScenePointsConfig = field(default_factory=ScenePointsConfig)
    state_dim: int = 7


@dataclass
class SceneContext:
    """What conditioning keeps for one (frame, prompt): the points and their weights."""

    xyz: torch.Tensor
    """(B, N, 3) obstacle points."""
    w_y_l: torch.Tensor
    """(B, N) how much touching each point counts for ``y_l`` (0 for padding)."""
    w_y: torch.Tensor
    """(B, N) the same for ``y``."""
    table_height: torch.Tensor
    """(B,)"""


@dataclass
class PointLogits:
    """Per-point grounding logits, (B, N) each."""

    obstacle: torch.Tensor
    allowed: torch.Tensor


def _mlp(sizes: list[int], last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


def _neighbours(xyz: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) indices of each point's nearest valid points (itself first)."""
    with torch.no_grad():
        d = torch.cdist(xyz, xyz)
        d = d.masked_fill(~valid[:, None, :], float("inf"))
        return d.topk(min(k, xyz.shape[1]), dim=-1, largest=False).indices


class EdgeConv(nn.Module):
    """``f_i <- f_i + max_j MLP([f_i, f_j - f_i, p_j - p_i])`` over each point's neighbours.

    The first layer is linear, so it splits into a per-point part ``A f_i + B f_j`` (computed
    once per point, then gathered) and a per-edge part ``C (p_j - p_i)``: the edges pay for
    one 3-wide product instead of a ``2 d + 3``-wide one.
    """

    def __init__(self, d: int) -> None:
        super().__init__()
        self.own = nn.Linear(d, d)
        self.other = nn.Linear(d, d, bias=False)
        self.offset = nn.Linear(3, d, bias=False)
        self.out = nn.Linear(d, d)
        self.norm = nn.LayerNorm(d)

    def forward(self, f: torch.Tensor, xyz: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        b, n, k = index.shape
        flat = index.reshape(b, n * k)
        other = torch.gather(self.other(f), 1, flat[..., None].expand(-1, -1, f.shape[-1])).reshape(b, n, k, -1)
        pj = torch.gather(xyz, 1, flat[..., None].expand(-1, -1, 3)).reshape(b, n, k, 3)
        own = self.own(f) - self.other(f)
        edge = F.gelu(own[:, :, None] + other + self.offset((pj - xyz[:, :, None]) / 0.05))
        return self.norm(f + self.out(edge.max(dim=2).values))


class RgbdLacoNetwork(nn.Module):
    def __init__(self, cfg: RgbdNetworkConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_point
        self.point_in = _mlp([3 + 1 + 3, d, d])
        self.edges = nn.ModuleList(EdgeConv(d) for _ in range(cfg.point_layers))
        self.object_attn = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.object_norm = nn.LayerNorm(d)
        if cfg.use_language:
            self.text_proj = nn.Linear(cfg.text_token_dim, d)
            self.no_match = nn.Parameter(torch.zeros(1, 1, d))
            self.cross = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
            self.cross_norm = nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.self_norm = nn.LayerNorm(d)
        self.point_ff = _mlp([d, 2 * d, d])
        self.ff_norm = nn.LayerNorm(d)
        self.point_out = nn.Linear(d, 2)  # obstacle, allowed
        self.link_points = LinkPoints(cfg.kinematics)
        n_links = cfg.kinematics.n_points
        self.link_embed = nn.Parameter(torch.zeros(n_links, 8))
        self.head = _mlp([2 * len(cfg.radii) + 1 + 8, *cfg.head_hidden, 2])

    @property
    def _dtype(self) -> torch.dtype:
        return self.point_out.weight.dtype

    @property
    def _device(self) -> torch.device:
        return self.point_out.weight.device

    # -- steps 1-2: the context ---------------------------------------------------------------
    def encode_points(self, xyz: torch.Tensor, rgb: torch.Tensor, valid: torch.Tensor,
                      table_height: torch.Tensor) -> torch.Tensor:
        """(B, N, d) point features of each frame (independent of the prompt)."""
        height = xyz[..., 2:] - table_height[:, None, None]
        centred = xyz - torch.tensor([0.35, 0.0, 0.0], dtype=xyz.dtype, device=xyz.device)
        f = self.point_in(torch.cat([centred / 0.5, height / 0.2, rgb], dim=-1))
        index = _neighbours(xyz, valid, self.cfg.neighbours)
        for edge in self.edges:
            f = edge(f, xyz, index)
        return f

    def object_features(self, features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Point features after one attention over the frame's points: what object a point lies on
        (independent of the prompt, so computed once per frame)."""
        keys_padding = self._keys_padding(valid)
        attended, _ = self.object_attn(features, features, features, key_padding_mask=keys_padding)
        return self.object_norm(features + attended)

    @staticmethod
    def _keys_padding(valid: torch.Tensor) -> torch.Tensor:
        keys_padding = ~valid
        # a frame without any point: let its (padding) points attend to themselves, not to nothing
        empty = keys_padding.all(dim=1)
        if bool(empty.any()):
            keys_padding = keys_padding.clone()
            keys_padding[empty] = False
        return keys_padding

    def ground(self, features: torch.Tensor, valid: torch.Tensor, text_tokens: torch.Tensor | None,
               text_mask: torch.Tensor | None) -> PointLogits:
        """Per-point obstacle / allowed logits for each (frame, prompt) row; ``features`` are
        :meth:`object_features`."""
        f = features
        if self.cfg.use_language:
            if text_tokens is None or text_mask is None:
                raise ValueError("RgbdLacoNetwork.ground: this network reads the prompt; text tokens are missing")
            t = self.text_proj(text_tokens.to(f.dtype))
            # a learned "no word matches me" key, so a point whose object the prompt does not
            # name has somewhere to attend (softmax attention must put its weight somewhere)
            t = torch.cat([self.no_match.expand(len(t), -1, -1), t], dim=1)
            mask = torch.cat([torch.ones_like(text_mask[:, :1]), text_mask], dim=1).bool()
            attended, _ = self.cross(f, t, t, key_padding_mask=~mask)
            f = self.cross_norm(f + attended)
        attended, _ = self.self_attn(f, f, f, key_padding_mask=self._keys_padding(valid))
        f = self.self_norm(f + attended)
        f = self.ff_norm(f + self.point_ff(f))
        out = self.point_out(f)
        return PointLogits(obstacle=out[..., 0], allowed=out[..., 1])

    def context(self, xyz, valid, table_height, logits: PointLogits) -> SceneContext:
        obstacle = torch.sigmoid(logits.obstacle) * valid
        allowed = torch.sigmoid(logits.allowed) if self.cfg.use_language else torch.zeros_like(obstacle)
        return SceneContext(xyz=xyz, w_y_l=obstacle * (1.0 - allowed), w_y=obstacle, table_height=table_height)

    # -- step 3: the states --------------------------------------------------------------------
    def state_logits(self, ctx: SceneContext, q: torch.Tensor) -> LacoLogits:
        """Logits for states ``q`` (B, S, 7) against each row's context: (B, S) each."""
        b, s, _ = q.shape
        links = self.link_points(q.to(ctx.xyz.dtype)).reshape(b, s, -1, 3)  # (B, S, K, 3)
        k = links.shape[2]
        dist = torch.cdist(links.reshape(b, s * k, 3), ctx.xyz)  # (B, S*K, N)
        weights = torch.stack([ctx.w_y_l, ctx.w_y], dim=-1)  # (B, N, 2)
        # one radius at a time: the (B, S*K, N) proximity is the largest tensor, kept R times for autograd
        counts = torch.cat([torch.sigmoid((r - dist) / self.cfg.softness) @ weights for r in self.cfg.radii],
                           dim=-1).reshape(b, s, k, -1)  # (B, S, K, 2R)
        height = links[..., 2:] - ctx.table_height[:, None, None, None]
        feats = torch.cat([torch.log1p(counts), height / 0.1,
                           self.link_embed[None, None].expand(b, s, -1, -1)], dim=-1)
        per_link = self.head(feats)  # (B, S, K, 2)
        logit = torch.logsumexp(per_link, dim=2) - math.log(k)
        return LacoLogits(y_l=logit[..., 0], y=logit[..., 1])

    def condition(self, xyz: torch.Tensor, rgb: torch.Tensor, valid: torch.Tensor, table_height: torch.Tensor,
                  text_tokens: torch.Tensor | None, text_mask: torch.Tensor | None,
                  chunk_size: int | None = None) -> "RgbdPredictor":
        """A predictor for one frame's points (N, ...) and one prompt's tokens (T, D)."""
        with torch.no_grad():
            xyz, rgb, valid = xyz[None].to(self._dtype), rgb[None].to(self._dtype), valid[None]
            height = torch.as_tensor([table_height], dtype=self._dtype)
            features = self.object_features(self.encode_points(xyz, rgb, valid, height), valid)
            logits = self.ground(features, valid, None if text_tokens is None else text_tokens[None],
                                 None if text_mask is None else text_mask[None])
            ctx = self.context(xyz, valid, height, logits)
            keep = valid[0] & (ctx.w_y[0] > 1e-3)  # points that count for nothing cost nothing
            ctx = SceneContext(ctx.xyz[:, keep], ctx.w_y_l[:, keep], ctx.w_y[:, keep], ctx.table_height)
        return RgbdPredictor(self, ctx, chunk_size)


class RgbdPredictor(ConditionedPredictor):
    """The RGB-D network conditioned on one (frame, prompt): the weighted points are fixed."""

    def __init__(self, network: RgbdLacoNetwork, ctx: SceneContext, chunk_size: int | None) -> None:
        super().__init__(network, chunk_size)
        self.ctx = ctx

    def _logits(self, q: torch.Tensor) -> LacoLogits:
        out = self.network.state_logits(self.ctx, q[None])
        return LacoLogits(y_l=out.y_l[0], y=out.y[0])


def point_loss(logits: PointLogits, valid: torch.Tensor, is_object: torch.Tensor, allowed: torch.Tensor,
               use_language: bool) -> torch.Tensor:
    """BCE of the grounding logits against the mask-derived targets, over valid points."""
    weight = valid.to(logits.obstacle.dtype)
    n = weight.sum().clamp(min=1.0)
    loss = (F.binary_cross_entropy_with_logits(logits.obstacle, is_object.to(weight.dtype), reduction="none")
            * weight).sum() / n
    if use_language:
        on_object = weight * is_object.to(weight.dtype)
        loss = loss + (F.binary_cross_entropy_with_logits(logits.allowed, allowed.to(weight.dtype),
                                                          reduction="none") * on_object).sum() / \
            on_object.sum().clamp(min=1.0)
    return loss
