"""What reading an episode gives back: the episode, its frames, and the error every episode
module raises. Plain values, so the shard builder and the tests can hold episodes without
knowing how they were parsed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from lapp_data.scene import CameraSpec, SceneSpec
from lapp_data.specs import SpecError

ImageFormat = Literal["png", "jpeg"]


class EpisodeError(SpecError):
    """An episode file (or what is being written to it) is malformed; the message names the file and field."""


@dataclass(frozen=True)
class EpisodeImage:
    frame_index: int
    timestamp_ns: int
    format: ImageFormat
    data: bytes
    """The encoded PNG/JPEG bytes, as written (decode with PIL when needed)."""
    camera: CameraSpec
    """The frame's camera: intrinsics from ``/camera/calibration``, pose from ``/tf`` (else the
    scene camera's), near/far from the scene camera (MCAP does not carry them)."""
    depth_mm: np.ndarray | None = None
    """H x W uint16 millimetres aligned to the colour image (0 = no reading), read-only; None when
    the frame has no depth (RGB-only data, every version-1 episode)."""
    segmentation: np.ndarray | None = None
    """H x W uint16, read-only: 0 background, k object k-1 of the scene, ``SEGMENTATION_ROBOT``
    the robot; None when the frame has none (real data, version-1 episodes)."""
    capture_joints: np.ndarray | None = None
    """7 float32 radians, read-only: the arm's configuration when the image was taken; None when
    not recorded (version-1 episodes)."""
    capture_time_offset_ns: int | None = None
    """The capture joint state's stamp minus the image's (0 in sim); None without capture joints."""


@dataclass(frozen=True)
class Episode:
    path: Path
    sha256: str
    """Hex SHA-256 of the file's bytes as read: the dataset records which episode it was built from."""
    scene: SceneSpec
    producer: dict[str, str]
    images: list[EpisodeImage]
    """Frames in index order (0..F-1)."""
    joints: np.ndarray
    """S x 7 float32, row ``s`` is state id ``s``."""
    object_collision: np.ndarray
    """S x N bool, columns in scene object order."""
    object_distance: np.ndarray
    """S x N float32 signed distance (m); NaN where unknown."""
    table_collision: np.ndarray
    """S bool."""
    table_distance: np.ndarray
    """S float32; NaN where unknown."""
    state_timestamps_ns: np.ndarray
    """S int64 log times of the joint-state messages."""

    @property
    def num_states(self) -> int:
        return int(self.joints.shape[0])


__all__ = ["Episode", "EpisodeError", "EpisodeImage", "ImageFormat"]
