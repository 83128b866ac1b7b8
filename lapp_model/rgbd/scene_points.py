"""One RGB-D frame -> the scene's points that the arm could touch, in the robot base frame.

The RGB-D LACO (:mod:`lapp_model.rgbd.network`) reasons about where the scene's surfaces are
relative to the arm's links. Most of a frame says nothing about that: at the default rig the
floor and the table top cover nearly all pixels and the objects well under 1 %. This module
is the non-learned front end that keeps what matters, the same for sim and real frames:

1. back-project the aligned depth through the camera (``lapp_data.point_map``);
2. keep the reachable workspace (an axis-aligned box around the base);
3. average the points into ``voxel_size`` cells (a D435's per-pixel noise at 2 m is ~1.4 cm,
   which the median and the cell's mean bring down), carrying each cell's mean colour;
4. remove the arm's own cells with the kinematic model at the frame's capture
   configuration (every cell within ``arm_radii`` of the DH chain's link axes), not with a
   simulator mask, so a real frame is treated exactly like a rendered one;
5. estimate the supporting plane's height as the densest height of the cells and split the
   cells into ``surface`` (within ``table_tolerance`` of it) and everything above it. The
   planes are summarised by their height, which the network compares with each link point's
   height; the cells above are the obstacles and candidates for what a prompt names;
6. keep at most ``max_points`` of those (farthest-point sampling, seeded, so thin objects
   keep their extremities), padded to a fixed size with a validity mask.

``segment_ids`` (a training-only target) reads the simulator's mask at one pixel of each
kept cell; a model never sees it. Step 1 is first because the median needs the image grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lapp_data.cli import UserInputError
from lapp_data.point_map import point_map
from lapp_data.scene import CameraSpec
from lapp_model.core.kinematics import KinematicChain, LinkPoints

__all__ = ["ScenePoints", "ScenePointsConfig", "ScenePointsError", "scene_points"]


class ScenePointsError(UserInputError, ValueError):
    """A frame that cannot give scene points (no depth, wrong size, non-finite pose or joints)."""


@dataclass(frozen=True)
class ScenePointsConfig:
    """The front end's geometry (metres). Defaults suit the xArm7 on a table with a D435."""

    max_points: int = 384
    voxel_size: float = 0.015
    arm_radii: tuple[float, ...] = (0.10, 0.10, 0.095, 0.14, 0.145, 0.12, 0.12, 0.07)
    """Per link axis (base to frame 1, then frame to frame, then the tool): points this close
    are the arm's own. The xArm7's housings reach 8-13 cm from its DH axes (the elbow and the
    forearm most; measured on rendered frames, 99th percentile) and 1.5 cm more covers
    depth noise; objects stand at least 1.5 cm clear of the arm at capture."""
    workspace_min: tuple[float, float, float] = (-0.45, -0.85, -0.10)
    workspace_max: tuple[float, float, float] = (1.05, 0.85, 1.00)
    table_tolerance: float = 0.015
    """Cells within this of the plane height are the plane's (objects lose their bottom ~1.5 cm)."""
    median_size: int = 5
    """Side of the median filter applied to the depth first (1 = none)."""
    seed: int = 0


@dataclass
class ScenePoints:
    """Fixed-size obstacle points of one frame (see the module docstring)."""

    xyz: np.ndarray
    """max_points x 3 float32, base frame; zeros where not ``valid``."""
    rgb: np.ndarray
    """max_points x 3 float32 in [0, 1]."""
    valid: np.ndarray
    """max_points bool."""
    table_height: float
    """The supporting plane's height (m, base frame)."""
    pixel: np.ndarray
    """max_points int64 flat pixel index representative of each cell (-1 where not valid)."""

    def segment_ids(self, segmentation: np.ndarray) -> np.ndarray:
        """Each point's value in a segmentation mask (training targets only); -1 where not valid."""
        flat = np.asarray(segmentation).reshape(-1).astype(np.int64)
        return np.where(self.valid, flat[np.maximum(self.pixel, 0)], -1)


def _arm_axes(chain: KinematicChain, capture_joints: np.ndarray) -> np.ndarray:
    """The link axes at the capture configuration: segments between consecutive DH corners,
    starting at the base origin (``S x 2 x 3``)."""
    corners_only = KinematicChain(d=chain.d, a=chain.a, alpha=chain.alpha, tool_length=chain.tool_length)
    with torch.no_grad():
        corners = LinkPoints(corners_only)(torch.tensor(capture_joints, dtype=torch.float64)).reshape(-1, 3)
    corners = np.concatenate([np.zeros((1, 3)), corners.numpy()])
    return np.stack([corners[:-1], corners[1:]], axis=1)


def _inside_arm(points: np.ndarray, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Which points lie within their radius of some segment."""
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    t = np.einsum("pk,sk->ps", points, ab) - np.einsum("sk,sk->s", a, ab)
    t = np.clip(t / np.maximum(np.einsum("sk,sk->s", ab, ab), 1e-12), 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return (((points[:, None] - nearest) ** 2).sum(-1) <= radii[None] ** 2).any(axis=1)


def _voxel_means(xyz: np.ndarray, rgb: np.ndarray, pixel: np.ndarray, size: float):
    """Mean position and colour of the points in each ``size`` cell, a pixel of each cell, the counts."""
    cells = np.floor(xyz / size).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one int64 per cell: a 1-D sort
    _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    n = len(counts)
    mean_xyz = np.stack([np.bincount(inverse, xyz[:, k], n) for k in range(3)], 1) / counts[:, None]
    mean_rgb = np.stack([np.bincount(inverse, rgb[:, k], n) for k in range(3)], 1) / counts[:, None]
    return mean_xyz, mean_rgb, pixel[first], counts


def _plane_height(z: np.ndarray, weight: np.ndarray, tolerance: float) -> float:
    """The height holding the most points (weighted), refined to their mean."""
    if not len(z):
        return 0.0
    bins = np.arange(z.min() - tolerance, z.max() + 2 * tolerance, tolerance)
    hist, edges = np.histogram(z, bins=bins, weights=weight)
    window = np.convolve(hist, np.ones(3), mode="same")
    centre = edges[int(np.argmax(window))] + 0.5 * tolerance
    near = np.abs(z - centre) <= 1.5 * tolerance
    return float(np.average(z[near], weights=weight[near])) if near.any() else float(centre)


def denoised_depth(depth_mm: np.ndarray, size: int) -> np.ndarray:
    """A ``size`` x ``size`` median of the depth, holes kept as holes.

    Stereo noise is independent from pixel to pixel, and a median keeps the edges between an
    object and the table where a mean would smear points into the gap between them.
    """
    if size <= 1:
        return depth_mm
    from scipy.ndimage import median_filter  # heavy: scipy.ndimage, only when depth is denoised

    return np.where(depth_mm > 0, median_filter(depth_mm, size=size, mode="nearest"), 0).astype(np.uint16)


def _farthest_points(xyz: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    chosen = np.empty(k, np.int64)
    chosen[0] = rng.integers(len(xyz))
    dist = ((xyz - xyz[chosen[0]]) ** 2).sum(1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, ((xyz - xyz[chosen[i]]) ** 2).sum(1))
    return np.sort(chosen)


def scene_points(colour: np.ndarray, depth_mm: np.ndarray | None, camera: CameraSpec | None,
                 capture_joints: np.ndarray | None, chain: KinematicChain,
                 config: ScenePointsConfig = ScenePointsConfig()) -> ScenePoints:
    """The obstacle points of one frame (see the module docstring)."""
    if depth_mm is None:
        raise ScenePointsError("an RGB-D model needs the frame's aligned depth image; this frame has none")
    if camera is None:
        raise ScenePointsError("an RGB-D model needs the camera's pose in the robot base frame; this frame has none")
    if capture_joints is None:
        raise ScenePointsError("an RGB-D model needs the arm's configuration at capture (to remove its own "
                               "points); this frame has none")
    capture_joints = np.asarray(capture_joints, dtype=np.float64)
    if capture_joints.shape != (chain.n_joints,) or not np.isfinite(capture_joints).all():
        raise ScenePointsError(f"capture joints must be {chain.n_joints} finite values; got {capture_joints}")
    colour = np.asarray(colour)
    if colour.shape[:2] != np.shape(depth_mm):
        raise ScenePointsError(f"depth image is {np.shape(depth_mm)}, the colour image {colour.shape[:2]}: "
                               "depth must be aligned to colour (same size)")
    points, valid = point_map(denoised_depth(np.asarray(depth_mm), config.median_size), camera)
    xyz = points.reshape(-1, 3)
    keep = valid.reshape(-1)
    lo, hi = np.asarray(config.workspace_min), np.asarray(config.workspace_max)
    keep &= np.all((np.nan_to_num(xyz, nan=1e9) >= lo) & (np.nan_to_num(xyz, nan=-1e9) <= hi), axis=1)
    axes = _arm_axes(chain, capture_joints)
    if len(config.arm_radii) != len(axes):
        raise ScenePointsError(f"ScenePointsConfig.arm_radii: need one radius per link axis ({len(axes)}), "
                               f"got {len(config.arm_radii)}")
    index = np.flatnonzero(keep)
    n = config.max_points
    out_xyz, out_rgb = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32)
    out_valid, out_pixel = np.zeros(n, bool), np.full(n, -1, np.int64)
    if not len(index):
        return ScenePoints(out_xyz, out_rgb, out_valid, 0.0, out_pixel)
    rgb = colour.reshape(-1, colour.shape[-1])[index, :3].astype(np.float64) / 255.0
    # cells first: every later step then handles ~10x fewer points than pixels
    cell_xyz, cell_rgb, cell_pixel, counts = _voxel_means(xyz[index], rgb, index, config.voxel_size)
    scene = ~_inside_arm(cell_xyz, axes, np.asarray(config.arm_radii))
    cell_xyz, cell_rgb, cell_pixel, counts = cell_xyz[scene], cell_rgb[scene], cell_pixel[scene], counts[scene]
    height = _plane_height(cell_xyz[:, 2], counts.astype(np.float64), config.table_tolerance)
    above = np.flatnonzero(cell_xyz[:, 2] > height + config.table_tolerance)
    if len(above) > n:
        above = above[_farthest_points(cell_xyz[above], n, np.random.default_rng(config.seed))]
    k = len(above)
    out_xyz[:k], out_rgb[:k], out_pixel[:k], out_valid[:k] = cell_xyz[above], cell_rgb[above], cell_pixel[above], True
    return ScenePoints(out_xyz, out_rgb, out_valid, height, out_pixel)
