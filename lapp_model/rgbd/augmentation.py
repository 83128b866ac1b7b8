"""Training-only augmentation of the RGB-D LACO's scene points, which keeps every label exact.

Why. On the default data the RGB-D model grounds the training scenes' object points 99.5 %
right and the test scenes' 95 % (colour prompts 71 %): with a few hundred frames, the point
encoder learns the scenes rather than what makes a point part of a "red chair". Given the
ground-truth grounding, the same collision head scores 93 % balanced accuracy at n = 4 and
95 % on colour prompts, so grounding that generalises is what the tables lack.

Two transformations make new scenes out of a recorded one without touching a label:

- **Yaw about the base's z axis.** The xArm7's first joint turns about that axis, so turning
  the scene's points by ``theta`` and adding ``theta`` to every state's first joint gives the
  same arm-against-object geometry: the same distances, the same ``y_l`` and ``y`` (the base
  housing is round about that axis, and the table is a plane under both, which is all the network
  knows of it: its height. The rendered table ends 1.4 x 1.6 m around the workspace, so a state
  that reaches past its edge in one pose and not in the other changes its table label: 2 of 80
  uniformly random states at 40 degrees, fewer among the dataset's states, which gather near the
  objects).
- **Brightness.** Each frame's colours are scaled by one factor (clipped to [0, 1]): exposure
  and lighting change, hue and so every colour name stays.

Both are drawn per frame of a batch, from the training step's own generator (``torch``'s
global one, seeded by ``seed_everything``). Validation and export never see them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["PointAugmentation", "AugmentedFrames"]


@dataclass(frozen=True)
class PointAugmentation:
    """How far each transformation may go; 0 turns it off."""

    yaw_deg: float = 0.0
    """Uniform in [-yaw_deg, yaw_deg]: the scene's turn about the base z axis, and the first joint's."""
    brightness: float = 0.0
    """Uniform in [1 - brightness, 1 + brightness]: each frame's colour scale."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.yaw_deg <= 180.0:
            raise ValueError(f"PointAugmentation.yaw_deg must be in [0, 180]; got {self.yaw_deg}")
        if not 0.0 <= self.brightness < 1.0:
            raise ValueError(f"PointAugmentation.brightness must be in [0, 1); got {self.brightness}")

    @property
    def active(self) -> bool:
        return self.yaw_deg > 0.0 or self.brightness > 0.0

    def draw(self, frames: int, device: torch.device | None = None) -> "AugmentedFrames":
        """One transformation per frame."""
        yaw = (torch.rand(frames) * 2.0 - 1.0) * math.radians(self.yaw_deg)
        scale = 1.0 + (torch.rand(frames) * 2.0 - 1.0) * self.brightness
        return AugmentedFrames(yaw=yaw.to(device), scale=scale.to(device))


@dataclass
class AugmentedFrames:
    """The drawn transformations of a batch's frames, (F,) each."""

    yaw: torch.Tensor
    scale: torch.Tensor

    def points(self, xyz: torch.Tensor, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(F, N, 3) points and colours of the frames, turned and re-lit."""
        c, s = torch.cos(self.yaw).to(xyz.dtype), torch.sin(self.yaw).to(xyz.dtype)
        x, y = xyz[..., 0], xyz[..., 1]
        turned = torch.stack([c[:, None] * x - s[:, None] * y, s[:, None] * x + c[:, None] * y, xyz[..., 2]], dim=-1)
        return turned, (rgb * self.scale.to(rgb.dtype)[:, None, None]).clamp(0.0, 1.0)

    def states(self, q: torch.Tensor, frame_of_row: torch.Tensor) -> torch.Tensor:
        """(G, K, 7) states of rows whose frames are ``frame_of_row`` (G,): the first joint turned too."""
        turned = q.clone()
        turned[..., 0] = turned[..., 0] + self.yaw.to(q.dtype)[frame_of_row][:, None]
        return turned
