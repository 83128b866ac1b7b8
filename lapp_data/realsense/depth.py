"""librealsense's colour-aligned depth in the project's convention: millimetres along the colour axis.

``rs2::align`` (``rs.align(rs.stream.color)``) moves each depth pixel into the colour image but
keeps its value: the depth along the *depth* sensor's optical axis. Episodes store depth along
the *colour* camera's axis (``lapp_data.depth_alignment``), so that a depth image and the colour
intrinsics deproject to true points. The two differ by the extrinsic's share of the depth: for a
pixel ``(u, v)`` of the colour image, its ray ``r = ((u - cx) / fx, (v - cy) / fy, 1)`` meets the
surface at ``P = s r`` (colour frame); that point's depth in the depth frame is
``z_d = (Rᵀ (P - t))_z``, so ``s = (z_d + (Rᵀ t)_z) / (Rᵀ r)_z`` and the colour-axis depth is
``s`` itself. ``colour_axis_depth_mm`` does that per pixel, exactly, for any rigid extrinsic.
"""

from __future__ import annotations

import numpy as np

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.point_map import metres_to_depth_image


def colour_axis_depth_mm(aligned: np.ndarray, depth_units: float, colour: PinholeIntrinsics,
                         depth_to_colour: RigidTransform) -> np.ndarray:
    """``rs.align``'s H x W uint16 output (depth-sensor z, in ``depth_units`` metres, 0 = none) ->
    ``16UC1`` millimetres along the colour camera's axis, 0 = no reading."""
    aligned = np.asarray(aligned)
    if aligned.shape != (colour.height, colour.width):
        raise ValueError(f"aligned depth is {aligned.shape[::-1]} (width, height) but the colour camera is "
                         f"{colour.width}x{colour.height}")
    rotation_t = np.asarray(depth_to_colour.rotation, dtype=np.float64).T
    translation = np.asarray(depth_to_colour.translation, dtype=np.float64)
    rows, cols = np.nonzero(aligned > 0)
    z_depth = aligned[rows, cols].astype(np.float64) * depth_units
    ray = np.stack([(cols - colour.cx) / colour.fx, (rows - colour.cy) / colour.fy, np.ones(len(rows))])
    along = rotation_t[2] @ ray  # (Rᵀ r)_z
    offset = float(rotation_t[2] @ translation)  # (Rᵀ t)_z
    with np.errstate(divide="ignore", invalid="ignore"):
        z_colour = (z_depth + offset) / along
    z_colour = np.where(np.isfinite(z_colour) & (z_colour > 0), z_colour, np.nan)
    out = np.zeros(aligned.shape, dtype=np.uint16)
    out[rows, cols] = metres_to_depth_image(z_colour)
    return out


__all__ = ["colour_axis_depth_mm"]
