"""Frames from librealsense: a live camera or a recording, through the very same code.

``RealSenseFrames.camera(serial)`` opens a connected camera (a D435 on the arm's rig);
``RealSenseFrames.recording(path)`` plays back anything librealsense opens (``.db3``, and ROS 1
``.bag`` files that librealsense itself wrote). Both build one ``rs.config`` and differ in one
line, ``_config``: ``config.enable_device(serial)`` or
``config.enable_device_from_file(path, repeat_playback=False)``; the pipeline, ``rs.align
(rs.stream.color)``, the conversions and the checks are shared. So the tests, which have no
camera, run a live camera's code path on recordings written with ``rs.software_device``.

Each ``RealSenseFrame`` holds the colour image (RGB), librealsense's own colour-aligned depth as
it gives it (``aligned_depth``, depth-sensor z in ``depth_units``) and as episodes store it
(``depth_mm``: millimetres along the colour camera's axis, ``lapp_data.realsense.depth``), the
colour intrinsics (``PinholeIntrinsics``, OpenCV convention; ``depth_alignment.camera_spec``
makes a ``CameraSpec`` of them), librealsense's timestamp and the arm's joints at capture:
``joints`` is what the caller gives, a fixed configuration or a callable called once per frame
as soon as its frameset arrives (e.g. reading the arm's controller).

pyrealsense2 is optional: it is imported when a source starts, and its absence is a
``RealSenseError`` saying how to install it. This module imports neither pybullet nor torch, so
a planner can import it on its own.
"""

from __future__ import annotations

import math
import platform
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.realsense.depth import colour_axis_depth_mm
from lapp_data.realsense.playback import play_recording

Joints = Sequence[float] | Callable[[], Sequence[float]] | None
"""The arm's configuration at capture: fixed, read per frame, or unknown."""
COLOUR_CHANNELS = {"rgb8": (0, 1, 2), "bgr8": (2, 1, 0), "rgba8": (0, 1, 2), "bgra8": (2, 1, 0)}
WAIT_MS = 5000
"""How long to wait for a frameset before a camera is taken as gone (a recording: as played out)."""
POLL_MS = 50
"""How often a recording's playback is asked whether it has stopped, while no frameset comes."""
DEPTH_TOLERANCE_MS = 20.0
"""``every_frame``: how far (librealsense timestamps) a colour frame's depth frame may be (as ingest_real's)."""
WHEEL_PLATFORMS = {("linux", "x86_64"), ("win32", "AMD64")}
"""``(sys.platform, platform.machine())`` where PyPI has pyrealsense2 wheels (2.59.1; pyproject.toml's marker)."""


class RealSenseError(UserInputError):
    """librealsense cannot give the frames: missing SDK, no such camera or file, unusable streams."""


def import_pyrealsense2(needed_by: str = "") -> Any:
    """The pyrealsense2 module, or a ``RealSenseError`` (one line: what needs it, how to get it here)."""
    try:
        import pyrealsense2 as rs  # optional native SDK: only a source that talks to librealsense needs it
    except ImportError as exc:
        machine = (sys.platform, platform.machine())
        if machine in WHEEL_PLATFORMS:
            how = ("install it with `pip install pyrealsense2` and Debian's libusb-1.0-0 (`apt-get install "
                   "libusb-1.0-0`; `make venv` does both)")
        else:  # pyproject.toml's marker leaves it out here
            how = (f"PyPI has no pyrealsense2 wheel for {' '.join(machine)} (only Linux x86_64 and Windows x64): "
                   f"build librealsense with BUILD_PYTHON_BINDINGS=ON and put its pyrealsense2 on the path")
        raise RealSenseError(f"{needed_by + ': ' if needed_by else ''}pyrealsense2 is not usable ({exc}); {how}"
                             ) from None
    return rs


@dataclass(frozen=True)
class RealSenseFrame:
    index: int
    """0-based, among the frames this source gave."""
    frame_number: int
    """librealsense's colour frame number (a recording's colour message index, when none was dropped)."""
    colour: np.ndarray
    """H x W x 3 uint8 RGB."""
    aligned_depth: np.ndarray | None
    """H x W uint16, ``rs.align``'s output as it is: depth-sensor z in ``depth_units``; None without depth."""
    depth_mm: np.ndarray | None
    """H x W uint16 millimetres along the colour camera's axis (the episodes' convention), 0 = no reading."""
    depth_units: float | None
    intrinsics: PinholeIntrinsics
    """The colour stream's (``aligned_depth`` and ``depth_mm`` share it)."""
    timestamp_ms: float
    """librealsense's colour frame timestamp (ms, in ``timestamp_domain``)."""
    timestamp_domain: str
    joints: tuple[float, ...] | None
    """The arm's joint1..joint7 (rad) at capture, as the caller gave them."""


def _joints_now(joints: Joints, where: str) -> tuple[float, ...] | None:
    if joints is None:
        return None
    value = joints() if callable(joints) else joints
    q = tuple(float(v) for v in value)
    if len(q) != len(JOINT_NAMES) or not all(math.isfinite(v) for v in q):
        raise RealSenseError(f"{where}: joints: expected {len(JOINT_NAMES)} finite values (rad), got {list(q)}")
    return q


def _intrinsics(profile: Any) -> PinholeIntrinsics:
    i = profile.as_video_stream_profile().get_intrinsics()
    return PinholeIntrinsics(width=int(i.width), height=int(i.height), fx=float(i.fx), fy=float(i.fy),
                             cx=float(i.ppx), cy=float(i.ppy), distortion_model=str(i.model).split(".")[-1],
                             distortion=tuple(float(c) for c in i.coeffs))


def _extrinsic(from_profile: Any, to_profile: Any) -> RigidTransform:
    e = from_profile.get_extrinsics_to(to_profile)
    rotation = np.asarray(e.rotation, dtype=np.float64).reshape(3, 3).T  # rs2_extrinsics is column-major
    return RigidTransform(rotation=rotation, translation=np.asarray(e.translation, dtype=np.float64))


class RealSenseFrames:
    """Colour, aligned depth, intrinsics, timestamps and joints from librealsense (a context manager,
    iterated for its frames). Build one with ``camera`` or ``recording``."""

    def __init__(self, source: str, *, recording: bool, joints: Joints = None, wait_ms: int = WAIT_MS,
                 every_frame: bool = False, depth_tolerance_ms: float = DEPTH_TOLERANCE_MS):
        self.source, self.is_recording, self.joints, self.wait_ms = source, recording, joints, wait_ms
        self.every_frame, self.depth_tolerance_ms = every_frame, depth_tolerance_ms
        self.name = Path(source).name if recording else f"camera {source}"
        self._rs: Any = None
        self._pipeline: Any = None
        self._playback: Any = None
        self._played: Iterator[Any] | None = None
        self.device_name = self.device_serial = ""
        self.colour_frames: int | None = None
        """``every_frame``: how many colour frames the recording holds (known once started)."""
        self.has_depth: bool | None = None
        """``every_frame``: whether it has a depth stream (known once started)."""

    @classmethod
    def camera(cls, serial: str, *, joints: Joints = None, wait_ms: int = WAIT_MS) -> RealSenseFrames:
        """A connected camera by serial number (``rs-enumerate-devices -s`` lists them)."""
        return cls(str(serial), recording=False, joints=joints, wait_ms=wait_ms)

    @classmethod
    def recording(cls, path: Path | str, *, joints: Joints = None, wait_ms: int = WAIT_MS, every_frame: bool = False,
                  depth_tolerance_ms: float = DEPTH_TOLERANCE_MS) -> RealSenseFrames:
        """A recording librealsense plays back (``.db3``; a ``.bag`` that librealsense wrote).

        ``every_frame``: every colour frame in recording order, each with the depth frame nearest in
        timestamp within ``depth_tolerance_ms`` (``lapp_data.realsense.playback``: the sensors played
        directly, since ``rs.pipeline``'s syncer may drop the first framesets); otherwise the pipeline's
        framesets, as a camera gives them."""
        if not Path(path).is_file():
            raise RealSenseError(f"{path}: no such recording")
        return cls(str(path), recording=True, joints=joints, wait_ms=wait_ms, every_frame=every_frame,
                   depth_tolerance_ms=depth_tolerance_ms)

    def _config(self, rs: Any) -> Any:
        config = rs.config()
        if self.is_recording:  # the one line in which a recording differs from the camera
            config.enable_device_from_file(self.source, repeat_playback=False)
        else:
            config.enable_device(self.source)
        return config

    def __enter__(self) -> RealSenseFrames:
        rs = self._rs = import_pyrealsense2()
        if self.every_frame:
            played = play_recording(rs, self.source, self.name, self.depth_tolerance_ms, self.wait_ms)
            self.colour_frames, self.has_depth = len(played.frames["color"]), bool(played.frames["depth"])
            self._played = played.framesets()
            self._device_info(rs, played.device)
            return self
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(self._config(rs))
        except RuntimeError as exc:
            raise RealSenseError(f"{self.name}: librealsense cannot open it ({exc})") from None
        self._pipeline = pipeline
        device = profile.get_device()
        if self.is_recording:
            self._playback = device.as_playback()
            self._playback.set_real_time(False)  # every frame, as fast as it is read, none dropped for time
        self._device_info(rs, device)
        return self

    def _device_info(self, rs: Any, device: Any) -> None:
        for attr, info in (("device_name", rs.camera_info.name), ("device_serial", rs.camera_info.serial_number)):
            if device.supports(info):
                setattr(self, attr, str(device.get_info(info)))

    def __exit__(self, *exc_info) -> None:
        self._played = None  # the played frames are released with it
        if self._pipeline is not None:
            pipeline, self._pipeline = self._pipeline, None
            pipeline.stop()

    def __iter__(self) -> Iterator[RealSenseFrame]:
        if self._pipeline is None and self._played is None:
            raise RealSenseError(f"{self.name}: not started (use it as a context manager)")
        rs = self._rs
        align = rs.align(rs.stream.color)
        index = 0
        while True:
            frames = self._next_frames(rs) if self._played is None else next(self._played, None)
            if frames is None:
                return
            where = f"{self.name} frame {index}"
            joints = _joints_now(self.joints, where)
            yield self._frame(rs, align, frames, index, joints, where)
            index += 1

    def _next_frames(self, rs: Any) -> Any:
        """The next frameset; None when a recording has played out."""
        waited = 0
        while True:
            arrived, frames = self._pipeline.try_wait_for_frames(POLL_MS)
            if arrived:
                return frames
            waited += POLL_MS
            if self._playback is not None and self._playback.current_status() == rs.playback_status.stopped:
                return None
            if waited >= self.wait_ms:
                if self.is_recording:
                    return None
                raise RealSenseError(f"{self.name}: no frames for {self.wait_ms} ms: disconnected?")

    def _frame(self, rs: Any, align: Any, frames: Any, index: int, joints: tuple[float, ...] | None,
               where: str) -> RealSenseFrame:
        colour_frame = frames.get_color_frame()
        if not colour_frame:
            raise RealSenseError(f"{where}: no colour stream")
        colour_profile = colour_frame.get_profile()
        fmt = str(colour_profile.format()).split(".")[-1]
        if fmt not in COLOUR_CHANNELS:
            raise RealSenseError(f"{where}: colour format {fmt} unsupported; expected one of "
                                 f"{', '.join(COLOUR_CHANNELS)}")
        intrinsics = _intrinsics(colour_profile)
        aligned = depth_mm = units = None
        if frames.get_depth_frame():
            depth_profile = frames.get_depth_frame().get_profile()
            processed = align.process(frames)
            depth_frame = processed.get_depth_frame()
            units = float(depth_frame.get_units())
            aligned = np.asanyarray(depth_frame.get_data()).copy()
            depth_mm = colour_axis_depth_mm(aligned, units, intrinsics, _extrinsic(depth_profile, colour_profile))
        pixels = np.asanyarray(colour_frame.get_data())
        colour = np.ascontiguousarray(pixels[:, :, list(COLOUR_CHANNELS[fmt])])
        return RealSenseFrame(index=index, frame_number=int(colour_frame.get_frame_number()), colour=colour,
                              aligned_depth=aligned, depth_mm=depth_mm, depth_units=units, intrinsics=intrinsics,
                              timestamp_ms=float(colour_frame.get_timestamp()),
                              timestamp_domain=str(colour_frame.get_frame_timestamp_domain()).split(".")[-1],
                              joints=joints)


__all__ = ["COLOUR_CHANNELS", "DEPTH_TOLERANCE_MS", "POLL_MS", "WAIT_MS", "Joints", "RealSenseError", "RealSenseFrame",
           "RealSenseFrames",
           "import_pyrealsense2"]
