"""The Parquet tables of a LAPP dataset: every column defined once, here.

Four tables joined by ``scene_id`` (``docs/ARCHITECTURE.md``, "The data contract"):

- ``scenes``: one row per scene (the spec, its split, where it came from);
- ``images``: encoded camera frames (PNG/JPEG bytes), several per scene possible;
- ``states``: one row per queried joint configuration with its per-object ground truth;
- ``samples``: (state, image, prompt) triples with the language-conditioned label ``y_l``.

Writers build each table against its schema here (``pa.table(columns, schema=SCHEMAS[name])``,
so a missing column or a wrong type fails at write time), and readers check
``check_schema`` so a foreign file fails with the file and column named.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from lapp_data.cli import UserInputError
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.prompts import EVAL_KINDS

SHARD_SCHEMA_VERSION = 1
N_JOINTS = len(JOINT_NAMES)
"""Values per row of the ``joints`` column: the episodes' joint names, in order."""

PROMPT_KINDS = ("default", *EVAL_KINDS)
"""The ``prompt_kind`` values: training prompts, then the evaluation variants (``lapp_data.prompts``)."""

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
