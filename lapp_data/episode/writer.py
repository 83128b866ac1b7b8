"""``EpisodeWriter``: one episode MCAP file, written whole or not at all.

The writer writes ``<path>.partial-<pid>`` and renames it to ``path`` only when the ``with``
block ends cleanly, so a file at ``path`` is always a finished episode and a crashed or
killed stage leaves at most a partial file behind. Every record is checked before any of it
is written, so a refused call leaves the file as it was.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from lapp_data.episode.contacts import ContactColumns, ContactError, Contacts, ContactTable, contact_rows
from lapp_data.episode.schema import (
    CAMERA_FRAME, CHANNELS, EPISODE_SCHEMA_VERSION, IMAGE_FORMATS, IMAGE_MAGIC, JOINT_NAMES, OPTIONAL_ON_WRITE,
    PRODUCER_METADATA, SCENE_METADATA, SEGMENTATION_ROBOT, TOPIC_CALIBRATION, TOPIC_CAPTURE_JOINTS, TOPIC_COLOR,
    TOPIC_CONTACTS, TOPIC_DEPTH, TOPIC_ENTITIES, TOPIC_JOINT_STATES, TOPIC_SEGMENTATION, TOPIC_TF, WORLD_FRAME,
    calibration_message, camera_transform_message, image_time_ns, raw_image_message, state_time_ns,
)
from lapp_data.episode.types import EpisodeError, ImageFormat
from lapp_data.files import partial_path
from lapp_data.scene import CameraSpec, SceneSpec

_REQUIRED_PRODUCER_KEYS = ("version", "stage", "config_hash")
_MAX_UINT32 = 2**32 - 1
_MAX_UINT64 = 2**64 - 1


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
        from mcap.writer import CompressionType, Writer  # heavy: mcap's writer, only when an episode is written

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
                if topic not in OPTIONAL_ON_WRITE:  # those are registered on first use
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
                    timestamp_ns: int | None = None, depth_mm: np.ndarray | None = None,
                    segmentation: np.ndarray | None = None, capture_joints: np.ndarray | None = None,
                    capture_time_offset_ns: int = 0) -> int:
        """Append one encoded frame with its calibration and camera pose; returns its frame index.

        ``camera`` defaults to the scene camera; pass the frame's own camera when it was
        jittered (domain randomisation, or a real camera's per-frame extrinsics). Optional,
        each aligned to this frame: ``depth_mm`` (H x W uint16 millimetres, 0 = no reading, the
        colour image's size), ``segmentation`` (H x W uint16: 0 background, k object k-1,
        ``SEGMENTATION_ROBOT`` the robot) and ``capture_joints`` (the 7 joint angles the image
        was taken in, with ``capture_time_offset_ns`` = their stamp minus the image's).
        Everything is checked before anything is written.
        """
        self._check_open()
        frame = self._num_frames
        where = f"{self.path}: {TOPIC_COLOR} frame {frame}"
        if fmt not in IMAGE_FORMATS:
            raise EpisodeError(f"{where}: format must be one of {', '.join(IMAGE_FORMATS)}, got {fmt!r}")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise EpisodeError(f"{where}: data must be the encoded image bytes, got {type(data).__name__}")
        data = bytes(data)
        if not data.startswith(IMAGE_MAGIC[fmt]):
            raise EpisodeError(f"{where}: data is not a {fmt} image (bad magic bytes {data[:8]!r})")
        camera = self.scene.camera if camera is None else camera
        if not isinstance(camera, CameraSpec):
            raise EpisodeError(f"{where}: camera: expected a CameraSpec, got {type(camera).__name__}")
        if frame > _MAX_UINT32:
            raise EpisodeError(f"{where}: too many frames")
        t = image_time_ns(frame) if timestamp_ns is None else _check_timestamp(timestamp_ns, where)
        aligned = {topic: (name, pixels) for topic, name, pixels in (
            (TOPIC_DEPTH, "depth_mm", depth_mm), (TOPIC_SEGMENTATION, "segmentation", segmentation))
            if pixels is not None}
        if aligned:
            shape = self._aligned_shape(data, camera, where)
            for topic, (name, pixels) in aligned.items():
                self._check_aligned(pixels, shape, f"{self.path}: {topic} frame {frame}: {name}")
        if segmentation is not None:
            self._check_segmentation(segmentation, f"{self.path}: {TOPIC_SEGMENTATION} frame {frame}: segmentation")
        capture = None if capture_joints is None else self._capture_message(
            capture_joints, capture_time_offset_ns, f"{self.path}: {TOPIC_CAPTURE_JOINTS} frame {frame}")

        image = CompressedImage(frame_id=CAMERA_FRAME, data=data, format=fmt)
        image.timestamp.FromNanoseconds(t)
        self._add(TOPIC_COLOR, image.SerializeToString(), t, frame)
        self._add(TOPIC_CALIBRATION, calibration_message(camera, t).SerializeToString(), t, frame)
        self._add(TOPIC_TF, camera_transform_message(camera.pose, t).SerializeToString(), t, frame)
        for topic, (_, pixels) in aligned.items():
            self._add(topic, raw_image_message(pixels, t).SerializeToString(), t, frame)
        if capture is not None:
            self._add(TOPIC_CAPTURE_JOINTS, capture, t, frame)
        self._num_frames += 1
        return frame

    @staticmethod
    def _aligned_shape(data: bytes, camera: CameraSpec, where: str) -> tuple[int, int]:
        """(height, width) of the colour image, from its header alone; aligned images must have it,
        and so must the camera (aligned means the colour intrinsics)."""
        from PIL import Image, UnidentifiedImageError  # heavy: PIL, only to read an aligned image's header

        try:
            width, height = Image.open(io.BytesIO(data)).size  # reads the header only
        except (UnidentifiedImageError, OSError) as exc:
            raise EpisodeError(f"{where}: data: cannot read the image header ({exc})") from exc
        if (camera.width, camera.height) != (width, height):
            raise EpisodeError(f"{where}: camera: the image is {width} x {height}, the camera "
                               f"{camera.width} x {camera.height}; depth and segmentation are aligned to both")
        return height, width

    @staticmethod
    def _check_aligned(pixels: Any, shape: tuple[int, int], where: str) -> None:
        """``pixels`` must be an H x W uint16 image of the colour image's ``shape``."""
        if not isinstance(pixels, np.ndarray) or pixels.dtype.kind != "u" or pixels.dtype.itemsize != 2:
            got = pixels.dtype if isinstance(pixels, np.ndarray) else type(pixels).__name__
            raise EpisodeError(f"{where}: expected a uint16 numpy array, got {got}")
        if pixels.shape != shape:
            raise EpisodeError(f"{where}: expected {shape[0]} x {shape[1]} (the colour image's height x width), "
                               f"got shape {pixels.shape}")

    def _check_segmentation(self, labels: np.ndarray, where: str) -> None:
        n_objects = len(self.scene.objects)
        bad = (labels > n_objects) & (labels != SEGMENTATION_ROBOT)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise EpisodeError(f"{where}: value {int(labels[row, col])} at pixel (row {row}, column {col}) names "
                               f"no object (the scene has {n_objects}; 0 = background, {SEGMENTATION_ROBOT} = robot)")

    @staticmethod
    def _capture_message(q: Any, time_offset_ns: Any, where: str) -> bytes:
        try:
            joints = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise EpisodeError(f"{where}: capture_joints: {exc}") from exc
        if joints.shape != (len(JOINT_NAMES),) or not np.isfinite(joints).all():
            raise EpisodeError(f"{where}: capture_joints: expected {len(JOINT_NAMES)} finite joint values, "
                               f"got {joints.tolist()!r} (shape {joints.shape})")
        if isinstance(time_offset_ns, bool) or not isinstance(time_offset_ns, (int, np.integer)):
            raise EpisodeError(f"{where}: capture_time_offset_ns: expected an integer (ns), got {time_offset_ns!r}")
        return json.dumps({"name": list(JOINT_NAMES), "position": joints.tolist(),
                           "time_offset_ns": int(time_offset_ns)}).encode()

    def write_state(self, q: Sequence[float], contacts: Contacts, timestamp_ns: int | None = None) -> int:
        """Append one configuration and its labels; returns its state id (0, 1, 2, ...).

        The same as ``write_states`` with one row, and written byte for byte the same.
        """
        self._check_open()
        state_id = self._num_states
        where = f"{self.path}: {TOPIC_JOINT_STATES} state {state_id}: position"
        try:
            joints = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise EpisodeError(f"{where}: {exc}") from exc
        if joints.shape != (len(JOINT_NAMES),):
            raise EpisodeError(f"{where}: expected {len(JOINT_NAMES)} joint values, got shape {joints.shape}")
        if not isinstance(contacts, Contacts):
            raise EpisodeError(f"{self.path}: {TOPIC_CONTACTS} state {state_id}: expected Contacts, "
                               f"got {type(contacts).__name__}")
        self.write_states(joints[np.newaxis], ContactTable.of([contacts]), [timestamp_ns])
        return state_id

    def write_states(self, q: Any, labels: ContactColumns,
                     timestamps_ns: Sequence[int | None] | None = None) -> range:
        """Append S configurations (``q``: S x 7, radians) and their labels (S rows of each
        ``labels`` column); returns their state ids.

        ``timestamps_ns`` gives each state's log time (None: the default, ``state_time_ns``).
        Every state is checked before any is written, so a refused batch leaves the file
        unchanged.
        """
        self._check_open()
        first = self._num_states
        joints = self._joint_rows(q, first)
        n_states = len(joints)
        try:
            rows = contact_rows(labels, n_states, len(self.scene.objects))
        except ContactError as exc:
            where = "" if exc.row is None else f" state {first + exc.row}"
            raise EpisodeError(f"{self.path}: {TOPIC_CONTACTS}{where}: {exc}") from None
        if timestamps_ns is None:
            timestamps_ns = [None] * n_states
        if len(timestamps_ns) != n_states:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES}: timestamps_ns: expected {n_states} "
                               f"(one per state), got {len(timestamps_ns)}")
        if first + n_states - 1 > _MAX_UINT32:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {_MAX_UINT32 + 1}: too many states")
        times = [state_time_ns(first + row) if t is None
                 else _check_timestamp(t, f"{self.path}: {TOPIC_JOINT_STATES} state {first + row}")
                 for row, t in enumerate(timestamps_ns)]

        names = list(JOINT_NAMES)
        for row, position in enumerate(joints.tolist()):
            state_id, t = first + row, times[row]
            state_msg = {"state_id": state_id, "name": names, "position": position}
            contacts_msg = {"state_id": state_id, "object_collision": rows.object_collision[row],
                            "object_distance": rows.object_distance[row],
                            "table_collision": rows.table_collision[row], "table_distance": rows.table_distance[row]}
            self._add(TOPIC_JOINT_STATES, json.dumps(state_msg, allow_nan=False).encode(), t, state_id)
            self._add(TOPIC_CONTACTS, json.dumps(contacts_msg, allow_nan=False).encode(), t, state_id)
        self._num_states += n_states
        return range(first, first + n_states)

    def _joint_rows(self, q: Any, first: int) -> np.ndarray:
        """``q`` as S x 7 float64, every joint finite; errors name the first bad state."""
        try:
            joints = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES}: position: {exc}") from exc
        if joints.ndim != 2 or joints.shape[1] != len(JOINT_NAMES):
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES}: position: expected S x {len(JOINT_NAMES)} "
                               f"joint values, got shape {joints.shape}")
        bad = np.flatnonzero(~np.isfinite(joints).all(axis=1))
        if bad.size:
            raise EpisodeError(f"{self.path}: {TOPIC_JOINT_STATES} state {first + int(bad[0])}: position: joints "
                               f"must be finite, got {joints[bad[0]].tolist()}")
        return joints

    def write_scene_entities(self, entities: Iterable[tuple[str, Any, Sequence[float]]], timestamp_ns: int = 0) -> None:
        """Optional: one ``foxglove.SceneUpdate`` so the 3-D scene shows in Foxglove.

        ``entities`` are ``(name, mesh, rgba)``: ``mesh`` has ``vertices`` (V x 3, world frame, m)
        and ``faces`` (F x 3 vertex indices), e.g. a ``trimesh.Trimesh``; ``rgba`` in [0, 1].
        Readers ignore this channel; it is for viewing only.
        """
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


__all__ = ["EpisodeWriter"]
