"""One real recording -> one MCAP episode: a RealSense bag plus its hand-made label file.

The twin of ``lapp_sim.episodes.make_episode``, and the unit of work of
``pipelines.ingest_real``; it lives here so that a notebook or another pipeline can make a
single real episode without the command line. It is in ``lapp_sim`` although nothing is
simulated, because a real scene is described in the simulator's terms: the object catalog
checks the categories, and what the recording does not measure (the table, the camera pose,
the robot's home) is the simulator's nominal scene (see ``datasets/README.md``, "What a real
episode contains, and what is nominal").

Each colour frame gets, when the bag has them, its depth aligned to the colour camera and the
joint state nearest its stamp (``lapp_sim.real_capture``). The producer record says where the
camera pose came from (``camera_pose_source``: ``label_file`` or ``nominal``: a shard builder
marks the images whose camera-to-base transform is unknown) and how the depth was made
(``depth``: ``aligned_depth_to_color``, ``viewer_aligned`` or ``none``). A depth frame with no
valid reading (all NaN, zero or out of range) is a warning naming the recording and the frame;
a recording none of whose depth frames has one is refused.

Bad input raises ``SpecError`` (``RealEpisodeError``, ``BagError``, ``EpisodeError`` or a
label-file error) naming the file and the field, and then nothing is written.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lapp_data.colours import colour_rgb
from lapp_data.depth_alignment import PinholeIntrinsics, camera_spec
from lapp_data.episode import ContactTable, EpisodeWriter
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.real_labels import RealLabels, joint_csv_path, load_labels, read_joint_csv
from lapp_data.rosbag import RosbagSource
from lapp_data.scene import CameraSpec, ObjectSpec, Pose, RobotSpec, SceneSpec, TableSpec
from lapp_data.specs import SpecError
from lapp_sim.catalog import get_category
from lapp_sim.geometry import yaw_quat
from lapp_sim.real_capture import DepthSource, FrameDepth, nearest
from lapp_sim.scene_sampler import SamplerConfig
from lapp_sim.urdf import urdf_sha256
from lapp_sim.xarm7 import HOME

log = logging.getLogger(__name__)

NOMINAL_TABLE_RGB = (0.5, 0.5, 0.5)
EPISODE_PREFIX = "real_"
"""A recording ``NAME`` becomes episode ``real_NAME.mcap``, so its scene id is ``real_NAME``
(``real_scene_id``): what joins a recording to its rows in the shards."""


def real_scene_id(name: str) -> str:
    """The scene id (episode stem) of recording ``name``."""
    return f"{EPISODE_PREFIX}{name}"
"""The real table's colour is not measured; a neutral grey (the images show the real one)."""


class RealEpisodeError(SpecError):
    """A recording or its labels cannot make an episode; the message names the file and the field."""


@dataclass(frozen=True)
class Recording:
    """One input episode: its bag (file or ROS 2 folder) and label file."""

    name: str
    bag: Path
    labels: Path


DEFAULT_DEPTH_TOLERANCE_MS = 20.0
"""How far (header stamps) a colour frame's depth frame may be: more than half a frame period at
30 fps (unsynchronised colour and depth of one frameset can be that far apart), less than a
whole one (so a dropped depth frame is not silently replaced by its neighbour)."""


READERS = ("rosbag", "librealsense")
"""How a recording is read: ``rosbag``, the pure reader (``lapp_data.rosbag``: every layout, no
librealsense), or ``librealsense`` (``lapp_sim.librealsense_episode``: what librealsense opens)."""


@dataclass(frozen=True)
class RealEpisodeConfig:
    """Which reader, which topics of the bag to read (None: detect them), and how depth is matched to colour."""

    color_topic: str | None = None
    camera_info_topic: str | None = None
    depth_tolerance_ms: float = DEFAULT_DEPTH_TOLERANCE_MS
    reader: str = READERS[0]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.depth_tolerance_ms) and self.depth_tolerance_ms >= 0):
            raise RealEpisodeError(f"depth_tolerance_ms: must be a non-negative number of milliseconds, "
                                   f"got {self.depth_tolerance_ms}")
        if self.reader not in READERS:
            raise RealEpisodeError(f"reader: expected one of {', '.join(READERS)}, got {self.reader!r}")
        if self.reader != READERS[0] and (self.color_topic or self.camera_info_topic):
            raise RealEpisodeError(f"reader: {self.reader} reads no topics; color_topic and camera_info_topic "
                                   f"are for the rosbag reader")

    def record(self) -> dict[str, str | float | None]:
        """The options that change an episode's content (they enter its config hash); ``reader`` only
        when it is not the default, so the default's hashes are what they were before it existed."""
        record: dict[str, str | float | None] = {"color_topic": self.color_topic,
                                                 "camera_info_topic": self.camera_info_topic,
                                                 "depth_tolerance_ms": self.depth_tolerance_ms}
        if self.reader != READERS[0]:
            record["reader"] = self.reader
        return record


@dataclass(frozen=True)
class RealEpisodeResult:
    path: Path
    n_frames: int
    n_states: int


@dataclass(frozen=True)
class _JointStates:
    q: np.ndarray
    """S x 7 float64, radians."""
    where: list[str]
    """Per state, where it came from (for error messages)."""
    timestamps_ns: list[int | None]
    """Per state, its log time (None: the episode default)."""
    stamps_ns: np.ndarray | None
    """Per state, its ``header.stamp`` (what an image's capture configuration is matched on);
    None when the states are not a time series of the recording (a CSV)."""
    source: str
    """The producer's ``joint_states`` record."""
    capture_row: int | None = None
    """The state every frame was taken in (a CSV's ``capture_row``), when the states are no time series."""


def episode_seed(name: str) -> int:
    """A stable 31-bit seed from the episode name."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:4], "big") & 0x7FFFFFFF


def real_scene(name: str, labels: RealLabels, camera_info: PinholeIntrinsics) -> SceneSpec:
    """The SceneSpec of real episode ``name``: what the labels measure, the nominal scene for the rest."""
    nominal = SamplerConfig()
    objects = []
    for obj in labels.objects:
        pose = None if obj.pose is None else Pose(obj.pose.position, yaw_quat(obj.pose.yaw))
        objects.append(ObjectSpec(category=obj.category, instance=0, colour=obj.colour, rgb=colour_rgb(obj.colour),
                                  pose=pose))
    if labels.camera_pose is not None:
        camera_pose = Pose(labels.camera_pose.position, labels.camera_pose.orientation)
    else:
        cam = nominal.camera
        camera_pose = CameraSpec.look_at(cam.eye, cam.target, cam.vertical_fov_deg, camera_info.width,
                                         camera_info.height).pose
    camera = camera_spec(camera_info, camera_pose)
    home = labels.home if labels.home is not None else tuple(float(v) for v in HOME)
    return SceneSpec(
        source="real", seed=episode_seed(name),
        robot=RobotSpec(name="xarm7", urdf_sha256=urdf_sha256(), base_pose=Pose((0.0, 0.0, 0.0)), home=home),
        table=TableSpec(size=nominal.table_size, pose=Pose(nominal.table_centre), rgb=NOMINAL_TABLE_RGB),
        floor=None, objects=tuple(objects), camera=camera, lighting=None, render_split="real",
        dataset_split=None if labels.split is None else f"real_{labels.split}")


def _check_categories(labels: RealLabels, label_name: str) -> None:
    for index, obj in enumerate(labels.objects):
        try:
            get_category(obj.category)
        except ValueError as exc:
            raise RealEpisodeError(f"{label_name}: objects[{index}].category: {exc} (an object of your own is known "
                                   f"from its rig file: ingest_real --rig RIG.yaml)") from None


def _joint_states(labels: RealLabels, csv_joints: tuple[np.ndarray, list[str]] | None,
                  bag: RosbagSource | None, label_name: str = "") -> _JointStates:
    """The states' joints: from the CSV when the labels name one, else from the bag's topic."""
    if csv_joints is not None:
        q, where = csv_joints
        row = labels.joint_states.capture_row
        if row is not None and row >= len(q):
            raise RealEpisodeError(f"{label_name}: joint_states.capture_row: row {row}, but "
                                   f"{labels.joint_states.csv} has {len(q)} row(s)")
        return _JointStates(q, where, [None] * len(q), None, f"joint_states.csv {labels.joint_states.csv}", row)
    topic = labels.joint_states.topic
    records = bag.joint_states(topic)
    q = np.asarray([r.position for r in records], dtype=np.float64).reshape(-1, len(JOINT_NAMES))
    return _JointStates(q, [f"{bag.name}: {topic} message {r.index}: position" for r in records],
                        [r.timestamp_ns for r in records], np.asarray([r.stamp_ns for r in records], dtype=np.int64),
                        f"joint_states.topic {topic} of {bag.name}")


def capture_joints(joints: _JointStates, stamp_ns: int) -> dict:
    """An image's ``capture_joints`` / ``capture_time_offset_ns``: the state nearest its stamp, the CSV's
    ``capture_row`` (offset 0), or none."""
    if joints.stamps_ns is not None:
        (state,), (offset,) = nearest(joints.stamps_ns, [stamp_ns])
        return {"capture_joints": joints.q[state], "capture_time_offset_ns": int(offset)}
    if joints.capture_row is not None:
        return {"capture_joints": joints.q[joints.capture_row], "capture_time_offset_ns": 0}
    return {}


def make_real_episode(recording: Recording, path: Path, config: RealEpisodeConfig,
                      producer: dict[str, str]) -> RealEpisodeResult:
    """Write the episode of ``recording`` to ``path``.

    ``producer`` is the stage's provenance (``version``, ``stage``, ``config_hash``, ...);
    what was read from the bag (its name, the label file, the topics, the joint source and
    the bag's frame count) is added to it.
    """
    if config.reader != READERS[0]:
        raise RealEpisodeError(f"reader: {config.reader}: make_real_episode is the {READERS[0]} reader's; "
                               f"lapp_sim.librealsense_episode.make_librealsense_episode reads with librealsense")
    labels = load_labels(recording.labels)
    label_name = recording.labels.name
    _check_categories(labels, label_name)  # before opening a possibly huge bag
    csv_path = joint_csv_path(recording.labels, labels)
    csv_joints = None if csv_path is None else read_joint_csv(csv_path, label_name)

    with RosbagSource(recording.bag) as bag:
        color_topic = bag.detect_color_topic(config.color_topic)
        info_topic = bag.detect_camera_info_topic(color_topic, config.camera_info_topic)
        camera_info = bag.camera_info(info_topic)
        if camera_info.distorted:
            log.warning("%s: %s has %s distortion %s; it is ignored (episodes store pinhole intrinsics only)",
                        bag.name, info_topic, camera_info.distortion_model or "unnamed",
                        [round(c, 5) for c in camera_info.distortion])
        joints = _joint_states(labels, csv_joints, bag, label_name)
        if len(joints.q) != labels.num_states:
            raise RealEpisodeError(f"{label_name}: contacts: {labels.num_states} row(s), one per joint state, but "
                                   f"{joints.source} has {len(joints.q)} joint state(s)")
        _check_finite(joints)

        n_frames = bag.message_count(color_topic)
        if n_frames == 0:
            raise RealEpisodeError(f"{bag.name}: {color_topic}: no colour frames")
        keep = None
        if labels.frames != "all":
            for k, index in enumerate(labels.frames):
                if index >= n_frames:
                    raise RealEpisodeError(f"{label_name}: frames[{k}]: frame {index} out of range: {color_topic} "
                                           f"of {bag.name} has {n_frames} frames")
            keep = set(labels.frames)

        colour_stamps = {i: stamp for i, stamp in enumerate(bag.header_stamps(color_topic))
                         if keep is None or i in keep}
        depth = _frame_depth(bag, color_topic, info_topic, camera_info, colour_stamps, config)
        depth_source: DepthSource = "none" if depth is None else depth.source
        scene = real_scene(recording.name, labels, camera_info)
        producer = {**producer, "bag": bag.name, "labels": label_name, "color_topic": color_topic,
                    "camera_info_topic": info_topic, "joint_states": joints.source, "bag_frames": str(n_frames),
                    "camera_pose_source": "nominal" if labels.camera_pose is None else "label_file",
                    "depth": depth_source}
        if depth is not None:
            producer["depth_topic"] = depth.stream.topic
        producer.update(bag.device_info(color_topic))  # .db3 recordings: device_name, device_serial
        written, without_depth = 0, []
        with EpisodeWriter(path, scene, producer) as writer:
            for frame in bag.iter_color_frames(color_topic, keep):
                if (frame.width, frame.height) != (camera_info.width, camera_info.height):
                    raise RealEpisodeError(f"{bag.name}: {color_topic} frame {frame.index}: image is "
                                           f"{frame.width}x{frame.height} but {info_topic} says "
                                           f"{camera_info.width}x{camera_info.height}")
                capture = capture_joints(joints, frame.stamp_ns)
                depth_mm = None if depth is None else depth.depth_mm(frame.index)
                if depth_mm is not None and not depth_mm.any():
                    without_depth.append(frame.index)
                writer.write_image(frame.data, frame.format, timestamp_ns=frame.timestamp_ns, depth_mm=depth_mm,
                                   **capture)
                written += 1
            expected = n_frames if keep is None else len(keep)
            if written != expected:
                raise RealEpisodeError(f"{bag.name}: {color_topic}: the bag index lists {n_frames} frames but "
                                       f"{written} of the {expected} wanted were read: truncated bag?")
            _check_depth_readings(None if depth is None else f"{bag.name}: {depth.stream.topic}", color_topic,
                                  without_depth, written)
            writer.write_states(joints.q, ContactTable(object_collision=labels.contacts, object_distance=None,
                                                       table_collision=labels.table_flags(), table_distance=None),
                                timestamps_ns=joints.timestamps_ns)
    return RealEpisodeResult(path=Path(path), n_frames=written, n_states=len(joints.q))


def _frame_depth(bag: RosbagSource, color_topic: str, info_topic: str, camera_info: PinholeIntrinsics,
                 colour_stamps: dict[int, int], config: RealEpisodeConfig) -> FrameDepth | None:
    """The recording's depth matched to its kept colour frames, or None (said in the log) without any."""
    stream = bag.detect_depth_stream(color_topic)
    if stream is None:
        log.warning("%s: no depth stream for %s (neither aligned_depth_to_color nor a RealSense Viewer depth "
                    "sensor stream); the episode is RGB only", bag.name, color_topic)
        return None
    return FrameDepth(bag, stream, color_topic, info_topic, camera_info, colour_stamps,
                      tolerance_ns=round(config.depth_tolerance_ms * 1e6))


def _check_depth_readings(where: str | None, color_topic: str, without_depth: list[int], written: int) -> None:
    """Refuse a recording none of whose depth frames has a reading; warn of each frame without one.

    A depth frame with no valid pixel (all NaN, zero or out of range: ``32FC1`` NaN where the
    camera saw nothing) is stored as an empty depth image, so an episode made only of such
    frames would claim to be RGB-D with 0 % depth and nothing would say why. It is refused
    instead (raised inside the writer, so nothing is written); a recording with some such
    frames keeps them, with a warning per frame naming it.
    """
    if where is None or not without_depth:  # where: the depth stream (None: the recording has none)
        return
    if len(without_depth) == written:
        raise RealEpisodeError(f"{where}: no valid depth reading in any of the {written} depth frame(s) matched to "
                               f"{color_topic} (every pixel NaN, zero or out of range); fix the depth stream, or "
                               f"record without it for an RGB-only episode")
    for index in without_depth:
        log.warning("%s: the depth of %s frame %d has no valid reading (every pixel NaN, zero or out of range); "
                    "it is stored without depth readings", where, color_topic, index)


def _check_finite(joints: _JointStates) -> None:
    bad = np.argwhere(~np.isfinite(joints.q))
    if bad.size:
        state, joint = (int(v) for v in bad[0])
        raise RealEpisodeError(f"{joints.where[state]}: {JOINT_NAMES[joint]}: joint value must be finite, "
                               f"got {joints.q[state, joint]}")


__all__ = ["DEFAULT_DEPTH_TOLERANCE_MS", "EPISODE_PREFIX", "NOMINAL_TABLE_RGB", "READERS", "RealEpisodeConfig",
           "RealEpisodeError",
           "RealEpisodeResult", "Recording", "episode_seed", "make_real_episode", "real_scene", "real_scene_id"]
