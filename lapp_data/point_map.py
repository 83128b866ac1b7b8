"""Depth image + camera -> 3-D points in the robot base frame, and back.

A depth image alone says how far each pixel is along the optical axis; a model that checks
the arm against the scene needs those readings as points in the frame the arm lives in.
This module is that conversion, in numpy only, so that the shards, the validator and a
model can all use it without a simulator.

Conventions
-----------
- Depth is realsense-ros's ``aligned_depth_to_color`` image: ``16UC1``, H x W uint16
  millimetres along the optical axis (z, not ray length), 0 = no reading.
- ``CameraSpec.pose`` is the optical frame in the robot base (world) frame, OpenCV style
  (x right, y down, z forward); the intrinsics are pinhole ``fx, fy, cx, cy``.
- Pixel ``(row, col)`` has its centre at image coordinates ``(u, v) = (col + c, row + c)``
  with ``c = pixel_centre``. ``CameraSpec`` intrinsics follow the renderer's convention
  (``c = 0.5``, ``lapp_sim.render.PIXEL_CENTRE``), the default here; intrinsics taken
  straight from a ROS ``camera_info`` or librealsense follow OpenCV (``c = 0``).

Arithmetic is written element by element (no matrix products) so that a plain per-pixel
loop computes bit for bit the same numbers; the alignment tests rely on that.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.scene import CameraSpec

CAMERA_SPEC_PIXEL_CENTRE = 0.5
"""Image coordinate of the centre of pixel column (row) 0 in ``CameraSpec`` intrinsics."""
OPENCV_PIXEL_CENTRE = 0.0
"""The same for OpenCV / ROS ``camera_info`` / librealsense intrinsics."""
MM_PER_M = 1000.0
MAX_DEPTH_MM = np.iinfo(np.uint16).max
"""The largest reading a ``16UC1`` millimetre image can hold (65.535 m)."""


class DepthError(UserInputError):
    """A depth image or its camera parameters are unusable; the message names the field and value."""


class PointMap(NamedTuple):
    points: np.ndarray
    """H x W x 3 float64 points (m) in the robot base frame; NaN where ``valid`` is False."""
    valid: np.ndarray
    """H x W bool: the pixel had a depth reading."""


class Projection(NamedTuple):
    pixels: np.ndarray
    """... x 2 float64 ``(col, row)`` in pixel units: pixel ``(r, c)``'s centre is ``(c, r)``,
    so ``np.rint`` gives the pixel a point lands in. NaN for points not in front of the camera."""
    depth: np.ndarray
    """... float64 depth along the optical axis (m); points behind the camera keep their (<= 0) z."""


def check_depth_image(depth_mm: np.ndarray, width: int, height: int, field: str = "depth") -> None:
    """Raise ``DepthError`` unless ``depth_mm`` is an H x W uint16 image of the given size."""
    if not isinstance(depth_mm, np.ndarray) or depth_mm.dtype != np.uint16:
        dtype = getattr(depth_mm, "dtype", type(depth_mm).__name__)
        raise DepthError(f"{field}: a 16UC1 depth image must be uint16 millimetres, got dtype {dtype}")
    if depth_mm.shape != (height, width):
        raise DepthError(f"{field}: shape {depth_mm.shape} does not match the intrinsics' "
                         f"{height} x {width} (height x width)")


def rigid_transform(rotation: np.ndarray, translation: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """``rotation @ p + translation`` for every point of ``xyz`` (... x 3), element by element."""
    r, t = np.asarray(rotation, dtype=np.float64), np.asarray(translation, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    return np.stack([r[i, 0] * x + r[i, 1] * y + r[i, 2] * z + t[i] for i in range(3)], axis=-1)


def deproject(u: np.ndarray, v: np.ndarray, z_m: np.ndarray, fx: float, fy: float, cx: float,
              cy: float) -> np.ndarray:
    """Image coordinates ``(u, v)`` at depths ``z_m`` (m; broadcastable) -> optical-frame points (... x 3)."""
    x = (u - cx) / fx * z_m
    y = (v - cy) / fy * z_m
    return np.stack(np.broadcast_arrays(x, y, z_m), axis=-1)


def backproject(z_m: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                pixel_centre: float = CAMERA_SPEC_PIXEL_CENTRE) -> np.ndarray:
    """H x W depths (m) -> H x W x 3 points in the optical frame (x right, y down, z forward)."""
    h, w = z_m.shape
    u = np.arange(w, dtype=np.float64)[None, :] + pixel_centre
    v = np.arange(h, dtype=np.float64)[:, None] + pixel_centre
    return deproject(u, v, z_m, fx, fy, cx, cy)


def project(xyz: np.ndarray, fx: float, fy: float, cx: float, cy: float,
            pixel_centre: float = CAMERA_SPEC_PIXEL_CENTRE) -> Projection:
    """Optical-frame points (... x 3) -> pixel coordinates and depth (see ``Projection``)."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    in_front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.where(in_front, fx * x / z + cx - pixel_centre, np.nan)
        row = np.where(in_front, fy * y / z + cy - pixel_centre, np.nan)
    return Projection(pixels=np.stack([col, row], axis=-1), depth=np.asarray(z, dtype=np.float64))


def point_map(depth_mm: np.ndarray, camera: CameraSpec,
              pixel_centre: float = CAMERA_SPEC_PIXEL_CENTRE) -> PointMap:
    """Every pixel of a ``16UC1`` depth image as a point in the robot base frame."""
    check_depth_image(depth_mm, camera.width, camera.height)
    valid = depth_mm > 0
    z_m = np.where(valid, depth_mm.astype(np.float64) / MM_PER_M, np.nan)
    optical = backproject(z_m, camera.fx, camera.fy, camera.cx, camera.cy, pixel_centre)
    pose = camera.pose.matrix()
    return PointMap(points=rigid_transform(pose[:3, :3], pose[:3, 3], optical), valid=valid)


def project_to_camera(points: np.ndarray, camera: CameraSpec,
                      pixel_centre: float = CAMERA_SPEC_PIXEL_CENTRE) -> Projection:
    """Base-frame points (... x 3) -> where ``camera`` sees them: pixel coordinates and depth."""
    base_to_optical = np.linalg.inv(camera.pose.matrix())
    optical = rigid_transform(base_to_optical[:3, :3], base_to_optical[:3, 3],
                              np.asarray(points, dtype=np.float64))
    return project(optical, camera.fx, camera.fy, camera.cx, camera.cy, pixel_centre)


def metres_to_depth_image(z_m: np.ndarray) -> np.ndarray:
    """Depths (m) -> ``16UC1`` millimetres, rounded to the nearest mm.

    No reading (0) where the depth is not finite, not positive, rounds to 0 mm or does not
    fit in 16 bits: a reading that cannot be stored is dropped, not clipped to a wrong value.
    """
    with np.errstate(invalid="ignore"):
        mm = np.rint(np.asarray(z_m, dtype=np.float64) * MM_PER_M)
        keep = np.isfinite(mm) & (mm > 0) & (mm <= MAX_DEPTH_MM)
    return np.where(keep, mm, 0).astype(np.uint16)
