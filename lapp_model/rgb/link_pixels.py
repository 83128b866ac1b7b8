"""Image features read where the robot's links appear in the image (not in the paper).

A from-scratch image tower trained on a few hundred scenes never tells LACO's state token
where the objects are: the state has to *find* the right patch by attention, the patches
learn nothing until it does, and the network settles on ignoring the image (measured on
the default dataset: such a LACO scores what a network given no image scores;
``benchmarks/laco_ceiling.py``). Here the camera is known instead -- it is calibrated, and
the simulated one only jitters by a few centimetres -- so each link point of a
configuration is projected into the image and the context's output patch tokens are
bilinearly sampled there. A small point network reads ``[patch features, point position,
point depth]`` per point and a max over the points goes into the state token: "is any
part of the arm on something the prompt does not allow".

The sampled tokens are the context's *final* outputs, after the image tokens have
attended to the prompt, so the features can already say "forbidden object here". That
needs ``context_cached`` attention (the context must not depend on the state). Sampling
is differentiable in the pixel coordinates, so ``d prob / d q`` still comes by autograd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lapp_data.scene import CameraSpec


@dataclass(frozen=True)
class LinkPixelConfig:
    """The camera (in the robot base frame) and the patch grid of the image tokens.

    ``eye``/``target``/``vertical_fov_deg`` as in :meth:`lapp_data.scene.CameraSpec.look_at`
    (square images; the nominal camera of the sim sampler is the default). ``grid`` is the
    image tower's patch grid (96 px / 12 px patches = 8); the image tokens must end with
    its ``grid * grid`` patch tokens in row-major order (open_clip: CLS first).
    """

    eye: tuple[float, float, float] = (1.5, 0.0, 1.5)
    target: tuple[float, float, float] = (0.22, 0.0, 0.12)
    vertical_fov_deg: float = 42.0
    grid: int = 8
    features: int = 64
    hidden: int = 128

    def __post_init__(self) -> None:
        for name in ("eye", "target"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 3:
                raise ValueError(f"LinkPixelConfig.{name} must have 3 entries; got {value}")
            object.__setattr__(self, name, value)
        if not 1.0 < float(self.vertical_fov_deg) < 179.0:
            raise ValueError(f"LinkPixelConfig.vertical_fov_deg must be in (1, 179); got {self.vertical_fov_deg}")
        for name in ("grid", "features", "hidden"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LinkPixelConfig.{name} must be >= 1; got {getattr(self, name)}")
        if np.allclose(self.eye, self.target):
            raise ValueError("LinkPixelConfig: eye and target must differ")

    def camera_from_base(self) -> np.ndarray:
        """``4 x 4``: base-frame points to the optical frame (x right, y down, z forward)."""
        cam = CameraSpec.look_at(self.eye, self.target, self.vertical_fov_deg, 2, 2)
        return np.linalg.inv(cam.pose.matrix())


class LinkPixelFeatures(nn.Module):
    """Context patch tokens sampled at the link points' pixels, pooled into one vector.

    ``feature_map(context_image_tokens)`` once per context, then ``forward(fmap, points)``
    per batch of states.
    """

    def __init__(self, cfg: LinkPixelConfig, d_model: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.norm = nn.LayerNorm(d_model)
        self.to_features = nn.Linear(d_model, cfg.features)
        self.point_mlp = nn.Sequential(nn.Linear(cfg.features + 4, cfg.hidden), nn.GELU(),
                                       nn.Linear(cfg.hidden, cfg.hidden))
        self.out = nn.Linear(cfg.hidden, d_model)
        t = cfg.camera_from_base()
        self.register_buffer("rotation", torch.tensor(t[:3, :3]), persistent=False)
        self.register_buffer("translation", torch.tensor(t[:3, 3]), persistent=False)
        self.focal = 1.0 / math.tan(math.radians(cfg.vertical_fov_deg) / 2.0)  # normalised [-1, 1] image
        self.depth_ref = float(np.linalg.norm(np.subtract(cfg.eye, cfg.target)))

    def feature_map(self, image_outputs: torch.Tensor) -> torch.Tensor:
        """``(B, Ti, d)`` context outputs of the image tokens -> ``(B, features, grid, grid)``."""
        g = self.cfg.grid
        if image_outputs.shape[1] < g * g:
            raise ValueError(f"LinkPixelFeatures: {image_outputs.shape[1]} image tokens cannot hold a {g} x {g} "
                             f"patch grid (LinkPixelConfig.grid must match the image tower)")
        patches = self.to_features(self.norm(image_outputs[:, -g * g:]))  # (B, g*g, F), row-major
        return patches.transpose(1, 2).reshape(len(patches), -1, g, g)

    def point_inputs(self, fmap: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``fmap (B, F, g, g)`` and link points ``(B, K, P, 3)`` in the base frame -> the point
        network's inputs ``(B, K, P, F + 4)``: the bilinearly sampled features (zero outside
        the image), the point and its depth relative to the camera's target distance."""
        rot, trans = self.rotation.to(points), self.translation.to(points)
        cam = points @ rot.T + trans
        depth = cam[..., 2:3].clamp_min(1e-3)
        uv = self.focal * cam[..., :2] / depth  # x right / y down: grid_sample's (x, y) order
        sampled = F.grid_sample(fmap, uv.to(fmap.dtype), mode="bilinear", padding_mode="zeros",
                                align_corners=False)  # (B, F, K, P)
        return torch.cat([sampled.permute(0, 2, 3, 1), points, depth - self.depth_ref], dim=-1)

    def forward(self, fmap: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``fmap (B, F, g, g)`` and link points ``(B, K, P, 3)`` -> ``(B, K, d)``: max over the points."""
        return self.out(self.point_mlp(self.point_inputs(fmap, points)).amax(dim=-2))
