"""Reading ROS 1 ``.bag`` files, ROS 2 bag folders (``rosbags``) and librealsense ``.db3``
recordings (``lapp_data.rosbag.db3``): topics and messages.

Message types are taken from the definitions stored in the bag (ROS 1 always has them; ROS 2
bags that lack them fall back to the ROS 2 Humble definitions, which are the same for the
messages read here). Only the topics that are read are deserialised, so an unrelated topic of
an unknown or vendor type (RealSense's ``realsense_msgs``) never stops the ingest. A truncated
or corrupt bag raises ``BagError``, never a bare rosbags or struct error.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.rosbag.codecs import (
    COMPRESSED_DEPTH_SUFFIX,
    COMPRESSED_IMAGE,
    IMAGE,
    IMAGE_TYPES,
    JOINT_STATE,
    ColourFrame,
    DepthFrame,
    JointStateRecord,
    compressed_image,
    decode_compressed_depth,
    decode_depth_image,
    encode_raw_image,
    header_stamp_ns,
    joint_order,
    parse_camera_info,
)
from lapp_data.rosbag.db3 import DB3_SUFFIX, Db3Reader
from lapp_data.rosbag.errors import BagError, describe, message_layout
from lapp_data.rosbag.layouts import (
    DepthStream,
    detect_camera_info_topic,
    detect_color_topic,
    detect_depth_stream,
    viewer_depth_units,
    viewer_extrinsic,
)
from lapp_data.rosbag.librealsense import STRING, device_records


def is_ros2_bag(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / "metadata.yaml").is_file()


class RosbagSource:
    """One ROS 1 bag (``NAME.bag``), ROS 2 bag folder or librealsense ``NAME.db3``, opened for
    reading (a context manager)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.name = self.path.name
        self.is_db3 = self.path.suffix == DB3_SUFFIX and not self.path.is_dir()
        self.is_ros2 = self.path.is_dir() or self.is_db3  # CDR messages, ROS 2 types
        self._reader: Any = None
        self._stores: dict[tuple[str, str], Any] = {}

    # opening

    def __enter__(self) -> RosbagSource:
        self.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def open(self) -> None:
        # rosbags (heavy): imported when a bag is opened
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2

        if self.is_ros2 and not self.is_db3 and not is_ros2_bag(self.path):
            raise BagError(f"{self.name}: not a ROS 2 bag folder (no metadata.yaml)")
        if not self.is_ros2 and self.path.suffix != ".bag":
            raise BagError(f"{self.name}: not a ROS 1 bag (expected a .bag file)")
        try:
            reader = Db3Reader(self.path) if self.is_db3 else (Reader2 if self.is_ros2 else Reader1)(self.path)
            reader.open()
        except Exception as exc:  # ReaderError, struct/EOF errors, YAML errors, sqlite errors...
            what = "recording" if self.is_db3 else "bag"
            raise BagError(f"{self.name}: cannot open {what}: truncated or corrupt? ({describe(exc)})") from exc
        self._reader = reader

    def close(self) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            try:
                reader.close()
            except Exception:  # closing a reader whose file turned out corrupt must not mask the first error
                pass

    def _check_open(self) -> Any:
        if self._reader is None:
            raise BagError(f"{self.name}: the bag is not open")
        return self._reader

    # topics

    @property
    def topics(self) -> dict[str, str | None]:
        """Topic -> message type (``None`` where connections disagree)."""
        return {name: info.msgtype for name, info in self._check_open().topics.items()}

    def message_count(self, topic: str) -> int:
        """Messages on ``topic`` according to the bag's index (ROS 1) or metadata (ROS 2)."""
        return sum(c.msgcount for c in self._connections(topic))

    def _connections(self, topic: str) -> list[Any]:
        return [c for c in self._check_open().connections if c.topic == topic]

    def topics_of(self, msgtypes: Sequence[str]) -> list[str]:
        """The topics of these message types, sorted."""
        return sorted(t for t, mt in self.topics.items() if mt in msgtypes)

    # layouts (lapp_data.rosbag.layouts)

    def detect_color_topic(self, override: str | None = None) -> str:
        """The colour image topic: ``override`` if given (checked), else auto-detected (``layouts``)."""
        return detect_color_topic(self, override)

    def detect_camera_info_topic(self, color_topic: str, override: str | None = None) -> str:
        """The ``CameraInfo`` topic of ``color_topic`` (``layouts``)."""
        return detect_camera_info_topic(self, color_topic, override)

    def detect_depth_stream(self, color_topic: str) -> DepthStream | None:
        """The depth stream that goes with ``color_topic``, or None when the bag has none (``layouts``)."""
        return detect_depth_stream(self, color_topic)

    def viewer_depth_units(self, depth_topic: str) -> float:
        """Metres per depth unit of a Viewer depth stream (``layouts``)."""
        return viewer_depth_units(self, depth_topic)

    def viewer_extrinsic(self, from_topic: str, to_topic: str) -> RigidTransform:
        """``p_to = R p_from + t`` between two Viewer streams (``layouts``)."""
        return viewer_extrinsic(self, from_topic, to_topic)

    # messages

    def _store(self, connection: Any) -> Any:
        """A typestore holding ``connection``'s message type, from the bag's own definition."""
        # rosbags (heavy): imported when a bag is read
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        key = (connection.msgtype, connection.msgdef.data)
        if key not in self._stores:
            fmt = connection.msgdef.format
            if fmt == MessageDefinitionFormat.NONE:
                store = get_typestore(Stores.ROS2_HUMBLE if self.is_ros2 else Stores.ROS1_NOETIC)
            else:
                if fmt == MessageDefinitionFormat.MSG:
                    types = get_types_from_msg(connection.msgdef.data, connection.msgtype)
                else:
                    types = {}
                    sep = "=" * 80 + "\n"
                    data = connection.msgdef.data
                    chunks = [c.split("\n", 1)[1] for c in data.split(sep)[1:]] if data.startswith(f"{sep}IDL: ") \
                        else [data]
                    for idl in chunks:
                        types.update(get_types_from_idl(idl))
                store = get_typestore(Stores.EMPTY)
                store.register(types)
            self._stores[key] = store
        return self._stores[key]

    def iter_messages(self, topic: str) -> Iterator[tuple[int, int, Any]]:
        """``(index, log_time_ns, message)`` for each message on ``topic``, in recording order."""
        connections = self._connections(topic)
        if not connections:
            raise BagError(f"{self.name}: {topic}: no such topic")
        reader = self._check_open()
        index = 0  # the message being read
        try:
            for connection, timestamp, raw in reader.messages(connections=connections):
                store = self._store(connection)
                if self.is_ros2:
                    if connection.ext.serialization_format != "cdr":
                        raise BagError(f"{self.name}: {topic}: unsupported serialization "
                                       f"{connection.ext.serialization_format!r} (expected cdr)")
                    message = store.deserialize_cdr(raw, connection.msgtype)
                else:
                    message = _deserialize_ros1(store, raw, connection.msgtype)
                yield index, int(timestamp), message
                index += 1
        except BagError:
            raise
        except Exception as exc:  # corrupt chunk, bad compression, undecodable message...
            raise BagError(f"{self.name}: {topic} message {index}: cannot read: truncated or corrupt bag? "
                           f"({describe(exc)})") from exc

    def header_stamps(self, topic: str) -> list[int]:
        """``header.stamp`` (ns) of every message on ``topic``, in recording order."""
        stamps = []
        for index, _, msg in self.iter_messages(topic):
            with message_layout(f"{self.name}: {topic} message {index}"):
                stamps.append(header_stamp_ns(msg))
        return stamps

    def camera_info(self, topic: str) -> PinholeIntrinsics:
        """Intrinsics from the first message on ``topic`` (K must be a zero-skew pinhole matrix)."""
        for index, _, msg in self.iter_messages(topic):
            where = f"{self.name}: {topic} message {index}"
            with message_layout(where):
                return parse_camera_info(msg, where)
        raise BagError(f"{self.name}: {topic}: no CameraInfo message")

    def iter_color_frames(self, topic: str, keep: set[int] | None = None) -> Iterator[ColourFrame]:
        """Encoded frames of ``topic`` (only indices in ``keep``, when given), in recording order."""
        msgtype = self.topics.get(topic)
        if msgtype not in IMAGE_TYPES:
            raise BagError(f"{self.name}: {topic}: expected sensor_msgs/Image or CompressedImage, got {msgtype}")
        for index, timestamp, msg in self.iter_messages(topic):
            if keep is not None and index not in keep:
                continue
            where = f"{self.name}: {topic} frame {index}"
            with message_layout(where):
                if msgtype == IMAGE:
                    data, width, height = encode_raw_image(msg, where)
                    fmt: Literal["png", "jpeg"] = "png"
                else:
                    fmt, data, width, height = compressed_image(msg, where)
                stamp = header_stamp_ns(msg)
            yield ColourFrame(index=index, timestamp_ns=timestamp, stamp_ns=stamp, format=fmt, data=data,
                              width=width, height=height)

    def iter_depth_frames(self, topic: str, keep: set[int] | None = None) -> Iterator[DepthFrame]:
        """Decoded depth frames of ``topic`` (only indices in ``keep``, when given), in recording order."""
        compressed = self.topics.get(topic) == COMPRESSED_IMAGE and topic.endswith(COMPRESSED_DEPTH_SUFFIX)
        if self.topics.get(topic) != IMAGE and not compressed:
            raise BagError(f"{self.name}: {topic}: expected sensor_msgs/Image depth, got {self.topics.get(topic)}")
        for index, _, msg in self.iter_messages(topic):
            if keep is not None and index not in keep:
                continue
            where = f"{self.name}: {topic} frame {index}"
            with message_layout(where):
                encoding, pixels = (decode_compressed_depth if compressed else decode_depth_image)(msg, where)
                stamp = header_stamp_ns(msg)
            yield DepthFrame(index=index, stamp_ns=stamp, encoding=encoding, pixels=pixels)

    def device_info(self, color_topic: str) -> dict[str, str]:
        """The producer's ``device_name`` / ``device_serial`` of a ``.db3`` recording's colour device
        (its ``/device_<d>/info`` string); empty for other recordings, or when not recorded."""
        device = color_topic.split("/")[1] if color_topic.startswith("/device_") else None
        topic = f"/{device}/info"
        if not self.is_db3 or device is None or self.topics.get(topic) != STRING:
            return {}
        records: dict[str, str] = {}
        for index, _, msg in self.iter_messages(topic):
            with message_layout(f"{self.name}: {topic} message {index}"):
                records.update(device_records(str(msg.data), f"{self.name}: {topic} message {index}"))
        return records

    def joint_states(self, topic: str) -> list[JointStateRecord]:
        """Every ``sensor_msgs/JointState`` on ``topic``, as joint1..joint7 positions.

        Joints are matched by name (see ``joint_order``); a message without names must carry
        exactly 7 positions, taken as joint1..joint7.
        """
        topics = self.topics
        if topic not in topics:
            raise BagError(f"{self.name}: joint_states.topic {topic}: no such topic (JointState topics: "
                           f"{', '.join(self.topics_of([JOINT_STATE])) or 'none'})")
        if topics[topic] != JOINT_STATE:
            raise BagError(f"{self.name}: joint_states.topic {topic}: has type {topics[topic]}, "
                           f"expected sensor_msgs/JointState")
        records = []
        for index, timestamp, msg in self.iter_messages(topic):
            where = f"{self.name}: {topic} message {index}"
            with message_layout(where):
                position = np.asarray(msg.position, dtype=np.float64).reshape(-1)
                names = [str(n) for n in msg.name]
                stamp = header_stamp_ns(msg)
            if names:
                if len(names) != len(position):
                    raise BagError(f"{where}: position: {len(position)} values for {len(names)} names")
                order = joint_order(names, where)
            elif len(position) == len(JOINT_NAMES):
                order = list(range(len(JOINT_NAMES)))
            else:
                raise BagError(f"{where}: name: empty, and position has {len(position)} values, not 7")
            records.append(JointStateRecord(index=index, timestamp_ns=timestamp, stamp_ns=stamp,
                                            position=tuple(float(position[i]) for i in order)))
        return records


_RS_DEPTH_UNITS_BYTES = 4
def _deserialize_ros1(store: Any, raw: bytes | memoryview, msgtype: str) -> Any:
    """ROS 1 deserialisation that also reads librealsense's (RealSense Viewer) images.

    librealsense writes ``sensor_msgs/Image`` with the standard definition but, when its
    header's ``frame_id`` (librealsense's "version" field) is ``"1"``, appends a float32
    ``depth_units`` after ``data``. Such a message is 4 bytes longer than its definition.
    """
    from rosbags.serde import SerdeError  # rosbags (heavy): imported when a bag is read

    try:
        return store.deserialize_ros1(raw, msgtype)
    except SerdeError:
        if msgtype != IMAGE or len(raw) <= _RS_DEPTH_UNITS_BYTES:
            raise
        try:
            message = store.deserialize_ros1(memoryview(raw)[:-_RS_DEPTH_UNITS_BYTES], msgtype)
        except SerdeError:
            message = None
        if message is None or getattr(message.header, "frame_id", None) != "1":
            raise
        return message


__all__ = ["RosbagSource", "is_ros2_bag"]
