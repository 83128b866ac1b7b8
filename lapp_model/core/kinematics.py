"""Link positions from the robot's DH table, as state features for the state MLP.

Whether a configuration touches an object is a question about where the links are, and a
state MLP given only joint angles must first learn forward kinematics from the labels:
with a few thousand scenes that is most of what it learns. Feeding the positions of the
DH frame origins and the tool tip (differentiable torch FK, so planners still get
``d prob / d q`` by autograd) lets the network spend its capacity on the scene instead.

``lapp_model`` knows no simulator (``docs/ARCHITECTURE.md``, "Packages and their layering"):
the kinematic chain arrives as plain numbers in the network config; a test checks them
against ``lapp_sim``'s robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class KinematicChain:
    """A serial arm in modified (Craig) DH: frame ``i`` is ``RotX(alpha_i) TransX(a_i)
    RotZ(q_i) TransZ(d_i)`` of frame ``i-1`` (metres, radians; theta offsets 0).

    ``tool_length`` adds one more point that far along the last frame's z axis (the tool
    tip, which is what usually touches things first). ``subdivisions`` > 1 adds evenly
    spaced points between consecutive ones: the links are long (the xArm7's forearm is
    34 cm), and an object touched mid-link is far from both of its frame origins.
    """

    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]
    tool_length: float = 0.0
    subdivisions: int = 1

    def __post_init__(self) -> None:
        if int(self.subdivisions) < 1:
            raise ValueError(f"KinematicChain.subdivisions must be >= 1; got {self.subdivisions}")
        for name in ("d", "a", "alpha"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if not len(self.d) == len(self.a) == len(self.alpha) >= 1:
            raise ValueError(f"KinematicChain: d, a and alpha must have one entry per joint; got lengths "
                             f"{len(self.d)}, {len(self.a)}, {len(self.alpha)}")

    @property
    def n_joints(self) -> int:
        return len(self.d)

    @property
    def n_points(self) -> int:
        corners = self.n_joints + (1 if self.tool_length else 0)
        return corners + (corners - 1) * (self.subdivisions - 1)


class LinkPoints(nn.Module):
    """``q (..., n_joints)`` -> positions of frames 1..n (and the tool tip, and the points
    between them), ``(..., 3 * n_points)`` in the robot base frame."""

    def __init__(self, chain: KinematicChain) -> None:
        super().__init__()
        self.chain = chain
        self._cos_alpha = [math.cos(a) for a in chain.alpha]
        self._sin_alpha = [math.sin(a) for a in chain.alpha]
        # frame i's origin in frame i-1: RotX(alpha_i) (a_i, 0, d_i); a buffer so it follows .to()
        offsets = [(a, -sa * d, ca * d) for a, d, ca, sa in zip(chain.a, chain.d, self._cos_alpha, self._sin_alpha)]
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.float64), persistent=False)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        lead = q.shape[:-1]
        rot = torch.eye(3, dtype=q.dtype, device=q.device).expand(*lead, 3, 3)
        pos = torch.zeros(*lead, 3, dtype=q.dtype, device=q.device)
        offsets = self.offsets.to(q)
        points = []
        cq, sq = torch.cos(q), torch.sin(q)
        for i in range(self.chain.n_joints):
            ca, sa = self._cos_alpha[i], self._sin_alpha[i]
            ct, st = cq[..., i], sq[..., i]
            zero = torch.zeros_like(ct)
            # the rotation RotX(alpha) RotZ(q) of frame i in frame i-1
            step = torch.stack([torch.stack([ct, -st, zero], -1),
                                torch.stack([st * ca, ct * ca, zero - sa], -1),
                                torch.stack([st * sa, ct * sa, zero + ca], -1)], -2)
            pos = pos + rot @ offsets[i]
            rot = rot @ step
            points.append(pos)
        if self.chain.tool_length:
            points.append(pos + self.chain.tool_length * rot[..., :, 2])
        n = self.chain.subdivisions
        if n > 1:  # corners first (as with n == 1), then the points between them
            between = [a + (b - a) * (k / n) for a, b in zip(points[:-1], points[1:]) for k in range(1, n)]
            points = points + between
        return torch.cat(points, dim=-1)
