"""The Parquet tables of a LAPP dataset: every column defined once, here.

Four tables joined by ``scene_id`` (``docs/ARCHITECTURE.md``, "The data contract"):

- ``scenes``: one row per scene (the spec, its split, where it came from);
- ``images``: encoded camera frames (PNG/JPEG bytes), several per scene possible; since
  schema 2 each with its camera (intrinsics, pose in the robot base frame), its aligned depth
  and segmentation (16-bit PNGs, ``lapp_data.image_codec``) and the arm's configuration at
  capture (below);
- ``states``: one row per queried joint configuration with its per-object ground truth;
- ``samples``: (state, image, prompt) triples with the language-conditioned label ``y_l``.

The ``images`` columns since schema 2, one row per camera frame:

- ``depth`` (nullable): the frame's depth as a 16-bit greyscale PNG of the H x W uint16
  millimetre image aligned to the colour image (same size, intrinsics and optical frame),
  0 = no reading; null when the episode frame has no depth (RGB-only recordings);
- ``depth_units`` (nullable): metres per depth unit, ``DEPTH_UNITS_M``; null exactly when
  ``depth`` is;
- ``segmentation`` (nullable): 16-bit greyscale PNG, 0 = background (table, floor), k = object
  k-1 of the scene, 65535 = robot (``SEGMENTATION_ROBOT``); null when absent (real data);
- ``intrinsics``: ``fx, fy, cx, cy`` of the colour camera in ``CameraSpec``'s convention, where
  the centre of pixel column (row) 0 lies at image coordinate 0.5
  (``lapp_data.point_map.CAMERA_SPEC_PIXEL_CENTRE``), not at OpenCV's 0;
- ``camera_to_base`` (nullable): the row-major 4 x 4 pose of the optical frame (OpenCV: x
  right, y down, z forward) in the robot base frame; null when the episode's producer says
  ``camera_pose_source`` = ``nominal`` (a real recording without a measured pose);
- ``capture_joints`` (nullable): the arm's 7 joint angles (rad) when the frame was taken;
  ``capture_time_offset_ns`` (nullable, null exactly when ``capture_joints`` is): their
  stamp minus the image's (0 in sim).

``width`` / ``height`` are the camera's; depth and segmentation have that size.

Writers build each table against its schema here (``pa.table(columns, schema=SCHEMAS[name])``,
so a missing column or a wrong type fails at write time), and readers check
``check_schema`` so a foreign file fails with the file and column named.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from lapp_data.cli import UserInputError
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.prompts import AUGMENTED_KIND, EVAL_KINDS

SHARD_SCHEMA_VERSION = 2
"""1: colour images only; 2 added depth, segmentation, the camera and the capture configuration per image."""
N_JOINTS = len(JOINT_NAMES)
"""Values per row of the ``joints`` column: the episodes' joint names, in order."""

PROMPT_KINDS = ("default", AUGMENTED_KIND, *EVAL_KINDS)
"""The ``prompt_kind`` values: training prompts (by name; augmented, training scenes only), then the
evaluation variants (``lapp_data.prompts``)."""
DEPTH_UNITS_M = 0.001
"""Metres per unit of a stored depth image: episodes carry millimetres (``16UC1``), and so do the shards."""
INTRINSICS = ("fx", "fy", "cx", "cy")
"""The values of the ``intrinsics`` column, in order."""


SCHEMAS: dict[str, pa.Schema] = {
    "scenes": pa.schema([
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("seed", pa.int64(), nullable=False),
        pa.field("n_objects", pa.int8(), nullable=False),
        pa.field("categories", pa.list_(pa.string()), nullable=False),
        pa.field("colours", pa.list_(pa.string()), nullable=False),
        pa.field("instances", pa.list_(pa.int64()), nullable=False),
        pa.field("scene_json", pa.string(), nullable=False),
        pa.field("episode", pa.string(), nullable=False),
        pa.field("episode_sha256", pa.string(), nullable=False),
    ]),
    "images": pa.schema([
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("image_id", pa.int32(), nullable=False),
        pa.field("format", pa.string(), nullable=False),
        pa.field("width", pa.int32(), nullable=False),
        pa.field("height", pa.int32(), nullable=False),
        pa.field("data", pa.binary(), nullable=False),
        pa.field("depth", pa.binary(), nullable=True),
        pa.field("depth_units", pa.float32(), nullable=True),
        pa.field("segmentation", pa.binary(), nullable=True),
        pa.field("intrinsics", pa.list_(pa.float64(), len(INTRINSICS)), nullable=False),
        pa.field("camera_to_base", pa.list_(pa.float64(), 16), nullable=True),
        pa.field("capture_joints", pa.list_(pa.float32(), N_JOINTS), nullable=True),
        pa.field("capture_time_offset_ns", pa.int64(), nullable=True),
    ]),
    "states": pa.schema([
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("state_id", pa.int32(), nullable=False),
        pa.field("joints", pa.list_(pa.float32(), N_JOINTS), nullable=False),
        pa.field("object_collision", pa.list_(pa.bool_()), nullable=False),
        pa.field("object_distance", pa.list_(pa.float32()), nullable=False),
        pa.field("table_collision", pa.bool_(), nullable=False),
        pa.field("table_distance", pa.float32(), nullable=True),
    ]),
    "samples": pa.schema([
        pa.field("scene_id", pa.string(), nullable=False),
        pa.field("state_id", pa.int32(), nullable=False),
        pa.field("image_id", pa.int32(), nullable=False),
        pa.field("prompt", pa.string(), nullable=False),
        pa.field("prompt_kind", pa.string(), nullable=False),
        pa.field("allowed", pa.list_(pa.int32()), nullable=False),
        pa.field("n_conditioned", pa.int8(), nullable=False),
        pa.field("y", pa.bool_(), nullable=False),
        pa.field("y_l", pa.bool_(), nullable=False),
    ]),
}
TABLES = tuple(SCHEMAS)

ROW_GROUP_ROWS = {"scenes": 4096, "images": 256, "states": 65536, "samples": 131072}
"""Row-group sizes: small for images (big rows) so a streaming reader holds little at once."""
ENCODED_COLUMNS = ("data", "depth", "segmentation")
"""The ``images`` columns of PNG / JPEG bytes: already compressed, so they are stored as they are
(Parquet compression and dictionary encoding would cost 6x the write time of the table for
about 1 % of its size)."""


class ShardSchemaError(UserInputError, ValueError):
    """A shard's columns do not match the contract."""


def check_schema(name: str, schema: pa.Schema, path: Path | str) -> None:
    expected = SCHEMAS[name]
    for field in expected:
        index = schema.get_field_index(field.name)
        if index < 0:
            raise ShardSchemaError(f"{path}: column {field.name!r} missing from table {name}")
        if not schema.field(index).type.equals(field.type):
            raise ShardSchemaError(f"{path}: column {field.name!r} has type {schema.field(index).type}, "
                                   f"expected {field.type}")
