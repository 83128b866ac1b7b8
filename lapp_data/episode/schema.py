"""The channels of an episode MCAP file: topics, schemas, time scheme and message mapping.

This module is the one place that says what an episode file contains, so the writer, the
reader and the real-data ingester cannot drift apart. Where Foxglove has a well-known
schema (images, calibration, transforms, 3-D scene) we use it, so an episode opens in
Foxglove as it is; the robot state and the contact labels have no Foxglove equivalent
and are JSON with a JSON Schema.

Channels (``*`` = always written by ``EpisodeWriter``):

- ``/camera/color`` * ``foxglove.CompressedImage``: one message per frame, PNG or JPEG.
- ``/camera/calibration`` * ``foxglove.CameraCalibration``: one per frame (the camera may
  be jittered per frame), pinhole ``plumb_bob`` with zero distortion.
- ``/tf`` * ``foxglove.FrameTransform``: one per frame, ``world`` -> the camera's optical
  frame. CameraCalibration carries no pose, and a per-frame jittered camera must keep its
  pose; this also places the image in Foxglove's 3-D panel.
- ``/robot/joint_states`` * JSON ``{"state_id", "name", "position"}``, one per configuration.
- ``/labels/contacts`` * JSON ``{"state_id", "object_collision", "object_distance",
  "table_collision", "table_distance"}``, one per configuration.
- ``/camera/depth`` (optional) ``foxglove.RawImage`` ``16UC1``: at most one per frame, uint16
  little-endian millimetres, 0 = no reading, aligned to the colour image (its size, its
  intrinsics, its optical frame): realsense-ros's ``aligned_depth_to_color`` convention, so the
  image opens in Foxglove as it is and, with the calibration and ``/tf``, as a point cloud.
- ``/camera/segmentation`` (optional, sim) ``foxglove.RawImage`` ``16UC1``: at most one per
  frame, aligned like depth; 0 = table, floor or background, k = object k-1 of the scene,
  ``SEGMENTATION_ROBOT`` = the robot.
- ``/camera/capture_joint_state`` (optional) JSON ``{"name", "position", "time_offset_ns"}``:
  at most one per frame, the arm's configuration when the image was taken (sim: the one it was
  rendered in; real: the joint state nearest the image stamp, ``time_offset_ns`` = that state's
  stamp minus the image's), so a model can remove the arm's own points with the kinematic
  model. JSON with the ``name`` and ``position`` fields of ``/robot/joint_states`` (radians),
  because Foxglove has no joint-state schema and its plot panel reads JSON fields as they are;
  a topic of its own, because ``/robot/joint_states`` holds the labelled configurations,
  indexed by state id, and a frame is joined by its index like every per-frame channel.
- ``/scene/entities`` (optional) ``foxglove.SceneUpdate``: triangle meshes, world frame.

Identity and time: a frame's index is the MCAP message ``sequence`` of its image, calibration,
transform, depth, segmentation and capture-joint messages (Foxglove images have no index field);
a state's id is the ``state_id`` JSON field (also written as ``sequence``). Readers join on these,
never on time, so any timestamps are allowed. By default frame ``i`` is logged at ``i`` seconds
and state ``s`` at ``1000 + s`` seconds (``log_time`` is in nanoseconds): images come first on the
Foxglove timeline and every message keeps a distinct, stable position. A frame's depth,
segmentation and capture joints are logged at its image's time.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from lapp_data.scene import CameraSpec, Pose

EPISODE_SCHEMA_VERSION = 2
"""Bumped whenever a channel or a field changes meaning; written into ``producer``.
2 added depth, segmentation and the capture configuration."""
READABLE_SCHEMA_VERSIONS = (1, 2)
"""What the reader accepts: a version-1 episode is a version-2 one without the optional
per-frame depth, segmentation and capture-joint channels."""

SCENE_METADATA = "scene"
PRODUCER_METADATA = "producer"

TOPIC_COLOR = "/camera/color"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_TF = "/tf"
TOPIC_JOINT_STATES = "/robot/joint_states"
TOPIC_CONTACTS = "/labels/contacts"
TOPIC_ENTITIES = "/scene/entities"
TOPIC_DEPTH = "/camera/depth"
TOPIC_SEGMENTATION = "/camera/segmentation"
TOPIC_CAPTURE_JOINTS = "/camera/capture_joint_state"

WORLD_FRAME = "world"
CAMERA_FRAME = "camera_color_optical_frame"
JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
"""The xArm7's joints in chain order: the one definition (the URDF, the bag reader and every
joint-state message use these names)."""
IMAGE_FORMATS = ("png", "jpeg")
IMAGE_MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "jpeg": b"\xff\xd8\xff"}
"""How each image format's bytes begin: the writer refuses data that does not match its format."""

RAW_IMAGE_ENCODING = "16UC1"
"""Depth and segmentation pixels: one uint16 each, little-endian, rows ``step`` = 2 x width bytes."""
RAW_IMAGE_DTYPE = "<u2"
SEGMENTATION_ROBOT = 65535
"""The segmentation label of the robot's pixels (0 is background, k is object k-1)."""

NS_PER_S = 1_000_000_000
STATE_TIME_OFFSET_S = 1000


def image_time_ns(frame_index: int) -> int:
    """Default log time of frame ``frame_index``."""
    return NS_PER_S * frame_index


def state_time_ns(state_id: int) -> int:
    """Default log time of state ``state_id`` (after the first 1000 frames' slots)."""
    return NS_PER_S * (STATE_TIME_OFFSET_S + state_id)


_NUMBER_OR_NULL = {"type": ["number", "null"]}

JOINT_STATE_JSON_SCHEMA: dict[str, Any] = {
    "title": "lapp.JointState",
    "description": "One queried xArm7 configuration (radians, joint1..joint7).",
    "type": "object",
    "properties": {
        "state_id": {"type": "integer", "minimum": 0},
        "name": {"type": "array", "items": {"type": "string"}, "minItems": 7, "maxItems": 7},
        "position": {"type": "array", "items": {"type": "number"}, "minItems": 7, "maxItems": 7},
    },
    "required": ["state_id", "name", "position"],
}

CAPTURE_JOINT_STATE_JSON_SCHEMA: dict[str, Any] = {
    "title": "lapp.CaptureJointState",
    "description": "The xArm7 configuration an image was taken in (radians, joint1..joint7); time_offset_ns is "
                   "the joint state's stamp minus the image's (0 in sim, where the arm is rendered in it).",
    "type": "object",
    "properties": {
        "name": JOINT_STATE_JSON_SCHEMA["properties"]["name"],
        "position": JOINT_STATE_JSON_SCHEMA["properties"]["position"],
        "time_offset_ns": {"type": "integer"},
    },
    "required": ["name", "position", "time_offset_ns"],
}

CONTACTS_JSON_SCHEMA: dict[str, Any] = {
    "title": "lapp.Contacts",
    "description": "Collision labels of one configuration; per-object lists follow the scene's object order. "
                   "Distances are signed (m, negative = penetration); null where unknown (real episodes).",
    "type": "object",
    "properties": {
        "state_id": {"type": "integer", "minimum": 0},
        "object_collision": {"type": "array", "items": {"type": "boolean"}},
        "object_distance": {"type": ["array", "null"], "items": _NUMBER_OR_NULL},
        "table_collision": {"type": "boolean"},
        "table_distance": _NUMBER_OR_NULL,
    },
    "required": ["state_id", "object_collision", "object_distance", "table_collision", "table_distance"],
}


@dataclass(frozen=True)
class ChannelDef:
    """How one topic is encoded; ``proto`` is the generated class for protobuf channels."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    proto: Any = None
    json_schema: dict | None = None
    required: bool = True

    def schema_data(self) -> bytes:
        if self.proto is not None:
            from mcap_protobuf.schema import build_file_descriptor_set  # heavy: mcap_protobuf, only to write

            return build_file_descriptor_set(self.proto).SerializeToString()
        return json.dumps(self.json_schema).encode()


def _proto(topic: str, cls: Any, required: bool = True) -> ChannelDef:
    return ChannelDef(topic, cls.DESCRIPTOR.full_name, "protobuf", "protobuf", proto=cls, required=required)


def _json(topic: str, schema: dict, required: bool = True) -> ChannelDef:
    return ChannelDef(topic, schema["title"], "jsonschema", "json", json_schema=schema, required=required)


CHANNELS: dict[str, ChannelDef] = {c.topic: c for c in (
    _proto(TOPIC_COLOR, CompressedImage),
    _proto(TOPIC_CALIBRATION, CameraCalibration),
    _proto(TOPIC_TF, FrameTransform, required=False),  # optional on read: pose then falls back to scene.camera
    _json(TOPIC_JOINT_STATES, JOINT_STATE_JSON_SCHEMA),
    _json(TOPIC_CONTACTS, CONTACTS_JSON_SCHEMA),
    _proto(TOPIC_ENTITIES, SceneUpdate, required=False),
    _proto(TOPIC_DEPTH, RawImage, required=False),
    _proto(TOPIC_SEGMENTATION, RawImage, required=False),
    _json(TOPIC_CAPTURE_JOINTS, CAPTURE_JOINT_STATE_JSON_SCHEMA, required=False),
)}
OPTIONAL_ON_WRITE = frozenset({TOPIC_ENTITIES, TOPIC_DEPTH, TOPIC_SEGMENTATION, TOPIC_CAPTURE_JOINTS})
"""Channels the writer registers on first use, so an episode without them has exactly the
version-1 layout (readers see no difference either way)."""


# --- CameraSpec <-> foxglove messages ---------------------------------------------------------

def calibration_message(camera: CameraSpec, timestamp_ns: int) -> CameraCalibration:
    """Pinhole calibration of ``camera`` (no distortion: sim renders and rectified real images)."""
    msg = CameraCalibration(frame_id=CAMERA_FRAME, width=camera.width, height=camera.height,
                            distortion_model="plumb_bob")
    msg.timestamp.FromNanoseconds(timestamp_ns)
    msg.D.extend([0.0] * 5)
    msg.K.extend([camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0])
    msg.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    msg.P.extend([camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return msg


def camera_transform_message(pose: Pose, timestamp_ns: int) -> FrameTransform:
    """``world`` -> optical frame transform, i.e. the CameraSpec pose."""
    msg = FrameTransform(parent_frame_id=WORLD_FRAME, child_frame_id=CAMERA_FRAME)
    msg.timestamp.FromNanoseconds(timestamp_ns)
    msg.translation.x, msg.translation.y, msg.translation.z = pose.position
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = pose.orientation
    return msg


def raw_image_message(pixels: np.ndarray, timestamp_ns: int) -> RawImage:
    """A ``16UC1`` image in the colour camera's optical frame; ``pixels`` is H x W uint16."""
    msg = RawImage(frame_id=CAMERA_FRAME, width=pixels.shape[1], height=pixels.shape[0],
                   encoding=RAW_IMAGE_ENCODING, step=2 * pixels.shape[1],
                   data=pixels.astype(RAW_IMAGE_DTYPE, copy=False).tobytes())
    msg.timestamp.FromNanoseconds(timestamp_ns)
    return msg


def raw_image_pixels(msg: RawImage, width: int, height: int) -> np.ndarray:
    """The H x W uint16 pixels of a ``16UC1`` message aligned to a ``width`` x ``height`` colour
    image (a read-only view of the message bytes). Raises ValueError naming the bad field."""
    if msg.encoding != RAW_IMAGE_ENCODING:
        raise ValueError(f"encoding: expected {RAW_IMAGE_ENCODING!r}, got {msg.encoding!r}")
    if msg.frame_id != CAMERA_FRAME:
        raise ValueError(f"frame_id: expected {CAMERA_FRAME!r} (aligned to colour), got {msg.frame_id!r}")
    if (msg.width, msg.height) != (width, height):
        raise ValueError(f"width x height: expected the colour camera's {width} x {height}, "
                         f"got {msg.width} x {msg.height}")
    if msg.step != 2 * width:
        raise ValueError(f"step: expected {2 * width} bytes (2 x width), got {msg.step}")
    if len(msg.data) != msg.step * height:
        raise ValueError(f"data: expected {msg.step * height} bytes (step x height), got {len(msg.data)}")
    return np.frombuffer(msg.data, dtype=RAW_IMAGE_DTYPE).reshape(height, width)


def camera_from_messages(calib: CameraCalibration, transform: FrameTransform | None,
                         default: CameraSpec) -> CameraSpec:
    """Rebuild a CameraSpec; pose from ``transform`` (else ``default``), near/far from ``default``.

    Raises ValueError (with the offending field) for calibrations a CameraSpec cannot express.
    """
    k = list(calib.K)
    if len(k) != 9:
        raise ValueError(f"K: expected 9 values, got {len(k)}")
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise ValueError(f"K: not a zero-skew pinhole matrix: {k}")
    if calib.distortion_model not in ("", "plumb_bob") or any(d != 0.0 for d in calib.D):
        raise ValueError(f"D: only undistorted images are supported, got {calib.distortion_model!r} {list(calib.D)}")
    if transform is None:
        pose = default.pose
    else:
        if transform.child_frame_id != CAMERA_FRAME or transform.parent_frame_id != WORLD_FRAME:
            raise ValueError(f"frame ids: expected {WORLD_FRAME} -> {CAMERA_FRAME}, "
                             f"got {transform.parent_frame_id} -> {transform.child_frame_id}")
        t, r = transform.translation, transform.rotation
        pose = Pose((t.x, t.y, t.z), (r.x, r.y, r.z, r.w))
    return CameraSpec(width=calib.width, height=calib.height, fx=k[0], fy=k[4], cx=k[2], cy=k[5], pose=pose,
                      near=default.near, far=default.far)


__all__ = [
    "CAMERA_FRAME", "CAPTURE_JOINT_STATE_JSON_SCHEMA", "CHANNELS", "CONTACTS_JSON_SCHEMA", "ChannelDef",
    "EPISODE_SCHEMA_VERSION", "IMAGE_FORMATS", "IMAGE_MAGIC", "JOINT_NAMES", "JOINT_STATE_JSON_SCHEMA",
    "OPTIONAL_ON_WRITE", "PRODUCER_METADATA", "RAW_IMAGE_DTYPE", "RAW_IMAGE_ENCODING", "READABLE_SCHEMA_VERSIONS",
    "SCENE_METADATA", "SEGMENTATION_ROBOT", "TOPIC_CALIBRATION", "TOPIC_CAPTURE_JOINTS", "TOPIC_COLOR",
    "TOPIC_CONTACTS", "TOPIC_DEPTH", "TOPIC_ENTITIES", "TOPIC_JOINT_STATES", "TOPIC_SEGMENTATION", "TOPIC_TF",
    "WORLD_FRAME",
    "calibration_message", "camera_from_messages", "camera_transform_message", "image_time_ns", "raw_image_message",
    "raw_image_pixels", "state_time_ns",
]
