"""Episode files: one MCAP per scene, the canonical raw record of sim and real data.

Every later stage (shards, manifests, evaluation) reads episodes and nothing else, and the
real-data ingester writes them with the same ``EpisodeWriter``, so sim and real data cannot
differ in layout. The channels and the time scheme are defined in
``lapp_data.episode_schema``; this module writes and reads them.

Two properties matter to the pipeline:

- Writes are atomic. ``EpisodeWriter`` writes ``<path>.partial-<pid>`` and renames it to
  ``path`` only when the ``with`` block ends cleanly, so a file at ``path`` is always a
  finished episode and a crashed or killed stage leaves at most a partial file behind
  (``is_complete_episode`` is then the cheap resume check).
- Reads are strict. A truncated file, a missing record or a label that does not match the
  scene raises ``EpisodeError`` naming the file and the channel/field, instead of becoming a
  silently wrong training label downstream.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

from lapp_data.episode_schema import (
    CAMERA_FRAME, CHANNELS, EPISODE_SCHEMA_VERSION, IMAGE_FORMATS, JOINT_NAMES, PRODUCER_METADATA, SCENE_METADATA,
    TOPIC_CALIBRATION, TOPIC_COLOR, TOPIC_CONTACTS, TOPIC_ENTITIES, TOPIC_JOINT_STATES, TOPIC_TF, WORLD_FRAME,
    calibration_message, camera_from_messages, camera_transform_message, image_time_ns, state_time_ns,
)
from lapp_data.files import partial_path
from lapp_data.scene import CameraSpec, SceneSpec
from lapp_data.specs import SpecError

ImageFormat = Literal["png", "jpeg"]
_MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "jpeg": b"\xff\xd8\xff"}
_REQUIRED_PRODUCER_KEYS = ("version", "stage", "config_hash")
_MAX_UINT32 = 2**32 - 1
_MAX_UINT64 = 2**64 - 1


class EpisodeError(SpecError):
    """An episode file (or what is being written to it) is malformed; the message names the file and field."""


# --- value types ------------------------------------------------------------------------------

def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _as_bool(v: Any, field: str) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise SpecError(f"{field}: expected true/false, got {v!r}")
    return bool(v)


def _as_distance(v: Any, field: str) -> float | None:
    if v is None:
        return None
    if not _is_number(v) or not math.isfinite(float(v)):
        raise SpecError(f"{field}: expected a finite distance (m) or None, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class Contacts:
    """Collision labels of one configuration, per object in scene order, and for the table.

    Distances are signed (negative = penetration depth); ``None`` where unknown, as for real
    episodes whose labels come from a human or a contact sensor rather than geometry.
    """

    object_collision: tuple[bool, ...]
    object_distance: tuple[float | None, ...] | None
    table_collision: bool
    table_distance: float | None = None

    def __post_init__(self) -> None:
        # Normalise (lists, numpy scalars) so equality and JSON encoding are exact and cheap later.
        if isinstance(self.object_collision, (str, bytes)) or not isinstance(self.object_collision, Iterable):
            raise SpecError(f"object_collision: expected a sequence of booleans, got {self.object_collision!r}")
        flags = tuple(_as_bool(v, f"object_collision[{i}]") for i, v in enumerate(self.object_collision))
        object.__setattr__(self, "object_collision", flags)
        if self.object_distance is not None:
            if isinstance(self.object_distance, (str, bytes)) or not isinstance(self.object_distance, Iterable):
                raise SpecError(f"object_distance: expected a sequence of distances or None, "
                                f"got {self.object_distance!r}")
            dist = tuple(_as_distance(v, f"object_distance[{i}]") for i, v in enumerate(self.object_distance))
            if len(dist) != len(flags):
                raise SpecError(f"object_distance: expected {len(flags)} values (one per object flag), got {len(dist)}")
            object.__setattr__(self, "object_distance", dist)
        object.__setattr__(self, "table_collision", _as_bool(self.table_collision, "table_collision"))
        object.__setattr__(self, "table_distance", _as_distance(self.table_distance, "table_distance"))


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


# --- writing ----------------------------------------------------------------------------------

def _check_timestamp(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= _MAX_UINT64:
        raise EpisodeError(f"{where}: timestamp_ns must be a non-negative integer (ns), got {value!r}")
    return int(value)


class EpisodeWriter:
    """Writes one episode; use as a context manager (the file appears at ``path`` on clean exit).

    ``producer`` must hold string values for ``version`` (the lapp version), ``stage`` and
    ``config_hash``; extra string fields are kept. ``package`` (``"lapp"``) and
    ``episode_schema_version`` are added, so readers can refuse files they do not understand.
    A killed process (SIGKILL, power loss) can leave ``<path>.partial-<pid>`` behind; it is
    never mistaken for an episode, and a stage removes it once that process is gone
    (``lapp_data.files.remove_dead_leftovers``; a live writer's partial file is never touched).
    """

    def __init__(self, path: Path, scene: SceneSpec, producer: dict[str, str]):
        self.path = Path(path)
        if not isinstance(scene, SceneSpec):
            raise EpisodeError(f"{self.path}: scene: expected a SceneSpec, got {type(scene).__name__}")
        self.scene = scene
        self.producer = self._producer_record(producer)
        self._partial = partial_path(self.path)
        self._stream: IO[bytes] | None = None
        self._mcap: Any = None
        self._channel_ids: dict[str, int] = {}
        self._num_frames = 0
        self._num_states = 0
        self._closed = False

    def _producer_record(self, producer: dict[str, str]) -> dict[str, str]:
        if not isinstance(producer, dict):
            raise EpisodeError(f"{self.path}: producer: expected a mapping of strings, got {type(producer).__name__}")
        for key, value in producer.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise EpisodeError(f"{self.path}: producer.{key}: MCAP metadata values must be strings, got {value!r}")
        missing = [k for k in _REQUIRED_PRODUCER_KEYS if k not in producer]
        if missing:
            raise EpisodeError(f"{self.path}: producer: missing required field(s) {', '.join(missing)}")
        if producer.get("package", "lapp") != "lapp":
            raise EpisodeError(f"{self.path}: producer.package: must be 'lapp', got {producer['package']!r}")
        version = producer.get("episode_schema_version", str(EPISODE_SCHEMA_VERSION))
        if version != str(EPISODE_SCHEMA_VERSION):
            raise EpisodeError(f"{self.path}: producer.episode_schema_version: this code writes "
                               f"{EPISODE_SCHEMA_VERSION}, got {version!r}")
        return {"package": "lapp", **producer, "episode_schema_version": str(EPISODE_SCHEMA_VERSION)}

    # context management

    def __enter__(self) -> "EpisodeWriter":
        from mcap.writer import CompressionType, Writer

        if self._stream is not None or self._closed:
            raise EpisodeError(f"{self.path}: an EpisodeWriter can be entered only once")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self._partial, "wb")
        try:
            # enable_data_crcs: metadata records (the scene!) sit outside chunks and have no CRC of their own
            self._mcap = Writer(self._stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
            self._mcap.start(profile="", library=f"lapp {self.producer['version']}")
            self._mcap.add_metadata(SCENE_METADATA, {"json": self.scene.to_json()})
            self._mcap.add_metadata(PRODUCER_METADATA, dict(self.producer))
            for topic in CHANNELS:
                if topic == TOPIC_ENTITIES:
                    continue  # registered on first use: the channel is optional
                self._register(topic)
        except BaseException:
            self._abort()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is not None:
            self._abort()
            return False
        try:
            if self._num_frames == 0:
                raise EpisodeError(f"{self.path}: {TOPIC_COLOR}: an episode needs at least one image")
            self._mcap.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            os.replace(self._partial, self.path)
            self._closed = True
        except BaseException:
            self._abort()
            raise
        return False

    def _abort(self) -> None:
        self._closed = True
        if self._stream is not None and not self._stream.closed:
            self._stream.close()
        self._partial.unlink(missing_ok=True)

    def _register(self, topic: str) -> int:
        channel = CHANNELS[topic]
        schema_id = self._mcap.register_schema(name=channel.schema_name, encoding=channel.schema_encoding,
                                               data=channel.schema_data())
        channel_id = self._mcap.register_channel(topic=topic, message_encoding=channel.message_encoding,
                                                 schema_id=schema_id)
        self._channel_ids[topic] = channel_id
        return channel_id

    def _check_open(self) -> None:
        if self._stream is None or self._closed:
            raise EpisodeError(f"{self.path}: the writer is not open (use it as a context manager)")

    def _add(self, topic: str, data: bytes, log_time: int, sequence: int) -> None:
        channel_id = self._channel_ids.get(topic) or self._register(topic)
        self._mcap.add_message(channel_id=channel_id, log_time=log_time, publish_time=log_time, data=data,
                               sequence=sequence)

    # records

    def write_image(self, data: bytes, fmt: ImageFormat, camera: CameraSpec | None = None,
                    timestamp_ns: int | None = None) -> int:
        """Append one encoded frame with its calibration and camera pose; returns its frame index.

        ``camera`` defaults to the scene camera; pass the frame's own camera when it was
        jittered (domain randomisation, or a real camera's per-frame extrinsics).
        """
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        self._check_open()
        frame = self._num_frames
        where = f"{self.path}: {TOPIC_COLOR} frame {frame}"
        if fmt not in IMAGE_FORMATS:
            raise EpisodeError(f"{where}: format must be one of {', '.join(IMAGE_FORMATS)}, got {fmt!r}")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise EpisodeError(f"{where}: data must be the encoded image bytes, got {type(data).__name__}")
        data = bytes(data)
        if not data.startswith(_MAGIC[fmt]):
            raise EpisodeError(f"{where}: data is not a {fmt} image (bad magic bytes {data[:8]!r})")
        camera = self.scene.camera if camera is None else camera
        if not isinstance(camera, CameraSpec):
            raise EpisodeError(f"{where}: camera: expected a CameraSpec, got {type(camera).__name__}")
        if frame > _MAX_UINT32:
            raise EpisodeError(f"{where}: too many frames")
        t = image_time_ns(frame) if timestamp_ns is None else _check_timestamp(timestamp_ns, where)

        image = CompressedImage(frame_id=CAMERA_FRAME, data=data, format=fmt)
        image.timestamp.FromNanoseconds(t)
        self._add(TOPIC_COLOR, image.SerializeToString(), t, frame)
        self._add(TOPIC_CALIBRATION, calibration_message(camera, t).SerializeToString(), t, frame)
        self._add(TOPIC_TF, camera_transform_message(camera.pose, t).SerializeToString(), t, frame)
        self._num_frames += 1
        return frame

    def write_state(self, q: Sequence[float], contacts: Contacts, timestamp_ns: int | None = None) -> int:
        """Append one configuration and its labels; returns its state id (0, 1, 2, ...).

        Validates everything before writing, so a rejected state leaves the file unchanged.
        """
        self._check_open()
        state_id = self._num_states
        n_objects = len(self.scene.objects)
        try:
            joints = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}: position: {exc}") from exc
        if joints.shape != (len(JOINT_NAMES),):
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}: position: expected "
                               f"{len(JOINT_NAMES)} joint values, got shape {joints.shape}")
        if not np.all(np.isfinite(joints)):
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}: position: joints must be "
                               f"finite, got {joints.tolist()}")
        if not isinstance(contacts, Contacts):
            raise EpisodeError(f"{self.path}: {TOPIC_CONTACTS} state {state_id}: expected Contacts, "
                               f"got {type(contacts).__name__}")
        if len(contacts.object_collision) != n_objects:
            raise EpisodeError(f"{self.path}: {TOPIC_CONTACTS} state {state_id}: expected {n_objects} object flags, "
                               f"got {len(contacts.object_collision)}")
        if state_id > _MAX_UINT32:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}: too many states")
        where = f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}"
        t = state_time_ns(state_id) if timestamp_ns is None else _check_timestamp(timestamp_ns, where)

        distance = contacts.object_distance or (None,) * n_objects
        state_msg = {"state_id": state_id, "name": list(JOINT_NAMES), "position": joints.tolist()}
        contacts_msg = {"state_id": state_id, "object_collision": list(contacts.object_collision),
                        "object_distance": list(distance), "table_collision": contacts.table_collision,
                        "table_distance": contacts.table_distance}
        self._add(TOPIC_JOINT_STATES, json.dumps(state_msg, allow_nan=False).encode(), t, state_id)
        self._add(TOPIC_CONTACTS, json.dumps(contacts_msg, allow_nan=False).encode(), t, state_id)
        self._num_states += 1
        return state_id

    def write_scene_entities(self, entities: Iterable[tuple[str, Any, Sequence[float]]], timestamp_ns: int = 0) -> None:
        """Optional: one ``foxglove.SceneUpdate`` so the 3-D scene shows in Foxglove.

        ``entities`` are ``(name, mesh, rgba)``: ``mesh`` has ``vertices`` (V x 3, world frame, m)
        and ``faces`` (F x 3 vertex indices), e.g. a ``trimesh.Trimesh``; ``rgba`` in [0, 1].
        Readers ignore this channel; it is for viewing only.
        """
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        self._check_open()
        where = f"{self.path}: {TOPIC_ENTITIES}"
        t = _check_timestamp(timestamp_ns, where)
        update = SceneUpdate()
        seen: set[str] = set()
        for item in entities:
            try:
                name, mesh, rgba = item
            except (TypeError, ValueError) as exc:
                raise EpisodeError(f"{where}: expected (name, mesh, rgba) tuples, got {item!r}") from exc
            if not isinstance(name, str) or not name or name in seen:
                raise EpisodeError(f"{where}: entity names must be unique non-empty strings, got {name!r}")
            seen.add(name)
            vertices = np.asarray(getattr(mesh, "vertices", None), dtype=np.float64)
            faces = np.asarray(getattr(mesh, "faces", None))
            if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.all(np.isfinite(vertices)):
                raise EpisodeError(f"{where} {name}: vertices: expected finite V x 3 coordinates, "
                                   f"got shape {vertices.shape}")
            if (faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer)
                    or (faces.size and (faces.min() < 0 or faces.max() >= len(vertices)))):
                raise EpisodeError(f"{where} {name}: faces: expected F x 3 indices into {len(vertices)} vertices")
            colour = np.asarray(rgba, dtype=np.float64)
            if colour.shape != (4,) or not np.all((colour >= 0) & (colour <= 1)):
                raise EpisodeError(f"{where} {name}: rgba: expected 4 values in [0, 1], got {rgba!r}")

            entity = update.entities.add(frame_id=WORLD_FRAME, id=name)
            entity.timestamp.FromNanoseconds(t)
            tri = entity.triangles.add()
            tri.pose.orientation.w = 1.0
            tri.color.r, tri.color.g, tri.color.b, tri.color.a = colour.tolist()
            for x, y, z in vertices.tolist():
                tri.points.add(x=x, y=y, z=z)
            tri.indices.extend(faces.reshape(-1).astype(np.int64).tolist())
        self._add(TOPIC_ENTITIES, update.SerializeToString(), t, 0)


# --- reading: MCAP records --------------------------------------------------------------------
#
# Episodes are parsed record by record with ``struct`` rather than through ``mcap.reader``:
# that library decodes every field through a Python-level stream read, which made it most of
# build_shards' time per episode. The whole file is in memory anyway (one read serves the
# CRCs, the hash and the parse). Only what an episode needs is parsed (https://mcap.dev/spec):
# schema, channel, message, chunk (uncompressed, zstd or lz4) and metadata records, and the
# summary's metadata index for ``is_complete_episode``; every other record is skipped by its
# length, as the spec asks of readers.

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, record length
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, record length, data_section_crc
_MESSAGE = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time; the data follows
_CHANNEL = struct.Struct("<HH")  # channel id, schema id; topic, message encoding, metadata follow
_SCHEMA = struct.Struct("<H")  # schema id; name, encoding, data follow
_CHUNK = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed CRC
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_METADATA_INDEX_NAME_AT = 16  # after the metadata record's offset and length (two uint64)
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_METADATA, _OP_METADATA_INDEX, _OP_DATA_END = 0x0C, 0x0D, 0x0F
_TAIL = _FOOTER.size + len(_MCAP_MAGIC)
_SUMMARY_CRC_EXCLUDES = 4 + len(_MCAP_MAGIC)  # the CRC covers the footer up to its own CRC field


class _CorruptRecord(ValueError):
    """A record that does not parse; the callers name the file."""


def _string(body: memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(body, pos)
    end = pos + _U32.size + n
    if end > len(body):
        raise _CorruptRecord("a string runs past the end of its record")
    return str(body[pos + _U32.size:end], "utf-8"), end


def _string_map(body: memoryview, pos: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(body, pos)
    pos += _U32.size
    end = pos + n
    entries = {}
    while pos < end:
        key, pos = _string(body, pos)
        entries[key], pos = _string(body, pos)
    if pos != end:
        raise _CorruptRecord("a map's entries do not fill its length")
    return entries


def _records(view: memoryview) -> Iterable[tuple[int, memoryview]]:
    """(opcode, body) of each record in ``view``, a section of an MCAP file or a chunk's records."""
    pos, end = 0, len(view)
    while pos < end:
        opcode, length = _RECORD.unpack_from(view, pos)
        start = pos + _RECORD.size
        pos = start + length
        if pos > end:
            raise _CorruptRecord(f"record (opcode 0x{opcode:02x}) runs past the end of its section")
        yield opcode, view[start:pos]


def _chunk_records(body: memoryview) -> memoryview:
    """The decompressed, CRC-checked records of a chunk record."""
    _, _, size, crc = _CHUNK.unpack_from(body)
    compression, pos = _string(body, _CHUNK.size)
    (n,) = _U64.unpack_from(body, pos)
    compressed = body[pos + _U64.size:pos + _U64.size + n]
    if len(compressed) != n:
        raise _CorruptRecord("chunk records run past the end of the chunk")
    if compression == "zstd":
        import zstandard

        records = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        records = lz4.frame.decompress(compressed)
    elif compression == "":
        records = bytes(compressed)
    else:
        raise _CorruptRecord(f"chunk compression {compression!r} is not supported (zstd, lz4 or none)")
    if len(records) != size:
        raise _CorruptRecord(f"chunk decompresses to {len(records)} bytes, its header says {size}")
    if crc and zlib.crc32(records) != crc:
        raise _CorruptRecord("chunk CRC mismatch")
    return memoryview(records)


@dataclass
class _DataSection:
    """What an episode needs from an MCAP data section, messages in file order."""

    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    schemas: dict[int, tuple[str, str]] = field(default_factory=dict)
    """id -> (name, encoding)"""
    channels: dict[int, tuple[str, str, int]] = field(default_factory=dict)
    """id -> (topic, message encoding, schema id)"""
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)
    """(channel id, sequence, log time, data)"""

    def read(self, view: memoryview, in_chunk: bool = False) -> None:
        for opcode, body in _records(view):
            if opcode == _OP_MESSAGE:
                channel_id, sequence, log_time, _ = _MESSAGE.unpack_from(body)
                self.messages.append((channel_id, sequence, log_time, bytes(body[_MESSAGE.size:])))
            elif opcode == _OP_CHANNEL:
                channel_id, schema_id = _CHANNEL.unpack_from(body)
                topic, pos = _string(body, _CHANNEL.size)
                encoding, _ = _string(body, pos)
                self._define(self.channels, "channel", channel_id, (topic, encoding, schema_id))
            elif opcode == _OP_SCHEMA:
                (schema_id,) = _SCHEMA.unpack_from(body)
                name, pos = _string(body, _SCHEMA.size)
                encoding, _ = _string(body, pos)
                self._define(self.schemas, "schema", schema_id, (name, encoding))
            elif opcode == _OP_CHUNK and not in_chunk:
                self.read(_chunk_records(body), in_chunk=True)
            elif opcode == _OP_METADATA and not in_chunk:
                name, pos = _string(body, 0)
                self.metadata.append((name, _string_map(body, pos)))

    @staticmethod
    def _define(table: dict, kind: str, key: int, value: tuple) -> None:
        # writers repeat a schema or channel record in every chunk that uses it; that is fine, a change is not
        if table.setdefault(key, value) != value:
            raise _CorruptRecord(f"{kind} id {key} is defined twice, differently: {table[key]} and {value}")


def _footer(tail: bytes | memoryview, path: Path) -> tuple[int, int]:
    """(summary_start, summary_crc) from a file's last ``_TAIL`` bytes."""
    if len(tail) < _TAIL:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (too short)")
    opcode, length, summary_start, _, summary_crc = _FOOTER.unpack_from(tail, len(tail) - _TAIL)
    if opcode != _OP_FOOTER or length != _FOOTER.size - _RECORD.size:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad footer)")
    if tail[-len(_MCAP_MAGIC):] != _MCAP_MAGIC:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad trailing magic)")
    if summary_start == 0:
        raise EpisodeError(f"{path}: MCAP summary missing (unfinished write?)")
    return summary_start, summary_crc


def _summary(rest: memoryview, summary_crc: int, path: Path) -> memoryview:
    """The summary section's records; ``rest`` is the file from ``summary_start`` to its end."""
    if summary_crc and zlib.crc32(rest[:len(rest) - _SUMMARY_CRC_EXCLUDES]) != summary_crc:
        raise EpisodeError(f"{path}: MCAP summary CRC mismatch: corrupt file")
    return rest[:len(rest) - _TAIL]


def _data_section(data: bytes, path: Path) -> memoryview:
    """The data section's records, once magic, footer, summary and both CRCs check out.

    The mcap format puts CRCs on chunks only by default; the writer also records the
    data-section and summary CRCs, which cover the metadata records, so a flipped bit in the
    scene JSON cannot pass as a different, valid scene.
    """
    view = memoryview(data)
    if not data.startswith(_MCAP_MAGIC):
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad magic)")
    footer_at = len(data) - _TAIL
    summary_start, summary_crc = _footer(view[max(footer_at, 0):], path)
    if not len(_MCAP_MAGIC) + _DATA_END.size <= summary_start <= footer_at:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad footer)")
    _summary(view[summary_start:], summary_crc, path)
    data_end_at = summary_start - _DATA_END.size  # the Data End record closes the data section
    opcode, length, data_crc = _DATA_END.unpack_from(data, data_end_at)
    if opcode != _OP_DATA_END or length != _DATA_END.size - _RECORD.size:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (no Data End record)")
    if data_crc and zlib.crc32(view[:data_end_at]) != data_crc:
        raise EpisodeError(f"{path}: MCAP data section CRC mismatch: corrupt file")
    return view[len(_MCAP_MAGIC):data_end_at]


def is_complete_episode(path: Path) -> bool:
    """True when ``path`` is a finished episode: magic, footer and summary readable, and the
    ``scene`` and ``producer`` metadata indexed. Reads only the file's ends; resumable stages
    call it to skip scenes already done. It does not validate contents (``read_episode`` does).
    """
    path = Path(path)
    try:
        with open(path, "rb") as stream:
            size = stream.seek(0, os.SEEK_END)
            stream.seek(0)
            if stream.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
                return False
            stream.seek(max(size - _TAIL, 0))
            summary_start, summary_crc = _footer(stream.read(), path)
            if not len(_MCAP_MAGIC) <= summary_start <= size - _TAIL:
                return False
            stream.seek(summary_start)
            summary = _summary(memoryview(stream.read()), summary_crc, path)
        names = {_string(body, _METADATA_INDEX_NAME_AT)[0]
                 for opcode, body in _records(summary) if opcode == _OP_METADATA_INDEX}
    except (OSError, EpisodeError, _CorruptRecord, struct.error, UnicodeDecodeError):
        return False
    return SCENE_METADATA in names and PRODUCER_METADATA in names


# --- reading: episode contents ----------------------------------------------------------------

def _read_metadata(records: list[tuple[str, dict[str, str]]], path: Path) -> tuple[SceneSpec, dict[str, str]]:
    found: dict[str, dict[str, str]] = {}
    for name, metadata in records:
        if name in found and name in (SCENE_METADATA, PRODUCER_METADATA):
            raise EpisodeError(f"{path}: metadata {name}: appears more than once")
        found[name] = metadata
    if SCENE_METADATA not in found:
        raise EpisodeError(f"{path}: metadata {SCENE_METADATA}: missing")
    if "json" not in found[SCENE_METADATA]:
        raise EpisodeError(f"{path}: metadata {SCENE_METADATA}: missing key 'json'")
    try:
        scene = SceneSpec.from_json(found[SCENE_METADATA]["json"], source_name="scene")
    except SpecError as exc:
        raise EpisodeError(f"{path}: metadata {exc}") from exc
    if PRODUCER_METADATA not in found:
        raise EpisodeError(f"{path}: metadata {PRODUCER_METADATA}: missing")
    producer = found[PRODUCER_METADATA]
    version = producer.get("episode_schema_version")
    if version != str(EPISODE_SCHEMA_VERSION):
        raise EpisodeError(f"{path}: metadata {PRODUCER_METADATA}.episode_schema_version: this code reads "
                           f"{EPISODE_SCHEMA_VERSION}, got {version!r}")
    return scene, producer


def _check_channels(section: _DataSection, path: Path) -> dict[int, str]:
    """Channel id -> known topic, checking encodings and schema names; unknown topics are ignored."""
    by_topic: dict[str, int] = {}
    topics: dict[int, str] = {}
    for channel_id, (topic, message_encoding, schema_id) in section.channels.items():
        spec = CHANNELS.get(topic)
        if spec is None:
            continue
        if topic in by_topic:
            raise EpisodeError(f"{path}: {topic}: more than one channel with this topic")
        schema_name, schema_encoding = section.schemas.get(schema_id, (None, None))
        got = (message_encoding, schema_encoding, schema_name)
        want = (spec.message_encoding, spec.schema_encoding, spec.schema_name)
        if got != want:
            raise EpisodeError(f"{path}: {topic}: expected (message encoding, schema encoding, schema) "
                               f"{want}, got {got}")
        by_topic[topic] = channel_id
        topics[channel_id] = topic
    for topic, spec in CHANNELS.items():
        if spec.required and topic not in by_topic:
            raise EpisodeError(f"{path}: {topic}: channel missing")
    return topics


class _BadField(ValueError):
    """One field of one message is malformed; the reader adds the file, topic and state."""


_NUMBER_TYPES = frozenset({int, float})
_JOINT_NAMES = list(JOINT_NAMES)
_CONTACT_FIELDS = ("object_collision", "object_distance", "table_collision", "table_distance")
_JSON = json.JSONDecoder()  # json.loads without its per-call encoding sniffing (MCAP JSON is UTF-8)


def _all_finite_numbers(values: list, allow_none: bool = False) -> bool:
    """Every value a finite int/float (bools excluded) or, if allowed, None.

    It checks the set of types once instead of testing each value with isinstance: it runs
    over every number of every state when datasets are built.
    """
    types = set(map(type, values))
    if allow_none and type(None) in types:
        types.discard(type(None))
        values = [v for v in values if v is not None]
    return types <= _NUMBER_TYPES and all(map(math.isfinite, values))


def _all_bools(values: list) -> bool:
    return set(map(type, values)) <= {bool}


def _state_id(msg: Any) -> int:
    if not isinstance(msg, dict):
        raise _BadField(f"expected a JSON object, got {type(msg).__name__}")
    state_id = msg.get("state_id")
    if type(state_id) is not int or state_id < 0:  # JSON integers are exactly int; true/false are bool
        raise _BadField(f"state_id: expected a non-negative integer, got {state_id!r}")
    return state_id


def _joint_position(msg: dict) -> list:
    """The message's position list, its shape checked; its values are checked per episode."""
    if msg.get("name") != _JOINT_NAMES:
        raise _BadField(f"name: expected {_JOINT_NAMES}, got {msg.get('name')!r}")
    position = msg.get("position")
    if not isinstance(position, list) or len(position) != len(JOINT_NAMES):
        raise _BadField(f"position: expected {len(JOINT_NAMES)} numbers, got {position!r}")
    return position


def _contact_fields(msg: dict, n_objects: int) -> tuple[list, list, bool, float | None]:
    """(flags, distances, table flag, table distance), shapes and scalars checked; the per-object
    values are checked per episode."""
    try:
        flags, distance = msg["object_collision"], msg["object_distance"]
        table_collision, table_distance = msg["table_collision"], msg["table_distance"]
    except KeyError:
        raise _BadField(f"missing field(s) {', '.join(k for k in _CONTACT_FIELDS if k not in msg)}") from None
    if not isinstance(flags, list):
        raise _BadField(f"object_collision: expected a list, got {flags!r}")
    if len(flags) != n_objects:
        raise _BadField(f"expected {n_objects} object flags, got {len(flags)}")
    if distance is None:
        distance = [None] * n_objects
    if not isinstance(distance, list) or len(distance) != n_objects:
        raise _BadField(f"object_distance: expected {n_objects} distances or nulls, got {distance!r}")
    if not isinstance(table_collision, bool):
        raise _BadField(f"table_collision: expected true/false, got {table_collision!r}")
    if not (table_distance is None or (_is_number(table_distance) and math.isfinite(table_distance))):
        raise _BadField(f"table_distance: expected a finite number or null, got {table_distance!r}")
    return flags, distance, table_collision, table_distance


def _check_column(rows: dict[int, list], valid: Any, topic: str, problem: str, path: Path) -> None:
    """Check one per-state list field of every state in one call of ``valid``.

    ``valid`` holds for a concatenation exactly when it holds for every part, so only a
    failing column is searched, message by message, for the first state to name.
    """
    if valid(list(chain.from_iterable(rows.values()))):
        return
    state_id, values = next((s, v) for s, v in rows.items() if not valid(v))
    raise EpisodeError(f"{path}: {topic} state {state_id}: {problem}, got {values!r}")


def _check_contiguous(ids: Iterable[int], what: str, path: Path) -> None:
    expected = 0
    for i in sorted(ids):
        if i != expected:
            raise EpisodeError(f"{path}: {what} {expected}: missing (ids must run 0..n-1)")
        expected += 1


def _read_states(messages: list[tuple[str, int, bytes]], n_objects: int, path: Path) -> dict[str, np.ndarray]:
    """The state columns of an Episode from the (topic, log time, JSON payload) state messages."""
    positions: dict[int, list] = {}
    times: dict[int, int] = {}
    contacts: dict[int, tuple] = {}
    for topic, log_time, payload in messages:
        state_id = None
        try:
            msg = _JSON.decode(str(payload, "utf-8"))
            state_id = _state_id(msg)
            if state_id in (positions if topic == TOPIC_JOINT_STATES else contacts):
                raise _BadField("duplicate state id")
            if topic == TOPIC_JOINT_STATES:
                positions[state_id], times[state_id] = _joint_position(msg), log_time
            else:
                contacts[state_id] = _contact_fields(msg, n_objects)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise EpisodeError(f"{path}: {topic} message at log_time {log_time}: not valid JSON ({exc})") from exc
        except _BadField as exc:
            where = f"message at log_time {log_time}" if state_id is None else f"state {state_id}"
            raise EpisodeError(f"{path}: {topic} {where}: {exc}") from None

    _check_column(positions, _all_finite_numbers, TOPIC_JOINT_STATES, "position: joints must be finite numbers",
                  path)
    _check_column({s: c[0] for s, c in contacts.items()}, _all_bools, TOPIC_CONTACTS,
                  "object_collision: expected booleans", path)
    _check_column({s: c[1] for s, c in contacts.items()}, lambda v: _all_finite_numbers(v, allow_none=True),
                  TOPIC_CONTACTS, "object_distance: expected finite numbers or nulls", path)
    # joints and contacts pair up one to one
    for state_id in sorted(set(positions) ^ set(contacts)):
        topic, other = ((TOPIC_CONTACTS, TOPIC_JOINT_STATES) if state_id in positions
                        else (TOPIC_JOINT_STATES, TOPIC_CONTACTS))
        raise EpisodeError(f"{path}: {topic} state {state_id}: missing (the state has a {other} message)")
    _check_contiguous(positions, f"{TOPIC_JOINT_STATES} state", path)

    n = len(positions)
    ordered = [contacts[s] for s in range(n)]
    # float32 columns: numpy turns the JSON nulls (unknown distances) into NaN
    return dict(
        joints=np.array([positions[s] for s in range(n)], dtype=np.float32).reshape(n, len(JOINT_NAMES)),
        object_collision=np.array([c[0] for c in ordered], dtype=bool).reshape(n, n_objects),
        object_distance=np.array([c[1] for c in ordered], dtype=np.float32).reshape(n, n_objects),
        table_collision=np.array([c[2] for c in ordered], dtype=bool).reshape(n),
        table_distance=np.array([c[3] for c in ordered], dtype=np.float32).reshape(n),
        state_timestamps_ns=np.array([times[s] for s in range(n)], dtype=np.int64),
    )


def _read_frames(messages: list[tuple[str, int, int, bytes]], default_camera: CameraSpec, has_tf: bool,
                 path: Path) -> list[EpisodeImage]:
    """The frames of an Episode from the (topic, sequence, log time, protobuf payload) frame messages."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from google.protobuf.message import DecodeError

    images: dict[int, tuple[int, Any]] = {}
    calibrations: dict[int, Any] = {}
    transforms: dict[int, Any] = {}
    per_frame = {TOPIC_COLOR: (images, CompressedImage), TOPIC_CALIBRATION: (calibrations, CameraCalibration),
                 TOPIC_TF: (transforms, FrameTransform)}
    for topic, frame, log_time, payload in messages:
        table, cls = per_frame[topic]
        where = f"{path}: {topic} frame {frame}"
        if frame in table:
            raise EpisodeError(f"{where}: duplicate frame index")
        try:
            decoded = cls.FromString(payload)
        except DecodeError as exc:
            raise EpisodeError(f"{where}: corrupt protobuf message ({exc})") from exc
        table[frame] = (log_time, decoded) if topic == TOPIC_COLOR else decoded

    # every image needs its calibration (and pose, when the file has /tf), and vice versa
    if not images:
        raise EpisodeError(f"{path}: {TOPIC_COLOR}: no image")
    for topic, table in ((TOPIC_CALIBRATION, calibrations), (TOPIC_TF, transforms)):
        if not has_tf and topic == TOPIC_TF:
            continue
        for frame in sorted(set(images) ^ set(table)):
            side = "image" if frame not in images else topic.rsplit("/", 1)[-1]
            raise EpisodeError(f"{path}: {topic} frame {frame}: no matching {side} message")
    _check_contiguous(images, f"{TOPIC_COLOR} frame", path)
    episode_images = []
    for frame in range(len(images)):
        log_time, image = images[frame]
        where = f"{path}: {TOPIC_COLOR} frame {frame}"
        if image.format not in IMAGE_FORMATS:
            raise EpisodeError(f"{where}: format must be one of {', '.join(IMAGE_FORMATS)}, got {image.format!r}")
        try:
            camera = camera_from_messages(calibrations[frame], transforms.get(frame), default_camera)
        except ValueError as exc:
            raise EpisodeError(f"{path}: {TOPIC_CALIBRATION} frame {frame}: {exc}") from exc
        episode_images.append(EpisodeImage(frame, log_time, image.format, image.data, camera))
    return episode_images


_FRAME_TOPICS = frozenset({TOPIC_COLOR, TOPIC_CALIBRATION, TOPIC_TF})
_STATE_TOPICS = frozenset({TOPIC_JOINT_STATES, TOPIC_CONTACTS})


def read_episode(path: Path) -> Episode:
    """Read and validate a whole episode (images stay encoded); raises EpisodeError on any defect."""
    path = Path(path)
    try:
        data = path.read_bytes()  # episodes are small (a few frames); one read serves CRCs, hash and parse
    except OSError as exc:
        raise EpisodeError(f"{path}: cannot open episode ({exc})") from exc
    section = _DataSection()
    try:
        section.read(_data_section(data, path))
    except EpisodeError:
        raise
    except Exception as exc:  # struct.error, bad compression, a chunk CRC: all mean a corrupt file
        raise EpisodeError(f"{path}: not a readable MCAP file: corrupt record ({type(exc).__name__}: {exc})") \
            from exc
    scene, producer = _read_metadata(section.metadata, path)
    topics = _check_channels(section, path)
    frames, states = [], []
    for channel_id, sequence, log_time, payload in section.messages:
        topic = topics.get(channel_id)
        if topic in _STATE_TOPICS:
            states.append((topic, log_time, payload))
        elif topic in _FRAME_TOPICS:
            frames.append((topic, sequence, log_time, payload))
        elif channel_id not in section.channels:
            raise EpisodeError(f"{path}: message at log_time {log_time} on channel id {channel_id}, "
                               f"which no channel record declares")
        # else: /scene/entities (for viewing only) or a topic readers do not use
    images = _read_frames(frames, scene.camera, TOPIC_TF in topics.values(), path)
    return Episode(path=path, sha256=hashlib.sha256(data).hexdigest(), scene=scene, producer=producer,
                   images=images, **_read_states(states, len(scene.objects), path))


__all__ = [
    "Contacts", "EPISODE_SCHEMA_VERSION", "Episode", "EpisodeError", "EpisodeImage", "EpisodeWriter",
    "is_complete_episode", "read_episode",
]
