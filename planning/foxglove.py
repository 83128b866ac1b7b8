"""``plan.mcap``: one plan for Foxglove, the frame, what LACO believed and the arm's motion on its own clock.

Open the file in Foxglove, add a 3-D panel with display frame ``link_base`` (the robot base frame, where
the plan lives) and, in its "Custom layers", a URDF layer that loads ``lapp_sim/assets/xarm7/xarm7.urdf``
(the project's xArm7, primitives only, so it loads without mesh files: its links are named ``link_base``,
``link1`` .. ``link7``, ``tool``; the same text is attached to the file as ``xarm7.urdf``, which the ``mcap``
CLI's ``get attachment`` extracts). Playing the
file moves the arm along the trajectory: ``/tf`` holds one ``foxglove.FrameTransforms`` per trajectory
sample, logged at the sample's ``t`` (``log_time`` = ``t`` in nanoseconds, from 0), with every URDF
joint's parent -> child transform at that sample's joints (what ``robot_state_publisher`` would publish)
and the camera's optical frame in the base frame. Channels, protobuf with Foxglove's well-known schemas
unless said:

- ``/camera/color`` (``foxglove.RawImage`` ``rgb8``), ``/camera/depth`` (``foxglove.RawImage`` ``16UC1``,
  millimetres aligned to colour, when the frame has depth) and ``/camera/calibration``
  (``foxglove.CameraCalibration``), at time 0 in ``camera_color_optical_frame``, so the image panel shows
  the frame and the 3-D panel can place it;
- ``/laco/points`` (``foxglove.PointCloud``, RGB-D models only): the scene points the model was conditioned
  on, in ``link_base``, with float32 fields ``x y z p_allowed p_obstacle`` (LACO's per-point beliefs for the
  conditioned prompt, ``lapp_model.point_beliefs``; colour the cloud by either in the panel's settings) and
  uint8 ``red green blue alpha`` (the camera's colour of the point);
- ``/tf``: as above; a plan without a trajectory gets one message at 0, the start's;
- ``/plan/collision`` (JSON, schema ``lapp.PlanCollision``): per trajectory sample, LACO's P(forbidden
  collision) ``laco_prob`` and the plan's ``threshold``, for a plot panel.

The file's metadata ``plan`` holds the status, the reason, the prompt as given and as conditioned, the
model's kind and why there are no points (an RGB model). Written whole to a temporary name, then moved.
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from scipy.spatial.transform import Rotation

from lapp_data.episode.schema import CAMERA_FRAME, JOINT_NAMES, calibration_message, raw_image_message
from lapp_data.files import write_bytes_atomic
from lapp_sim.urdf import URDF_PATH
from planning.beliefs import FrameBeliefs

BASE_FRAME = "link_base"
"""The URDF's root link: the robot base frame, every position of a plan's."""
TOPIC_COLOR, TOPIC_DEPTH, TOPIC_CALIBRATION = "/camera/color", "/camera/depth", "/camera/calibration"
TOPIC_POINTS, TOPIC_TF, TOPIC_COLLISION = "/laco/points", "/tf", "/plan/collision"
_F32, _U8 = PackedElementField.FLOAT32, PackedElementField.UINT8
POINT_FIELDS = (("x", _F32), ("y", _F32), ("z", _F32), ("p_allowed", _F32), ("p_obstacle", _F32),
                ("red", _U8), ("green", _U8), ("blue", _U8), ("alpha", _U8))
"""``/laco/points``' fields and their ``PackedElementField`` types, in order (packed, little-endian)."""
POINT_DTYPE = np.dtype([(name, "<f4" if kind == _F32 else "u1") for name, kind in POINT_FIELDS])
COLLISION_JSON_SCHEMA = {
    "title": "lapp.PlanCollision",
    "description": "LACO's P(forbidden collision) at one trajectory sample and the threshold the plan kept under.",
    "type": "object",
    "properties": {"laco_prob": {"type": "number"}, "threshold": {"type": "number"}},
    "required": ["laco_prob", "threshold"],
}
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    parent: str
    child: str
    origin: np.ndarray
    """4 x 4: the child frame at joint position 0 in the parent frame."""
    axis: np.ndarray | None
    """Unit rotation axis in the child frame at 0; None for a fixed joint."""


def _vector(element, attribute: str, default: str) -> np.ndarray:
    text = default if element is None else element.get(attribute, default)
    return np.array([float(v) for v in text.split()], dtype=np.float64)


def urdf_joints(path: Path = URDF_PATH) -> tuple[UrdfJoint, ...]:
    """The URDF's joints in file order (revolute and fixed; the xArm7's is a chain)."""
    joints = []
    for joint in ET.parse(path).getroot().iter("joint"):
        kind = joint.get("type")
        if kind not in ("revolute", "continuous", "fixed"):
            raise ValueError(f"{path}: joint {joint.get('name')!r} is {kind!r}; only revolute and fixed joints "
                             f"move here")
        origin = joint.find("origin")
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler("xyz", _vector(origin, "rpy", "0 0 0")).as_matrix()  # URDF rpy: fixed axes
        t[:3, 3] = _vector(origin, "xyz", "0 0 0")
        axis = None if kind == "fixed" else _vector(joint.find("axis"), "xyz", "1 0 0")
        joints.append(UrdfJoint(joint.get("name"), joint.find("parent").get("link"), joint.find("child").get("link"),
                                t, None if axis is None else axis / np.linalg.norm(axis)))
    return tuple(joints)


def joint_transforms(joints: tuple[UrdfJoint, ...], q: np.ndarray) -> np.ndarray:
    """N x J x 4 x 4 parent -> child transforms at joint angles ``q`` (N x 7, ``JOINT_NAMES`` order)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    out = np.empty((len(q), len(joints), 4, 4))
    for j, joint in enumerate(joints):
        out[:, j] = joint.origin
        if joint.axis is not None:
            rot = Rotation.from_rotvec(q[:, JOINT_NAMES.index(joint.name), None] * joint.axis[None]).as_matrix()
            out[:, j, :3, :3] = joint.origin[:3, :3] @ rot
    return out


def _stamp(msg, ns: int) -> None:
    msg.timestamp.FromNanoseconds(int(ns))


def _transform(msg: FrameTransforms, parent: str, child: str, matrix: np.ndarray, quat: np.ndarray, ns: int) -> None:
    tf = msg.transforms.add(parent_frame_id=parent, child_frame_id=child)
    _stamp(tf, ns)
    tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in matrix[:3, 3])
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = (float(v) for v in quat)


def point_cloud(beliefs: FrameBeliefs, ns: int = 0) -> PointCloud:
    """``/laco/points``: the frame's points with their beliefs (``POINT_FIELDS``) in the base frame."""
    points = beliefs.points
    rows = np.zeros(len(points), dtype=POINT_DTYPE)
    for k, name in enumerate("xyz"):
        rows[name] = points.xyz[:, k]
    rows["p_allowed"], rows["p_obstacle"] = points.p_allowed, points.p_obstacle
    rgb = np.clip(np.rint(np.asarray(points.rgb) * 255.0), 0, 255).astype(np.uint8)
    rows["red"], rows["green"], rows["blue"], rows["alpha"] = rgb[:, 0], rgb[:, 1], rgb[:, 2], 255
    msg = PointCloud(frame_id=BASE_FRAME, point_stride=POINT_DTYPE.itemsize, data=rows.tobytes())
    _stamp(msg, ns)
    msg.pose.orientation.w = 1.0
    for name, kind in POINT_FIELDS:
        msg.fields.add(name=name, offset=POINT_DTYPE.fields[name][1], type=kind)
    return msg


def _colour_image(colour: np.ndarray) -> RawImage:
    colour = np.ascontiguousarray(np.asarray(colour, dtype=np.uint8)[..., :3])
    msg = RawImage(frame_id=CAMERA_FRAME, width=colour.shape[1], height=colour.shape[0], encoding="rgb8",
                   step=3 * colour.shape[1], data=colour.tobytes())
    _stamp(msg, 0)
    return msg


class _Channels:
    """Registers each channel on first use (a channel with no message is left out); a dict message is JSON
    with ``COLLISION_JSON_SCHEMA`` (the file's one JSON channel), anything else a Foxglove protobuf."""

    def __init__(self, writer: Writer):
        self.writer, self.ids = writer, {}

    def add(self, topic: str, msg, ns: int, sequence: int = 0) -> None:
        if topic not in self.ids:
            if isinstance(msg, dict):
                schema = self.writer.register_schema(name=COLLISION_JSON_SCHEMA["title"], encoding="jsonschema",
                                                     data=json.dumps(COLLISION_JSON_SCHEMA).encode())
                self.ids[topic] = self.writer.register_channel(topic=topic, message_encoding="json", schema_id=schema)
            else:
                schema = self.writer.register_schema(name=msg.DESCRIPTOR.full_name, encoding="protobuf",
                                                     data=build_file_descriptor_set(type(msg)).SerializeToString())
                self.ids[topic] = self.writer.register_channel(topic=topic, message_encoding="protobuf",
                                                               schema_id=schema)
        data = json.dumps(msg).encode() if isinstance(msg, dict) else msg.SerializeToString()
        self.writer.add_message(channel_id=self.ids[topic], log_time=int(ns), publish_time=int(ns), data=data,
                                sequence=sequence)


def _metadata(plan, beliefs: FrameBeliefs | None) -> dict[str, str]:
    note = "" if beliefs is None else beliefs.note
    return dict(status=plan.status, reason=plan.reason, prompt=plan.prompt, conditioned_prompt=plan.conditioned_prompt,
                model_kind=str(plan.model.get("kind", "")), points_note=note, urdf=str(URDF_PATH.name),
                base_frame=BASE_FRAME)


def write_plan_mcap(path: Path | str, plan, frame, beliefs: FrameBeliefs | None = None) -> Path:
    """Write ``path`` for one ``planning.scene_plan.Plan`` made on ``frame`` (an ``RgbdFrame``), with
    ``beliefs`` (``planning.beliefs.frame_beliefs``; None or without points: no ``/laco/points``)."""
    path = Path(path)
    joints = urdf_joints()
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD)
    writer.start(profile="", library="lapp planning.foxglove")
    writer.add_metadata("plan", _metadata(plan, beliefs))
    writer.add_attachment(create_time=0, log_time=0, name="xarm7.urdf", media_type="application/xml",
                          data=URDF_PATH.read_bytes())
    channels = _Channels(writer)
    channels.add(TOPIC_COLOR, _colour_image(frame.colour), 0)
    if frame.depth_mm is not None:
        channels.add(TOPIC_DEPTH, raw_image_message(np.asarray(frame.depth_mm, dtype=np.uint16), 0), 0)
    if frame.camera is not None:
        channels.add(TOPIC_CALIBRATION, calibration_message(frame.camera, 0), 0)
    if beliefs is not None and beliefs.points is not None:
        channels.add(TOPIC_POINTS, point_cloud(beliefs), 0)

    traj = plan.trajectory
    q = traj.q if traj is not None else np.asarray(plan.start, dtype=np.float64)[None]
    times = np.rint((traj.t if traj is not None else np.zeros(1)) * NS_PER_S).astype(np.int64)
    matrices = joint_transforms(joints, q)
    quats = Rotation.from_matrix(matrices[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(len(q), len(joints), 4)
    camera = frame.camera.pose.matrix() if frame.camera is not None else None
    for k, ns in enumerate(times):
        msg = FrameTransforms()
        for j, joint in enumerate(joints):
            _transform(msg, joint.parent, joint.child, matrices[k, j], quats[k, j], ns)
        if camera is not None:
            _transform(msg, BASE_FRAME, CAMERA_FRAME, camera, frame.camera.pose.orientation, ns)
        channels.add(TOPIC_TF, msg, ns, sequence=k)
    if traj is not None and plan.sample_prob is not None:
        for k, ns in enumerate(times):
            channels.add(TOPIC_COLLISION, dict(laco_prob=float(plan.sample_prob[k]),
                                               threshold=float(plan.settings.laco_threshold)), ns, sequence=k)
    writer.finish()
    write_bytes_atomic(path, buffer.getvalue())
    return path
