"""What goes with each colour frame of a real recording: its depth and the arm's configuration.

A colour frame of an episode carries, when the recording has them, a depth image aligned to
it and the joint state the arm was in when it was taken (``lapp_data.episode``, schema 2).
Both are matched to the frame on ``header.stamp``, the time the sensor took the message:
the recorder's log time adds each topic's own transport delay.

- **Depth** (``FrameDepth``): realsense-ros's ``aligned_depth_to_color`` is already in the
  colour camera and is converted to millimetres; the RealSense Viewer's depth sensor stream
  is scaled by its depth units and reprojected into the colour camera
  (``lapp_data.depth_alignment``). Every kept colour frame must have a depth frame within
  ``tolerance_ns`` of its stamp: a recording is RGB-D throughout or RGB only, never a mix.
- **Capture configuration** (``nearest``): the joint state nearest in stamp, with the offset
  (joint stamp minus image stamp) recorded, so a consumer can judge how stale it is.

Bad input raises ``BagError`` naming the bag, the topic (or field) and the value.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Literal

import numpy as np

from lapp_data.depth_alignment import (
    UINT16_ENCODINGS,
    PinholeIntrinsics,
    RigidTransform,
    align_depth_to_colour,
    depth_image_mm,
)
from lapp_data.point_map import DepthError
from lapp_data.rosbag import BagError, DepthFrame, DepthStream, RosbagSource

DepthSource = Literal["aligned_depth_to_color", "viewer_aligned", "rs_align", "none"]
"""The producer's ``depth`` record: how the episode's depth was made (``rs_align``: librealsense's own
``rs.align``, through ``lapp_sim.librealsense_episode``)."""
ALIGNED_MM_PER_UNIT = 0.001
"""realsense-ros publishes ``16UC1`` depth in millimetres (REP 118)."""
INTRINSICS_TOLERANCE_PX = 1e-3
"""How far aligned depth's ``camera_info`` may be from the colour's: realsense-ros copies it."""


def nearest(stamps: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each target, the index of the nearest stamp (the earlier on a tie) and its offset
    (stamp minus target, ns). ``stamps`` need not be sorted."""
    stamps = np.asarray(stamps, dtype=np.int64)
    targets = np.asarray(targets, dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    ordered = stamps[order]
    position = np.searchsorted(ordered, targets)
    before = np.clip(position - 1, 0, len(ordered) - 1)
    after = np.clip(position, 0, len(ordered) - 1)
    pick = np.where(np.abs(ordered[after] - targets) < np.abs(targets - ordered[before]), after, before)
    return order[pick], ordered[pick] - targets


class FrameDepth:
    """The depth of one recording's kept colour frames, read once, in recording order.

    ``colour_stamps`` maps each kept colour frame index to its stamp. Construction checks
    the depth stream's calibration and finds every frame's match, so a recording whose depth
    cannot be used fails before anything is written.
    """

    def __init__(self, bag: RosbagSource, stream: DepthStream, color_topic: str, color_info_topic: str,
                 colour: PinholeIntrinsics, colour_stamps: dict[int, int], tolerance_ns: int):
        self.bag, self.stream, self.colour, self.color_topic = bag, stream, colour, color_topic
        self.source: DepthSource = "aligned_depth_to_color" if stream.layout == "aligned_depth_to_color" \
            else "viewer_aligned"
        depth_info = bag.camera_info(stream.camera_info_topic)
        self.depth_units: float | None = None
        self.depth_to_colour: RigidTransform | None = None
        if stream.layout == "aligned_depth_to_color":
            self._check_aligned_calibration(depth_info, color_info_topic)
        else:
            self.depth_units = bag.viewer_depth_units(stream.topic)
            self.depth_to_colour = bag.viewer_extrinsic(stream.topic, color_topic)
        self.depth_info = depth_info
        self._match = self._match_frames(colour_stamps, tolerance_ns)
        self._last_use = {j: i for i, j in sorted(self._match.items())}
        self._frames: Iterator[DepthFrame] = bag.iter_depth_frames(stream.topic, set(self._match.values()))
        self._read: dict[int, np.ndarray] = {}

    def _check_aligned_calibration(self, depth: PinholeIntrinsics, color_info_topic: str) -> None:
        for field in ("width", "height", "fx", "fy", "cx", "cy"):
            got, want = getattr(depth, field), getattr(self.colour, field)
            if abs(got - want) > INTRINSICS_TOLERANCE_PX:
                raise BagError(f"{self.bag.name}: {self.stream.camera_info_topic}: {field}: {got} but the colour "
                               f"camera's {color_info_topic} has {want}: aligned depth must have the colour "
                               f"image's size and intrinsics")

    def _match_frames(self, colour_stamps: dict[int, int], tolerance_ns: int) -> dict[int, int]:
        stamps = np.asarray(self.bag.header_stamps(self.stream.topic), dtype=np.int64)
        if stamps.size == 0:
            raise BagError(f"{self.bag.name}: {self.stream.topic}: no depth frames")
        values, counts = np.unique(stamps, return_counts=True)
        if (counts > 1).any():
            raise BagError(f"{self.bag.name}: {self.stream.topic}: header.stamp: {int(counts.max())} depth frames "
                           f"share the stamp {int(values[counts.argmax()])} ns; frames cannot be matched by stamp")
        colour_index = np.asarray(list(colour_stamps), dtype=np.int64)
        depth_index, offset = nearest(stamps, np.asarray(list(colour_stamps.values()), dtype=np.int64))
        far = np.abs(offset) > tolerance_ns
        if far.any():
            k = int(np.argmax(far))
            raise BagError(f"{self.bag.name}: {self.stream.topic}: no depth frame within {tolerance_ns / 1e6:g} ms "
                           f"of {self.color_topic} frame {int(colour_index[k])} (the nearest, depth frame "
                           f"{int(depth_index[k])}, is {offset[k] / 1e6:+.3f} ms away); every colour frame "
                           f"needs its depth frame")
        return {int(i): int(j) for i, j in zip(colour_index, depth_index, strict=True)}

    def depth_mm(self, colour_index: int) -> np.ndarray:
        """The ``16UC1`` millimetre image, in the colour camera, of kept colour frame ``colour_index``."""
        j = self._match[colour_index]
        while j not in self._read:
            frame = next(self._frames, None)
            if frame is None:
                raise BagError(f"{self.bag.name}: {self.stream.topic}: depth frame {j} listed but not read: "
                               f"truncated bag?")
            self._read[frame.index] = self._to_colour_mm(frame)
        depth = self._read[j]
        if self._last_use[j] == colour_index:
            del self._read[j]
        return depth

    def _to_colour_mm(self, frame: DepthFrame) -> np.ndarray:
        where = f"{self.bag.name}: {self.stream.topic} frame {frame.index}"
        height, width = frame.pixels.shape
        if self.stream.layout == "aligned_depth_to_color":
            if (width, height) != (self.colour.width, self.colour.height):
                raise BagError(f"{where}: image is {width}x{height} but the colour images are "
                               f"{self.colour.width}x{self.colour.height} ({self.color_topic}): aligned depth "
                               f"must have the colour image's size")
            units = ALIGNED_MM_PER_UNIT if frame.encoding in UINT16_ENCODINGS else None
            return depth_image_mm(frame.pixels, frame.encoding, units)
        if (width, height) != (self.depth_info.width, self.depth_info.height):
            raise BagError(f"{where}: image is {width}x{height} but {self.stream.camera_info_topic} says "
                           f"{self.depth_info.width}x{self.depth_info.height}")
        try:
            return align_depth_to_colour(frame.pixels, encoding=frame.encoding, depth_units=self.depth_units,
                                         depth_intrinsics=self.depth_info, colour_intrinsics=self.colour,
                                         depth_to_colour=self.depth_to_colour)
        except DepthError as exc:
            raise BagError(f"{where}: {exc}") from None


__all__ = ["ALIGNED_MM_PER_UNIT", "INTRINSICS_TOLERANCE_PX", "DepthSource", "FrameDepth", "nearest"]
