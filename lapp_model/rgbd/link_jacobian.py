"""The link points of :class:`lapp_model.core.kinematics.LinkPoints` with their joint axes, and the
gradient with respect to the joints by the revolute-joint Jacobian instead of autograd.

Why: the fast query (:mod:`lapp_model.rgbd.fast_query`) spends ~13 % of a ``prob_and_grad`` on autograd
through the forward kinematics (seven chained 3 x 3 products per state, forward and backward, a few
hundred small ops). For a revolute joint ``i`` with unit axis ``z_i`` through ``o_i``, a point ``p``
carried by it moves as ``dp / dq_i = z_i x (p - o_i)``, so ``dL / dq_i = z_i . sum_p (p - o_i) x g_p``
over the points joint ``i`` carries (``g_p = dL / dp``): two sums per joint, no graph.

Which points joint ``i`` carries (modified DH, ``LinkPoints``' order): the corners (frame origins)
after frame ``i + 1``'s, the tool tip, and the points between corners ``j`` and ``j + 1`` for
``j >= i``. A point between corner ``i`` (which is ``o_i``) and corner ``i + 1`` is
``o_i + t (c_{i+1} - o_i)``, so its derivative ``t z_i x (c_{i+1} - o_i)`` is ``z_i x (p - o_i)`` too.
"""

from __future__ import annotations

import math

import torch

from lapp_model.core.kinematics import KinematicChain

__all__ = ["LinkJacobian"]


class LinkJacobian:
    """``points_and_frames(q)`` -> the link points (as ``LinkPoints``), the joint origins and axes;
    ``grad(...)`` -> ``dL / dq`` from ``dL / d points``."""

    def __init__(self, chain: KinematicChain, dtype: torch.dtype) -> None:
        self.chain = chain
        self.cos_alpha = [math.cos(a) for a in chain.alpha]
        self.sin_alpha = [math.sin(a) for a in chain.alpha]
        self.offsets = torch.tensor([(a, -sa * d, ca * d) for a, d, ca, sa in
                                     zip(chain.a, chain.d, self.cos_alpha, self.sin_alpha)],
                                    dtype=torch.float64).to(dtype)
        n, k = chain.n_joints, chain.n_points
        corners = n + (1 if chain.tool_length else 0)
        carried = torch.zeros(n, k, dtype=dtype)  # carried[i, p]: joint i moves point p
        for i in range(n):
            carried[i, i + 1:corners] = 1.0
            between = corners  # LinkPoints: corners first, then each segment's inner points in order
            for j in range(corners - 1):
                if j >= i:
                    carried[i, between:between + chain.subdivisions - 1] = 1.0
                between += chain.subdivisions - 1
        self.carried = carried

    def points_and_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(S, K, 3)`` link points, ``(S, n, 3)`` joint origins and ``(S, n, 3)`` unit axes, as
        ``LinkPoints.forward`` computes the points (the same products in the same order)."""
        lead = q.shape[:-1]
        rot = torch.eye(3, dtype=q.dtype, device=q.device).expand(*lead, 3, 3)
        pos = torch.zeros(*lead, 3, dtype=q.dtype, device=q.device)
        offsets = self.offsets.to(q)
        points, axes = [], []
        cq, sq = torch.cos(q), torch.sin(q)
        for i in range(self.chain.n_joints):
            ca, sa = self.cos_alpha[i], self.sin_alpha[i]
            ct, st = cq[..., i], sq[..., i]
            zero = torch.zeros_like(ct)
            step = torch.stack([torch.stack([ct, -st, zero], -1),
                                torch.stack([st * ca, ct * ca, zero - sa], -1),
                                torch.stack([st * sa, ct * sa, zero + ca], -1)], -2)
            pos = pos + rot @ offsets[i]
            rot = rot @ step
            points.append(pos)
            axes.append(rot[..., :, 2])
        origins = torch.stack(points, dim=-2)
        if self.chain.tool_length:
            points.append(pos + self.chain.tool_length * rot[..., :, 2])
        n = self.chain.subdivisions
        if n > 1:
            between = [a + (b - a) * (k / n) for a, b in zip(points[:-1], points[1:]) for k in range(1, n)]
            points = points + between
        return torch.stack(points, dim=-2), origins, torch.stack(axes, dim=-2)

    def grad(self, points: torch.Tensor, origins: torch.Tensor, axes: torch.Tensor,
             grad_points: torch.Tensor) -> torch.Tensor:
        """``(S, n)`` ``dL / dq`` from ``dL / d points`` (S, K, 3) (module docstring)."""
        carried = self.carried.to(points)
        moment = carried @ torch.linalg.cross(points, grad_points)  # (S, n, 3): sum_p p x g_p
        force = carried @ grad_points  # (S, n, 3): sum_p g_p
        return (axes * (moment - torch.linalg.cross(origins, force))).sum(-1)
