"""Where ``python -m planning.plan`` takes its one frame from: a ``FrameSource``.

A source reads one ``SourcedFrame``: the ``lapp_model.RgbdFrame`` LACO is conditioned on (colour,
aligned depth, the camera's pose in the robot base frame, the capture joints), the scene it comes
with when it has one (for the recording's table and objects; None for a camera), and a description
for ``plan.json``. The planner never knows which source it was:

- ``EpisodeFrame``: frame ``K`` of an episode MCAP (``sim_render``'s, or a real recording ``ingest_real``
  wrote); ``python -m planning.plan --episode FILE --frame K``;
- ``RecordingFrame``: colour frame ``K`` of a RealSense recording (``.db3``, ROS 1 ``.bag``, ROS 2 bag
  folder) read by the pure reader as ``ingest_real`` reads it, with no label file; the camera pose from a
  rig file, the joints from the recording's joint-state topic or given; ``--recording FILE --rig RIG``;
- ``LibrealsenseFrame``: a frameset librealsense gives of a live camera (``--realsense [SERIAL] --rig RIG
  --start-joints ...``) or of a recording; the two differ in one line (its docstring).

A rig-based source has no scene (``SourcedFrame.scene`` None): what LACO sees is the frame alone.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.depth_alignment import PinholeIntrinsics
from lapp_data.episode import read_episode
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.image_codec import decode_colour
from lapp_data.realsense import RealSenseError, RealSenseFrames, import_pyrealsense2
from lapp_data.realsense.frames import Joints
from lapp_data.rosbag import JOINT_STATE, RosbagSource
from lapp_data.shards import CAMERA_POSE_SOURCE, NOMINAL_CAMERA_POSE
from lapp_model import frame_from_arrays
from lapp_sim.real_capture import FrameDepth, nearest
from lapp_sim.real_episodes import DEFAULT_DEPTH_TOLERANCE_MS
from lapp_sim.rig import RigConfig, load_rig

if TYPE_CHECKING:
    from lapp_data.scene import SceneSpec
    from lapp_model import RgbdFrame

log = logging.getLogger(__name__)


class FrameSourceError(UserInputError, ValueError):
    """A frame source cannot give the frame asked for (no such frame index, ...)."""


@dataclass(frozen=True)
class SourcedFrame:
    frame: RgbdFrame
    scene: SceneSpec | None
    """The scene the frame was taken in, when the source has one (the recording draws its table and objects)."""
    description: dict
    """What ``plan.json`` says the frame was: its source, file, index, and what it lacks."""


class FrameSource(Protocol):
    """One frame for one plan."""

    def read(self) -> SourcedFrame: ...


@dataclass(frozen=True)
class EpisodeFrame:
    """Frame ``index`` of the episode at ``path``: its camera pose moved into the robot base frame
    (none when the episode's producer says the pose is the rig's nominal one, as the shards leave it)."""

    path: Path
    index: int

    def read(self) -> SourcedFrame:
        episode = read_episode(Path(self.path))
        if not 0 <= self.index < len(episode.images):
            raise FrameSourceError(f"{self.path}: --frame {self.index}: the episode has {len(episode.images)} "
                                   f"frame(s) (0..{len(episode.images) - 1})")
        image = episode.images[self.index]
        camera = image.camera
        pose_known = episode.producer.get(CAMERA_POSE_SOURCE) != NOMINAL_CAMERA_POSE
        camera_to_base = (np.linalg.inv(episode.scene.robot.base_pose.matrix()) @ camera.pose.matrix()
                          if pose_known else None)
        colour = decode_colour(image.data, f"{self.path}: frame {self.index}: colour")
        capture = None if image.capture_joints is None else np.asarray(image.capture_joints, dtype=np.float64)
        frame = frame_from_arrays(colour, image.depth_mm, np.array([camera.fx, camera.fy, camera.cx, camera.cy]),
                                  camera_to_base, capture)
        lacks = [name for name, value in (("depth", image.depth_mm), ("camera pose", camera_to_base),
                                          ("capture joints", capture)) if value is None]
        return SourcedFrame(frame=frame, scene=episode.scene,
                            description=dict(source="episode", path=str(self.path), frame=self.index,
                                             episode_sha256=episode.sha256, source_kind=episode.scene.source,
                                             lacks=lacks))


def rig_camera_to_base(rig: RigConfig | Path | str) -> tuple[np.ndarray, str | None]:
    """The rig's calibrated camera-to-base (4 x 4, the colour optical frame in the robot base frame) and
    its file (None for a ``RigConfig`` given as it is); a bad rig file is a ``RigError`` naming it."""
    if isinstance(rig, RigConfig):
        return rig.camera.pose.pose().matrix(), None
    return load_rig(Path(rig)).camera.pose.pose().matrix(), str(rig)


def _intrinsics_array(intrinsics: PinholeIntrinsics) -> np.ndarray:
    return np.array([intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy], dtype=np.float64)


def _fixed_joints(joints, where: str) -> np.ndarray:
    q = np.asarray(joints() if callable(joints) else joints, dtype=np.float64).reshape(-1)
    if q.shape != (len(JOINT_NAMES),) or not np.isfinite(q).all():
        raise FrameSourceError(f"{where}: joints: expected {len(JOINT_NAMES)} finite values (rad), got {q.tolist()}")
    return q


@dataclass(frozen=True)
class RecordingFrame:
    """Colour frame ``index`` of a RealSense recording, read by the pure reader (``lapp_data.rosbag``):
    a librealsense ``.db3``, a ROS 1 ``.bag`` (the Viewer's or realsense-ros's) or a ROS 2 bag folder,
    everything ``ingest_real`` reads, with no label file.

    The colour topic, its ``camera_info`` (the intrinsics) and the depth stream are found as
    ``ingest_real`` finds them; the depth is the one matched to the frame on ``header.stamp`` and aligned
    to colour by the same code (``lapp_sim.real_capture.FrameDepth``: realsense-ros's aligned depth in
    millimetres, the Viewer's and librealsense's depth sensor reprojected into the colour camera). The
    camera pose is the rig file's calibrated camera-to-base. The capture joints are the recording's
    joint states nearest the frame's stamp (its one ``sensor_msgs/JointState`` topic, or
    ``joint_topic``), else ``joints`` (7 values, rad; the command's ``--start-joints``); with neither,
    a ``FrameSourceError`` says so."""

    path: Path
    index: int
    rig: RigConfig | Path | str
    joints: Sequence[float] | None = None
    """The arm's joints at capture when the recording has no joint-state topic."""
    joint_topic: str | None = None
    color_topic: str | None = None
    depth_tolerance_ms: float = DEFAULT_DEPTH_TOLERANCE_MS

    def read(self) -> SourcedFrame:
        path = Path(self.path)
        camera_to_base, rig_file = rig_camera_to_base(self.rig)
        if not path.exists():
            raise FrameSourceError(f"{path}: no such recording")
        with RosbagSource(path) as bag:
            color_topic = bag.detect_color_topic(self.color_topic)
            info_topic = bag.detect_camera_info_topic(color_topic)
            info = bag.camera_info(info_topic)
            if info.distorted:
                log.warning("%s: %s has %s distortion %s; it is ignored (LACO's frames are pinhole, as the "
                            "episodes')", path, info_topic, info.distortion_model or "unnamed",
                            [round(c, 5) for c in info.distortion])
            stamps = bag.header_stamps(color_topic)
            if not 0 <= self.index < len(stamps):
                raise FrameSourceError(f"{path}: --frame {self.index}: {color_topic} has {len(stamps)} colour "
                                       f"frame(s)" + (f" (0..{len(stamps) - 1})" if stamps else ""))
            stream = bag.detect_depth_stream(color_topic)
            depth = None if stream is None else FrameDepth(bag, stream, color_topic, info_topic, info,
                                                           {self.index: stamps[self.index]},
                                                           tolerance_ns=round(self.depth_tolerance_ms * 1e6))
            encoded = next(bag.iter_color_frames(color_topic, {self.index}))
            where = f"{path}: {color_topic} frame {self.index}"
            if (encoded.width, encoded.height) != (info.width, info.height):
                raise FrameSourceError(f"{where}: image is {encoded.width}x{encoded.height} but {info_topic} says "
                                       f"{info.width}x{info.height}")
            colour = decode_colour(encoded.data, where)
            depth_mm = None if depth is None else depth.depth_mm(self.index)
            capture, joints_from = self._capture_joints(bag, stamps[self.index])
            device = bag.device_info(color_topic)
        frame = frame_from_arrays(colour, depth_mm, _intrinsics_array(info), camera_to_base, capture)
        description = dict(source="recording", path=str(path), frame=self.index, rig=rig_file,
                           color_topic=color_topic, camera_info_topic=info_topic,
                           depth_topic=None if stream is None else stream.topic,
                           depth="none" if depth is None else depth.source, joints=joints_from, **device,
                           lacks=[] if depth_mm is not None else ["depth"])
        return SourcedFrame(frame=frame, scene=None, description=description)

    def _capture_joints(self, bag: RosbagSource, stamp_ns: int) -> tuple[np.ndarray, str]:
        """The joints at capture and where they came from."""
        topics = bag.topics_of([JOINT_STATE])
        if self.joint_topic is not None and self.joint_topic not in topics:
            raise FrameSourceError(f"{bag.path}: --joint-topic {self.joint_topic}: no such sensor_msgs/JointState "
                                   f"topic (JointState topics: {', '.join(topics) or 'none'})")
        topic = self.joint_topic or (topics[0] if len(topics) == 1 else None)
        if topic is None and len(topics) > 1:
            raise FrameSourceError(f"{bag.path}: several sensor_msgs/JointState topics ({', '.join(topics)}); "
                                   f"choose one with --joint-topic")
        if topic is not None:
            records = bag.joint_states(topic)
            if not records:
                raise FrameSourceError(f"{bag.path}: {topic}: no joint states")
            (state,), (offset,) = nearest(np.asarray([r.stamp_ns for r in records], dtype=np.int64), [stamp_ns])
            q = _fixed_joints(records[state].position, f"{bag.path}: {topic} message {records[state].index}")
            return q, f"{topic} message {records[state].index} ({offset / 1e6:+.3f} ms from the frame)"
        if self.joints is None:
            raise FrameSourceError(f"{bag.path}: the recording has no joint states (no sensor_msgs/JointState "
                                   f"topic): give the arm's joints at capture with --start-joints (7 values, rad)")
        return _fixed_joints(self.joints, "--start-joints"), "start joints"


CAMERA_WARMUP_FRAMES = 30
"""``--realsense`` without ``--frame``: the framesets a camera gives before the one planned on (a second at
30 fps: its auto-exposure settles)."""


@dataclass(frozen=True)
class LibrealsenseFrame:
    """Frameset ``skip`` (0-based) that librealsense gives of a live camera or a recording
    (``lapp_data.realsense.RealSenseFrames``): its colour, ``rs.align``'s depth as millimetres along the
    colour axis, the colour intrinsics librealsense reports and the caller's joints (fixed, or a callable
    read as the frameset arrives); the camera pose is the rig file's calibrated camera-to-base.

    ``LibrealsenseFrame.camera(serial, rig, joints)`` and ``LibrealsenseFrame.recording(path, rig,
    joints)`` share every line but one, in ``RealSenseFrames._config``: ``config.enable_device(serial)``
    for the camera, ``config.enable_device_from_file(path, repeat_playback=False)`` for the recording. So
    the tests, with no camera, run the camera's code on recordings. librealsense's syncer may drop a
    recording's first frameset; ``plan.json``'s ``frame_number`` says which frame was planned on."""

    frames: RealSenseFrames
    rig: RigConfig | Path | str
    skip: int = 0

    @classmethod
    def camera(cls, serial: str | None, rig: RigConfig | Path | str, joints: Joints,
               skip: int = CAMERA_WARMUP_FRAMES) -> LibrealsenseFrame:
        """A connected camera (``serial`` None: the one connected)."""
        return cls(RealSenseFrames.camera(only_camera() if serial is None else serial, joints=joints), rig, skip)

    @classmethod
    def recording(cls, path: Path | str, rig: RigConfig | Path | str, joints: Joints,
                  skip: int = 0) -> LibrealsenseFrame:
        return cls(RealSenseFrames.recording(path, joints=joints), rig, skip)

    def read(self) -> SourcedFrame:
        camera_to_base, rig_file = rig_camera_to_base(self.rig)
        if self.frames.joints is None:
            raise FrameSourceError(f"{self.frames.name}: no joints: librealsense records none; give the arm's "
                                   f"joints at capture (--start-joints, 7 values, rad)")
        got = None
        with self.frames as frames:
            for got in frames:
                if got.index == self.skip:
                    break
            else:
                given = 0 if got is None else got.index + 1
                raise FrameSourceError(f"{frames.name}: --frame {self.skip}: librealsense gave {given} frameset(s)")
            device = {"device_name": frames.device_name, "device_serial": frames.device_serial}
        capture = np.asarray(got.joints, dtype=np.float64)
        frame = frame_from_arrays(got.colour, got.depth_mm, _intrinsics_array(got.intrinsics), camera_to_base, capture)
        description = dict(source="recording_librealsense" if self.frames.is_recording else "realsense",
                           path=self.frames.source if self.frames.is_recording else None, frame=self.skip,
                           frame_number=got.frame_number, timestamp_ms=got.timestamp_ms,
                           timestamp_domain=got.timestamp_domain, rig=rig_file,
                           depth="none" if got.depth_mm is None else "rs_align", joints="caller", **device,
                           lacks=[] if got.depth_mm is not None else ["depth"])
        return SourcedFrame(frame=frame, scene=None, description=description)


def only_camera() -> str:
    """The serial number of the one connected RealSense camera; none or several is a ``RealSenseError``."""
    rs = import_pyrealsense2()
    serials = [str(d.get_info(rs.camera_info.serial_number)) for d in rs.context().query_devices()]
    if not serials:
        raise RealSenseError("no RealSense camera connected (librealsense finds none): connect one, or plan on a "
                             "recording with --recording FILE")
    if len(serials) > 1:
        raise RealSenseError(f"several RealSense cameras connected ({', '.join(serials)}): name one, "
                             f"--realsense SERIAL")
    return serials[0]


__all__ = ["CAMERA_WARMUP_FRAMES", "EpisodeFrame", "FrameSource", "FrameSourceError", "LibrealsenseFrame",
           "RecordingFrame", "SourcedFrame", "only_camera", "rig_camera_to_base"]
