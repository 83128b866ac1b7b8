"""Writing a librealsense recording (``.db3``) from numpy frames: a software device and its recorder.

``record_frames`` builds an ``rs.software_device`` with a depth sensor ("Stereo Module": Z16, its
read-only ``depth_units`` option) and a colour sensor ("RGB Camera": RGB8), registers the depth ->
colour extrinsic and the device's name and serial number, and records it with ``rs.recorder``: the
file is what the RealSense SDK writes for a camera (the Viewer's topics, the options and extrinsics
as text, PNG colour and ``compressedDepth`` depth, or raw images when ``compress`` is off), so every
reader of recordings, librealsense's included, opens it as it opens a camera's. Frame ``i`` is
stamped ``i / fps`` seconds (librealsense's hardware clock) and numbered ``i``; the recorder adds
its own wall-clock log times, which ``lapp_data.realsense.canonical`` replaces where the bytes must
repeat. Used by ``lapp_sim.proxy_db3`` (proxy-real recordings) and the tests' recordings.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.realsense.frames import import_pyrealsense2

FRAME_GAP_S = 0.03
"""A pause after each frameset: librealsense's recorder writes from its own thread."""


@dataclass(frozen=True)
class RecordedDevice:
    """What a recording says of its camera besides the frames."""

    colour: PinholeIntrinsics | None
    """The colour stream's size and intrinsics (OpenCV convention); None: no colour stream."""
    depth: PinholeIntrinsics | None
    """The depth stream's; None: no depth stream."""
    depth_units: float = 0.001
    depth_to_colour: RigidTransform | None = None
    """``p_colour = R p_depth + t``; with both streams, the identity when None."""
    name: str = "Intel RealSense D435"
    serial: str = "000000000000"
    fps: int = 30


def _intrinsics(rs: Any, k: PinholeIntrinsics) -> Any:
    i = rs.intrinsics()
    i.width, i.height = k.width, k.height
    i.fx, i.fy, i.ppx, i.ppy = k.fx, k.fy, k.cx, k.cy
    i.model = rs.distortion.brown_conrady
    i.coeffs = [0.0] * 5
    return i


def _add_stream(rs: Any, sensor: Any, kind: Any, uid: int, k: PinholeIntrinsics, fps: int, bpp: int, fmt: Any) -> Any:
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = kind, 0, uid
    stream.width, stream.height = k.width, k.height
    stream.fps, stream.bpp, stream.fmt = fps, bpp, fmt
    stream.intrinsics = _intrinsics(rs, k)
    return sensor.add_video_stream(stream)


def record_frames(path: Path, device: RecordedDevice, frames: Iterable[tuple[np.ndarray | None, np.ndarray | None]],
                  *, compress: bool = True, gap_s: float = FRAME_GAP_S) -> Path:
    """Record ``frames``, ``(colour H x W x 3 uint8 RGB, depth H x W uint16 in depth units)`` pairs (None
    for a stream the device lacks), to ``path`` with librealsense's recorder (module docstring)."""
    rs = import_pyrealsense2()
    software = rs.software_device()
    streams = []
    if device.depth is not None:
        depth_sensor = software.add_sensor("Stereo Module")
        depth_profile = _add_stream(rs, depth_sensor, rs.stream.depth, 0, device.depth, device.fps, 2, rs.format.z16)
        depth_sensor.add_read_only_option(rs.option.depth_units, float(device.depth_units))
        streams.append((depth_sensor, depth_profile, 2, device.depth.width, 1))
    if device.colour is not None:
        colour_sensor = software.add_sensor("RGB Camera")
        colour_profile = _add_stream(rs, colour_sensor, rs.stream.color, 1, device.colour, device.fps, 3,
                                     rs.format.rgb8)
        streams.append((colour_sensor, colour_profile, 3, device.colour.width, 0))
    if device.depth is not None and device.colour is not None:
        transform = device.depth_to_colour or RigidTransform(rotation=np.eye(3), translation=np.zeros(3))
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [float(v) for v in np.asarray(transform.rotation, dtype=np.float64).T.reshape(-1)]
        extrinsics.translation = [float(v) for v in np.asarray(transform.translation, dtype=np.float64)]
        depth_profile.register_extrinsics_to(colour_profile, extrinsics)  # rotation column-major, as rs2 keeps it
    software.register_info(rs.camera_info.name, device.name)
    software.register_info(rs.camera_info.serial_number, device.serial)
    recorder = rs.recorder(str(path), software, compress)
    for sensor, profile, *_ in streams:
        sensor.open(profile)
        sensor.start(lambda frame: None)
    for i, pair in enumerate(frames):
        for sensor, profile, bpp, width, slot in streams:
            pixels = np.ascontiguousarray(pair[slot])
            frame = rs.software_video_frame()
            frame.pixels, frame.bpp, frame.stride = pixels, bpp, width * bpp
            frame.timestamp, frame.domain, frame.frame_number = i * 1000.0 / device.fps, \
                rs.timestamp_domain.hardware_clock, i
            frame.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(frame)
        time.sleep(gap_s)
    for sensor, *_ in streams:
        sensor.stop()
        sensor.close()
    del recorder  # closes the file
    return Path(path)


__all__ = ["FRAME_GAP_S", "RecordedDevice", "record_frames"]
