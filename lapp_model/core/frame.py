"""One camera frame as both models take it: colour, aligned depth, the camera and the arm.

The RGB-D model reads all of it (:mod:`lapp_model.rgbd.scene_points`); the RGB model reads the
colour. A frame comes from an episode, a shard row (:func:`frame_from_encoded`, the one decoder of
its images), decoded arrays (:func:`frame_from_arrays`), a RealSense
recording or a live camera; nothing here knows which.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_data.image_codec import decode_colour, decode_depth_png
from lapp_data.scene import CameraSpec, Pose

__all__ = ["RgbdFrame", "frame_from_arrays", "frame_from_encoded"]


@dataclass(frozen=True)
class RgbdFrame:
    """What an RGB-D model is conditioned on: one camera frame and where it was taken from."""

    colour: np.ndarray
    """H x W x 3 uint8."""
    depth_mm: np.ndarray | None
    """H x W uint16 millimetres aligned to ``colour`` (0 = no reading)."""
    camera: CameraSpec | None
    """Intrinsics and the optical frame's pose in the robot base frame (None: not calibrated)."""
    capture_joints: np.ndarray | None
    """The arm's 7 joint angles (rad) when the frame was taken."""


def frame_from_arrays(colour: np.ndarray, depth_mm: np.ndarray | None, intrinsics: np.ndarray,
                      camera_to_base: np.ndarray | None, capture_joints: np.ndarray | None) -> RgbdFrame:
    """An :class:`RgbdFrame` from a shard row's arrays (NaN pose or joints = unknown)."""
    camera = None
    if camera_to_base is not None and np.isfinite(camera_to_base).all():
        h, w = colour.shape[:2]
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        camera = CameraSpec(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy,
                            pose=Pose.from_matrix(np.asarray(camera_to_base, dtype=np.float64).reshape(4, 4)))
    if capture_joints is not None and not np.isfinite(capture_joints).all():
        capture_joints = None
    return RgbdFrame(colour=colour, depth_mm=depth_mm, camera=camera, capture_joints=capture_joints)


def frame_from_encoded(colour: bytes, depth_png: bytes | None, intrinsics: np.ndarray,
                       camera_to_base: np.ndarray | None, capture_joints: np.ndarray | None,
                       where: str = "frame") -> RgbdFrame:
    """An :class:`RgbdFrame` from a shard's encoded images (colour PNG/JPEG, 16-bit depth PNG in mm;
    ``None``: no depth) and its arrays; a file that does not decode raises naming ``where``."""
    depth_mm = None if depth_png is None else decode_depth_png(depth_png, f"{where}: depth")
    return frame_from_arrays(decode_colour(colour, f"{where}: colour"), depth_mm, intrinsics, camera_to_base,
                             capture_joints)
