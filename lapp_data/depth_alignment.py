"""Reproject a depth sensor's image into the colour camera (RealSense Viewer bags).

A realsense-ros recording can carry ``aligned_depth_to_color``: depth already resampled into
the colour camera. A RealSense Viewer bag carries only the depth sensor's own stream, in its
own intrinsics and optical frame, beside the depth->colour extrinsic and the sensor's depth
units. This module does the alignment librealsense's ``rs2::align`` does, so that both bag
layouts give the same thing: an H_c x W_c ``16UC1`` image in millimetres, 0 = no reading,
with the colour camera's size, intrinsics and optical frame.

How a depth pixel lands (as in librealsense): its square footprint (the pixel's two opposite
corners, at its depth) is deprojected, moved into the colour frame and projected; it fills
every colour pixel whose centre lies in the projected footprint (half-open, so with identical
cameras each depth pixel fills exactly its own pixel, and a finer colour image is covered
without holes). Where footprints overlap, the nearest surface wins (a z-buffer). The stored
value is the depth along the *colour* camera's axis (librealsense keeps the depth sensor's
value; the two differ by the baseline's share of the depth), so the result is a true depth
image of the colour camera for ``lapp_data.point_map``.

Lens distortion is not modelled: the D4xx depth stream has none and its colour stream reports
zero coefficients; depth intrinsics with non-zero coefficients are refused.

``PinholeIntrinsics`` is the one bag-side pinhole type: what a ROS ``camera_info`` or
librealsense says, in their (OpenCV) convention that pixel 0's centre is image coordinate 0.
``camera_spec`` is the one conversion to a ``CameraSpec``, whose renderer convention puts
that centre at 0.5: without the shift, every real image would be half a pixel off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lapp_data.point_map import (
    CAMERA_SPEC_PIXEL_CENTRE,
    OPENCV_PIXEL_CENTRE,
    DepthError,
    deproject,
    metres_to_depth_image,
    project,
    rigid_transform,
)
from lapp_data.scene import CameraSpec, Pose

UINT16_ENCODINGS = ("16UC1", "mono16")
"""uint16 in the sensor's depth units: ``16UC1`` (realsense-ros, millimetres) and ``mono16``
(what librealsense, and so the RealSense Viewer, names its Z16 depth format)."""
ENCODINGS = (*UINT16_ENCODINGS, "32FC1")
"""``32FC1``: float32 metres (realsense-ros)."""
ROTATION_TOLERANCE = 1e-6
"""How far ``R Rᵀ`` may be from the identity and ``det R`` from 1 for a rotation."""


@dataclass(frozen=True)
class PinholeIntrinsics:
    """One stream's pinhole model as a bag gives it: image size and ``fx, fy, cx, cy`` (pixels),
    OpenCV convention (pixel 0's centre at image coordinate 0), and its lens distortion."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = ""
    distortion: tuple[float, ...] = ()
    """The coefficients as recorded; episodes store pinhole intrinsics, so they are not applied."""

    @property
    def distorted(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    def check(self, name: str) -> None:
        for field in ("width", "height"):
            value = getattr(self, field)
            if int(value) != value or value <= 0:
                raise DepthError(f"{name}.{field}: must be a positive whole number of pixels, got {value}")
        for field in ("fx", "fy"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0):
                raise DepthError(f"{name}.{field}: focal length must be positive and finite, got {value}")
        for field in ("cx", "cy"):
            value = getattr(self, field)
            if not math.isfinite(value):
                raise DepthError(f"{name}.{field}: principal point must be finite, got {value}")


def camera_spec(intrinsics: PinholeIntrinsics, pose: Pose) -> CameraSpec:
    """The ``CameraSpec`` of a bag's stream at ``pose``: the principal point moves from the
    OpenCV convention to ``CameraSpec``'s, so that a point projects to the same pixel by both."""
    shift = CAMERA_SPEC_PIXEL_CENTRE - OPENCV_PIXEL_CENTRE
    return CameraSpec(width=intrinsics.width, height=intrinsics.height, fx=intrinsics.fx, fy=intrinsics.fy,
                      cx=intrinsics.cx + shift, cy=intrinsics.cy + shift, pose=pose)


@dataclass(frozen=True)
class RigidTransform:
    """``p_colour = rotation @ p_depth + translation`` (metres; rotation row-major 3 x 3).

    librealsense's ``rs2_extrinsics.rotation`` is column-major: transpose it on reading.
    """

    rotation: np.ndarray
    translation: np.ndarray

    def check(self, name: str) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64)
        if r.shape != (3, 3) or not np.isfinite(r).all():
            raise DepthError(f"{name}.rotation: must be a finite 3 x 3 matrix, got {r.tolist()}")
        error = float(np.abs(r @ r.T - np.eye(3)).max())
        det = float(np.linalg.det(r))
        if error > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
            raise DepthError(f"{name}.rotation: not a rotation (|R R^T - I| = {error:.3g}, det = {det:.9g}): "
                             f"{r.tolist()}")
        if t.shape != (3,) or not np.isfinite(t).all():
            raise DepthError(f"{name}.translation: must be 3 finite numbers (m), got {t.tolist()}")


def depth_to_metres(depth: np.ndarray, encoding: str, depth_units: float | None) -> np.ndarray:
    """A raw depth image -> float64 metres, NaN where there is no reading.

    ``16UC1`` / ``mono16`` need the sensor's ``depth_units`` (metres per unit, e.g. 0.001);
    ``32FC1`` is metres already and takes none.
    """
    if encoding in UINT16_ENCODINGS:
        if not isinstance(depth, np.ndarray) or depth.dtype != np.uint16:
            raise DepthError(f"encoding: {encoding} depth must be uint16, got dtype {getattr(depth, 'dtype', None)}")
        if depth_units is None:
            raise DepthError(f"depth_units: missing; a {encoding} depth image needs the sensor's metres per unit")
        if not (math.isfinite(depth_units) and depth_units > 0):
            raise DepthError(f"depth_units: must be positive metres per unit, got {depth_units}")
        return np.where(depth > 0, depth.astype(np.float64) * depth_units, np.nan)
    if encoding == "32FC1":
        if not isinstance(depth, np.ndarray) or depth.dtype != np.float32:
            raise DepthError(f"encoding: 32FC1 depth must be float32, got dtype {getattr(depth, 'dtype', None)}")
        if depth_units is not None:
            raise DepthError(f"depth_units: 32FC1 depth is in metres and takes none, got {depth_units}")
        z = depth.astype(np.float64)
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(z) & (z > 0), z, np.nan)
    raise DepthError(f"encoding: unknown depth encoding {encoding!r}; expected one of {', '.join(ENCODINGS)}")


def depth_image_mm(depth: np.ndarray, encoding: str, depth_units: float | None) -> np.ndarray:
    """A raw depth image already in the colour camera (``aligned_depth_to_color``) -> ``16UC1``
    millimetres, with ``point_map.metres_to_depth_image``'s rules for readings it cannot hold."""
    return metres_to_depth_image(depth_to_metres(depth, encoding, depth_units))


def align_depth_to_colour(depth: np.ndarray, *, encoding: str, depth_units: float | None,
                          depth_intrinsics: PinholeIntrinsics, colour_intrinsics: PinholeIntrinsics,
                          depth_to_colour: RigidTransform) -> np.ndarray:
    """The depth sensor's image as a ``16UC1`` millimetre image of the colour camera.

    See the module docstring for how pixels land.
    """
    depth_intrinsics.check("depth_intrinsics")
    colour_intrinsics.check("colour_intrinsics")
    if depth_intrinsics.distorted:
        raise DepthError(f"depth_intrinsics.distortion: the depth stream must be undistorted, got "
                         f"{depth_intrinsics.distortion_model or 'unnamed'} {list(depth_intrinsics.distortion)}")
    depth_to_colour.check("depth_to_colour")
    if not isinstance(depth, np.ndarray) or depth.shape != (depth_intrinsics.height, depth_intrinsics.width):
        raise DepthError(f"depth: shape {getattr(depth, 'shape', None)} does not match depth_intrinsics' "
                         f"{depth_intrinsics.height} x {depth_intrinsics.width} (height x width)")
    z_m = depth_to_metres(depth, encoding, depth_units)

    rows, cols = np.nonzero(np.isfinite(z_m))
    z = z_m[rows, cols]
    d, c = depth_intrinsics, colour_intrinsics
    pixel_centre = OPENCV_PIXEL_CENTRE
    u = cols + pixel_centre
    v = rows + pixel_centre

    def to_colour(du: float, dv: float):
        xyz = rigid_transform(depth_to_colour.rotation, depth_to_colour.translation,
                              deproject(u + du, v + dv, z, d.fx, d.fy, d.cx, d.cy))
        return xyz[:, 2], project(xyz, c.fx, c.fy, c.cx, c.cy, pixel_centre).pixels

    z_colour, _ = to_colour(0.0, 0.0)
    z_first, first = to_colour(-0.5, -0.5)
    z_last, last = to_colour(0.5, 0.5)
    ok = (z_colour > 0) & (z_first > 0) & (z_last > 0)
    first, last, z_colour = first[ok], last[ok], z_colour[ok]

    # Colour pixels k whose centre lies in [a, b): ceil(a) <= k <= ceil(b) - 1, clipped to the image.
    lo = np.ceil(np.minimum(first, last))
    hi = np.ceil(np.maximum(first, last)) - 1
    lo = np.maximum(lo, 0).astype(np.int64)
    hi = np.minimum(hi, [c.width - 1, c.height - 1]).astype(np.int64)
    spans = hi - lo + 1
    covers = (spans > 0).all(axis=1)
    lo, spans, z_colour = lo[covers], spans[covers], z_colour[covers]

    flat, z_hit = _expand_footprints(lo, spans, z_colour, c.width)
    order = np.lexsort((z_hit, flat))
    flat, z_hit = flat[order], z_hit[order]
    nearest = np.r_[True, flat[1:] != flat[:-1]]
    aligned = np.zeros(c.height * c.width, dtype=np.uint16)
    aligned[flat[nearest]] = metres_to_depth_image(z_hit[nearest])
    return aligned.reshape(c.height, c.width)


def _expand_footprints(lo: np.ndarray, spans: np.ndarray, z: np.ndarray, width: int):
    """Every (flat colour index, depth) pair that the footprints ``lo .. lo + spans - 1`` cover."""
    counts = spans[:, 0] * spans[:, 1]
    owner = np.repeat(np.arange(len(counts)), counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    span_x = spans[owner, 0]
    col = lo[owner, 0] + k % span_x
    row = lo[owner, 1] + k // span_x
    return row * width + col, z[owner]
