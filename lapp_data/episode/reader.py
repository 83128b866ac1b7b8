"""Reading episodes: ``read_episode`` (whole and strict), ``is_complete_episode`` and
``read_producer`` (cheap, for resume decisions).

Reads are strict. A truncated file, a missing record or a label that does not match the
scene raises ``EpisodeError`` naming the file and the channel/field, instead of becoming a
silently wrong training label downstream. The records come from
``lapp_data.episode.mcap_records``; this module decodes what they mean.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError

from lapp_data.cli import one_line
from lapp_data.episode.contacts import ContactError, check_contacts
from lapp_data.episode.mcap_records import CorruptRecord, DataSection, data_section, indexed_metadata_names
from lapp_data.episode.schema import (
    CHANNELS, IMAGE_FORMATS, JOINT_NAMES, PRODUCER_METADATA, READABLE_SCHEMA_VERSIONS, SCENE_METADATA,
    SEGMENTATION_ROBOT, TOPIC_CALIBRATION, TOPIC_CAPTURE_JOINTS, TOPIC_COLOR, TOPIC_CONTACTS, TOPIC_DEPTH,
    TOPIC_JOINT_STATES, TOPIC_SEGMENTATION, TOPIC_TF, camera_from_messages, raw_image_pixels,
)
from lapp_data.episode.types import Episode, EpisodeError, EpisodeImage
from lapp_data.episode.value_checks import all_finite_numbers, first_bad_row
from lapp_data.scene import CameraSpec, SceneSpec
from lapp_data.specs import SpecError


def is_complete_episode(path: Path) -> bool:
    """True when ``path`` is a finished episode: magic, footer and summary readable, and the
    ``scene`` and ``producer`` metadata indexed. Reads only the file's ends; resumable stages
    call it to skip scenes already done. It does not validate contents (``read_episode`` does).
    """
    path = Path(path)
    try:
        with open(path, "rb") as stream:
            names = indexed_metadata_names(stream, path)
    except (OSError, EpisodeError, CorruptRecord, struct.error, UnicodeDecodeError):
        return False
    return names is not None and SCENE_METADATA in names and PRODUCER_METADATA in names


def read_producer(path: Path) -> dict[str, str] | None:
    """The ``producer`` metadata of an episode file, without decoding its messages; None when
    the file is missing, unreadable or has none. Resumable stages compare its ``stage`` and
    ``config_hash`` with their own before they trust (or remove) an existing episode."""
    from mcap.reader import SeekingReader  # heavy: mcap's reader, only here (episodes parse via mcap_records)

    try:
        with open(path, "rb") as stream:
            for record in SeekingReader(stream).iter_metadata():
                if record.name == PRODUCER_METADATA:
                    return dict(record.metadata)
    except Exception:  # unreadable: the caller treats the file as stale
        return None
    return None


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
    except (RecursionError, ValueError) as exc:  # json.loads: nested too deep, or an integer past Python's digit limit
        raise EpisodeError(f"{path}: metadata {SCENE_METADATA}: not valid JSON ({one_line(exc)})") from None
    if PRODUCER_METADATA not in found:
        raise EpisodeError(f"{path}: metadata {PRODUCER_METADATA}: missing")
    producer = found[PRODUCER_METADATA]
    version = producer.get("episode_schema_version")
    if version not in map(str, READABLE_SCHEMA_VERSIONS):
        raise EpisodeError(f"{path}: metadata {PRODUCER_METADATA}.episode_schema_version: this code reads "
                           f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))}, got {version!r}")
    return scene, producer


def _check_channels(section: DataSection, path: Path) -> dict[int, str]:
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


_JOINT_NAMES = list(JOINT_NAMES)
_CONTACT_FIELDS = ("object_collision", "object_distance", "table_collision", "table_distance")
_JSON = json.JSONDecoder()  # json.loads without its per-call encoding sniffing (MCAP JSON is UTF-8)


def _decode_json(payload: bytes) -> Any:
    """A message's JSON. json raises RecursionError for a document nested too deep and ValueError for an
    integer past Python's digit limit, not JSONDecodeError: both are invalid JSON here, as its errors are."""
    text = str(payload, "utf-8")
    try:
        return _JSON.decode(text)
    except json.JSONDecodeError:
        raise
    except (RecursionError, ValueError) as exc:
        raise json.JSONDecodeError(one_line(exc), text[:100], 0) from None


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


def _contact_fields(msg: dict) -> tuple:
    """The message's four contact fields, as they are; ``check_contacts`` checks them per episode."""
    try:
        return tuple(msg[k] for k in _CONTACT_FIELDS)
    except KeyError:
        raise _BadField(f"missing field(s) {', '.join(k for k in _CONTACT_FIELDS if k not in msg)}") from None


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
            msg = _decode_json(payload)
            state_id = _state_id(msg)
            if state_id in (positions if topic == TOPIC_JOINT_STATES else contacts):
                raise _BadField("duplicate state id")
            if topic == TOPIC_JOINT_STATES:
                positions[state_id], times[state_id] = _joint_position(msg), log_time
            else:
                contacts[state_id] = _contact_fields(msg)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise EpisodeError(f"{path}: {topic} message at log_time {log_time}: not valid JSON ({exc})") from exc
        except _BadField as exc:
            where = f"message at log_time {log_time}" if state_id is None else f"state {state_id}"
            raise EpisodeError(f"{path}: {topic} {where}: {exc}") from None

    fields = [list(column) for column in zip(*contacts.values())] or [[], [], [], []]
    try:
        distances = dict(zip(contacts, check_contacts(*fields, n_objects)))
    except ContactError as exc:
        raise EpisodeError(f"{path}: {TOPIC_CONTACTS} state {list(contacts)[exc.row]}: {exc}") from None
    bad = first_bad_row(list(positions.values()), all_finite_numbers)
    if bad is not None:
        state_id = list(positions)[bad]
        raise EpisodeError(f"{path}: {TOPIC_JOINT_STATES} state {state_id}: position: joints must be finite "
                           f"numbers, got {positions[state_id]!r}")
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
        object_distance=np.array([distances[s] for s in range(n)], dtype=np.float32).reshape(n, n_objects),
        table_collision=np.array([c[2] for c in ordered], dtype=bool).reshape(n),
        table_distance=np.array([c[3] for c in ordered], dtype=np.float32).reshape(n),
        state_timestamps_ns=np.array([times[s] for s in range(n)], dtype=np.int64),
    )


def _capture_joints(payload: bytes, where: str) -> tuple[np.ndarray, int]:
    """(joints, time offset) of a capture joint-state message; joints read-only float32 like ``Episode.joints``."""
    try:
        msg = _decode_json(payload)
        if not isinstance(msg, dict):
            raise _BadField(f"expected a JSON object, got {type(msg).__name__}")
        position = _joint_position(msg)
        if not all_finite_numbers(position):
            raise _BadField(f"position: joints must be finite numbers, got {position!r}")
        offset = msg.get("time_offset_ns")
        if type(offset) is not int:
            raise _BadField(f"time_offset_ns: expected an integer, got {offset!r}")
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EpisodeError(f"{where}: not valid JSON ({exc})") from exc
    except _BadField as exc:
        raise EpisodeError(f"{where}: {exc}") from None
    joints = np.array(position, dtype=np.float32)
    joints.flags.writeable = False
    return joints, offset


def _aligned_image(msg: Any, camera: CameraSpec, n_objects: int | None, where: str) -> np.ndarray | None:
    """The read-only pixels of a depth or segmentation message (None: the frame has none), aligned to
    ``camera``; with ``n_objects``, a segmentation whose every value must name the background, an
    object or the robot."""
    if msg is None:
        return None
    try:
        pixels = raw_image_pixels(msg, camera.width, camera.height)
    except ValueError as exc:
        raise EpisodeError(f"{where}: {exc}") from None
    if n_objects is not None:
        bad = (pixels > n_objects) & (pixels != SEGMENTATION_ROBOT)
        if bad.any():
            raise EpisodeError(f"{where}: value {int(pixels[bad][0])} names no object (the scene has {n_objects}; "
                               f"0 = background, {SEGMENTATION_ROBOT} = robot)")
    return pixels


def _read_frames(messages: list[tuple[str, int, int, bytes]], scene: SceneSpec, has_tf: bool,
                 path: Path) -> list[EpisodeImage]:
    """The frames of an Episode from the (topic, sequence, log time, payload) frame messages."""
    images: dict[int, tuple[int, Any]] = {}
    calibrations: dict[int, Any] = {}
    transforms: dict[int, Any] = {}
    depths: dict[int, Any] = {}
    segmentations: dict[int, Any] = {}
    captures: dict[int, bytes] = {}
    per_frame = {TOPIC_COLOR: (images, CompressedImage), TOPIC_CALIBRATION: (calibrations, CameraCalibration),
                 TOPIC_TF: (transforms, FrameTransform), TOPIC_DEPTH: (depths, RawImage),
                 TOPIC_SEGMENTATION: (segmentations, RawImage), TOPIC_CAPTURE_JOINTS: (captures, None)}
    for topic, frame, log_time, payload in messages:
        table, cls = per_frame[topic]
        where = f"{path}: {topic} frame {frame}"
        if frame in table:
            raise EpisodeError(f"{where}: duplicate frame index")
        if cls is None:  # JSON: decoded below, where its fields are checked
            table[frame] = payload
            continue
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
    # depth, segmentation and capture joints are optional per frame, but each belongs to an image
    for topic, table in ((TOPIC_DEPTH, depths), (TOPIC_SEGMENTATION, segmentations),
                         (TOPIC_CAPTURE_JOINTS, captures)):
        for frame in sorted(set(table) - set(images)):
            raise EpisodeError(f"{path}: {topic} frame {frame}: no matching image message")
    _check_contiguous(images, f"{TOPIC_COLOR} frame", path)
    n_objects = len(scene.objects)
    episode_images = []
    for frame in range(len(images)):
        log_time, image = images[frame]
        where = f"{path}: {TOPIC_COLOR} frame {frame}"
        if image.format not in IMAGE_FORMATS:
            raise EpisodeError(f"{where}: format must be one of {', '.join(IMAGE_FORMATS)}, got {image.format!r}")
        try:
            camera = camera_from_messages(calibrations[frame], transforms.get(frame), scene.camera)
        except ValueError as exc:
            raise EpisodeError(f"{path}: {TOPIC_CALIBRATION} frame {frame}: {exc}") from exc
        depth = _aligned_image(depths.get(frame), camera, None, f"{path}: {TOPIC_DEPTH} frame {frame}")
        segmentation = _aligned_image(segmentations.get(frame), camera, n_objects,
                                      f"{path}: {TOPIC_SEGMENTATION} frame {frame}")
        capture_joints, capture_offset = (None, None) if frame not in captures else _capture_joints(
            captures[frame], f"{path}: {TOPIC_CAPTURE_JOINTS} frame {frame}")
        episode_images.append(EpisodeImage(frame, log_time, image.format, image.data, camera, depth_mm=depth,
                                           segmentation=segmentation, capture_joints=capture_joints,
                                           capture_time_offset_ns=capture_offset))
    return episode_images


_FRAME_TOPICS = frozenset({TOPIC_COLOR, TOPIC_CALIBRATION, TOPIC_TF, TOPIC_DEPTH, TOPIC_SEGMENTATION,
                           TOPIC_CAPTURE_JOINTS})
_STATE_TOPICS = frozenset({TOPIC_JOINT_STATES, TOPIC_CONTACTS})


def read_episode(path: Path) -> Episode:
    """Read and validate a whole episode (images stay encoded); raises EpisodeError on any defect."""
    path = Path(path)
    try:
        data = path.read_bytes()  # episodes are small (a few frames); one read serves CRCs, hash and parse
    except OSError as exc:
        raise EpisodeError(f"{path}: cannot open episode ({exc})") from exc
    section = DataSection()
    try:
        section.read(data_section(data, path))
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
    images = _read_frames(frames, scene, TOPIC_TF in topics.values(), path)
    return Episode(path=path, sha256=hashlib.sha256(data).hexdigest(), scene=scene, producer=producer,
                   images=images, **_read_states(states, len(scene.objects), path))


__all__ = ["is_complete_episode", "read_episode", "read_producer"]
