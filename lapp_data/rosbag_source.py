"""Colour and depth frames, camera intrinsics and joint states from ROS 1 and ROS 2 bags, via ``rosbags``.

Real episodes are RealSense recordings. Supported layouts:

- ROS 1 ``.bag`` as the RealSense Viewer records it: ``/device_0/sensor_1/Color_0/image/data``
  (``sensor_msgs/Image``) with ``/device_0/sensor_1/Color_0/info/camera_info``; depth, if
  recorded, is the depth sensor's own stream ``/device_0/sensor_0/Depth_0/image/data``
  (``mono16``, librealsense's name for Z16) with its ``info/camera_info``, the sensor's
  ``option/Depth Units/value`` (``std_msgs/Float32``, metres per unit) and each stream's
  extrinsic ``<stream>/tf/<group>`` (``geometry_msgs/Transform``: from the group's reference
  stream to this stream, as librealsense's ``ros_writer`` writes it);
- ROS 1 ``.bag`` as realsense-ros records it: ``/camera/color/image_raw`` (or
  ``.../image_raw/compressed``) with ``/camera/color/camera_info``; depth, if recorded, is
  ``/camera/aligned_depth_to_color/image_raw`` (already in the colour camera) with its
  ``camera_info``;
- ROS 2 bag folders (``metadata.yaml`` plus sqlite3 or MCAP storage) with ``sensor_msgs/Image``
  or ``sensor_msgs/CompressedImage``, ``sensor_msgs/CameraInfo`` and ``sensor_msgs/JointState``;
  realsense-ros 4 puts its topics under the node's namespace (``/camera/camera/...``).

Message types are taken from the definitions stored in the bag (ROS 1 always has them; ROS 2
bags that lack them fall back to the ROS 2 Humble definitions, which are the same for these
four messages). Only the topics that are read are deserialised, so an unrelated topic of an
unknown or vendor type (RealSense's ``realsense_msgs``) never stops the ingest.

Every failure is a ``BagError`` whose message starts with the bag's file name and names the
topic, message and field, e.g. ``scene_03.bag: /camera/color/image_raw frame 4: encoding:
unsupported 'yuv422'``. A truncated or corrupt bag raises it too, never a bare rosbags or
struct error.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lapp_data.depth_alignment import ENCODINGS as DEPTH_ENCODINGS
from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.episode.schema import IMAGE_MAGIC, JOINT_NAMES
from lapp_data.specs import SpecError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT32 = "std_msgs/msg/Float32"
TRANSFORM = "geometry_msgs/msg/Transform"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)

RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
DEPTH_DTYPES = {"16UC1": np.dtype("<u2"), "mono16": np.dtype("<u2"), "32FC1": np.dtype("<f4")}
assert tuple(DEPTH_DTYPES) == DEPTH_ENCODINGS

ALIGNED_DEPTH = "aligned_depth_to_color"
"""realsense-ros's depth resampled into the colour camera: ``<namespace>/aligned_depth_to_color/image_raw``."""
VIEWER_DEPTH_UNITS_OPTION = "Depth Units"
"""The depth sensor option librealsense records as ``/device_<d>/sensor_<s>/option/Depth Units/value``."""
_VIEWER_STREAM = re.compile(r"^/device_(?P<device>\d+)/sensor_(?P<sensor>\d+)/(?P<stream>[A-Za-z]+)_\d+/image/data$")

_NOT_COLOUR = re.compile(r"depth|infra|(^|[/_])ir($|[/_\d])|confidence|fisheye|disparity", re.IGNORECASE)
"""Image topics that are not the colour stream (RealSense depth, infrared, fisheye...)."""
_COLOUR = re.compile(r"colou?r|rgb", re.IGNORECASE)


class BagError(SpecError):
    """A bag cannot be read, or lacks what an episode needs; the message names the file and field."""


@dataclass(frozen=True)
class ColourFrame:
    index: int
    """0-based index among the colour topic's messages, in recording order."""
    timestamp_ns: int
    """The bag's log (receive) time."""
    stamp_ns: int
    """The message's ``header.stamp``: when the camera took it (what depth and joints are matched on)."""
    format: Literal["png", "jpeg"]
    data: bytes
    """Encoded image: raw ``Image`` messages encoded to PNG, ``CompressedImage`` passed through."""
    width: int
    height: int


@dataclass(frozen=True)
class DepthFrame:
    index: int
    """0-based index among the depth topic's messages, in recording order."""
    stamp_ns: int
    """The message's ``header.stamp``."""
    encoding: str
    """One of ``depth_alignment.ENCODINGS``."""
    pixels: np.ndarray
    """H x W, uint16 (``16UC1``, ``mono16``) or float32 (``32FC1``), native byte order."""


@dataclass(frozen=True)
class DepthStream:
    """Where a recording's depth is: realsense-ros's aligned depth, or the Viewer's depth sensor."""

    layout: Literal["aligned_depth_to_color", "viewer"]
    topic: str
    camera_info_topic: str


@dataclass(frozen=True)
class JointStateRecord:
    index: int
    """0-based index among the joint-state topic's messages."""
    timestamp_ns: int
    stamp_ns: int
    """The message's ``header.stamp`` (what the capture configuration of an image is matched on)."""
    position: tuple[float, ...]
    """joint1..joint7, reordered by name (values not yet checked for finiteness)."""


def is_ros2_bag(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / "metadata.yaml").is_file()


def joint_order(names: Sequence[str], where: str) -> list[int]:
    """Column of joint1..joint7 in ``names``: the exact name, else a unique ``<prefix>_joint<i>``
    or ``<prefix>/joint<i>`` (e.g. ``xarm7_joint3``). Other names (gripper joints) are ignored."""
    names = [str(n).strip() for n in names]
    order, missing = [], []
    for joint in JOINT_NAMES:
        if joint in names:
            if names.count(joint) > 1:
                raise BagError(f"{where}: name: joint {joint!r} appears {names.count(joint)} times")
            order.append(names.index(joint))
            continue
        pattern = re.compile(rf"(^|[_/]){joint}$")
        matches = [i for i, n in enumerate(names) if pattern.search(n)]
        if len(matches) == 1:
            order.append(matches[0])
        elif matches:
            raise BagError(f"{where}: name: {joint} is ambiguous ({', '.join(names[i] for i in matches)})")
        else:
            missing.append(joint)
    if missing:
        raise BagError(f"{where}: name: missing joint(s) {', '.join(missing)} (got names {names})")
    return order


# --- image encoding ---------------------------------------------------------------------------

def encode_raw_image(msg: Any, where: str) -> tuple[bytes, int, int]:
    """PNG bytes, width and height of a ``sensor_msgs/Image`` (``step`` padding dropped).

    Colour encodings become an RGB PNG (alpha dropped: a camera's alpha is constant),
    ``mono8`` a greyscale PNG.
    """
    from PIL import Image

    encoding = str(msg.encoding).strip().lower()
    if encoding not in RAW_ENCODINGS:
        raise BagError(f"{where}: encoding: unsupported {msg.encoding!r}; expected one of {', '.join(RAW_ENCODINGS)}")
    channels = RAW_ENCODINGS[encoding]
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    if width <= 0 or height <= 0:
        raise BagError(f"{where}: width/height: expected a non-empty image, got {width}x{height}")
    row = width * channels
    if step < row:
        raise BagError(f"{where}: step: {step} bytes per row is less than width x channels = {row}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size != step * height:
        raise BagError(f"{where}: data: expected step x height = {step * height} bytes, got {data.size}")
    pixels = data.reshape(height, step)[:, :row].reshape(height, width, channels)
    if encoding == "mono8":
        image = Image.fromarray(np.ascontiguousarray(pixels[:, :, 0]))
    else:
        rgb = pixels[:, :, [2, 1, 0]] if encoding.startswith("bgr") else pixels[:, :, :3]
        image = Image.fromarray(np.ascontiguousarray(rgb))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return buffer.getvalue(), width, height


def decode_depth_image(msg: Any, where: str) -> tuple[str, np.ndarray]:
    """Encoding and H x W pixels of a depth ``sensor_msgs/Image`` (``step`` padding dropped,
    big-endian data swapped to native order)."""
    encoding = str(msg.encoding).strip()
    if encoding not in DEPTH_DTYPES:
        raise BagError(f"{where}: encoding: unsupported depth encoding {msg.encoding!r}; expected one of "
                       f"{', '.join(DEPTH_DTYPES)}")
    dtype = DEPTH_DTYPES[encoding].newbyteorder(">" if int(msg.is_bigendian) else "<")
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    if width <= 0 or height <= 0:
        raise BagError(f"{where}: width/height: expected a non-empty image, got {width}x{height}")
    row = width * dtype.itemsize
    if step < row:
        raise BagError(f"{where}: step: {step} bytes per row is less than width x {dtype.itemsize} bytes = {row}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size != step * height:
        raise BagError(f"{where}: data: expected step x height = {step * height} bytes, got {data.size}")
    rows = np.ascontiguousarray(data.reshape(height, step)[:, :row])
    pixels = rows.view(dtype).reshape(height, width)
    return encoding, pixels.astype(DEPTH_DTYPES[encoding].newbyteorder("="))


def header_stamp_ns(msg: Any) -> int:
    """``header.stamp`` in nanoseconds (ROS 1 and ROS 2 alike: ``sec`` and ``nanosec``)."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def compressed_image(msg: Any, where: str) -> tuple[Literal["png", "jpeg"], bytes, int, int]:
    """Format, bytes, width and height of a ``sensor_msgs/CompressedImage`` (JPEG or PNG, by magic bytes)."""
    from PIL import Image, UnidentifiedImageError

    data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
    fmt = next((name for name, magic in IMAGE_MAGIC.items() if data.startswith(magic)), None)
    if fmt is None:
        raise BagError(f"{where}: data: not a PNG or JPEG image (format field {msg.format!r}, "
                       f"first bytes {data[:8]!r})")
    try:
        with Image.open(io.BytesIO(data)) as image:  # reads the header only
            width, height = image.size
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise BagError(f"{where}: data: corrupt {fmt} image ({exc})") from exc
    return fmt, data, int(width), int(height)


# --- the reader -------------------------------------------------------------------------------

class RosbagSource:
    """One ROS 1 bag (``NAME.bag``) or ROS 2 bag folder, opened for reading (a context manager)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.name = self.path.name
        self.is_ros2 = self.path.is_dir()
        self._reader: Any = None
        self._stores: dict[tuple[str, str], Any] = {}

    # opening

    def __enter__(self) -> RosbagSource:
        self.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def open(self) -> None:
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2

        if self.is_ros2 and not is_ros2_bag(self.path):
            raise BagError(f"{self.name}: not a ROS 2 bag folder (no metadata.yaml)")
        if not self.is_ros2 and self.path.suffix != ".bag":
            raise BagError(f"{self.name}: not a ROS 1 bag (expected a .bag file)")
        try:
            reader = (Reader2 if self.is_ros2 else Reader1)(self.path)
            reader.open()
        except Exception as exc:  # ReaderError, struct/EOF errors, YAML errors, sqlite errors...
            raise BagError(f"{self.name}: cannot open bag: truncated or corrupt? ({_describe(exc)})") from exc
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

    def _topics_of(self, msgtypes: Sequence[str]) -> list[str]:
        return sorted(t for t, mt in self.topics.items() if mt in msgtypes)

    def detect_color_topic(self, override: str | None = None) -> str:
        """The colour image topic: ``override`` if given (checked), else auto-detected.

        Image/CompressedImage topics named like depth, infrared or fisheye streams are never
        picked; among the rest, those named ``color``/``colour``/``rgb`` win, and a raw
        ``Image`` topic wins over a ``CompressedImage`` one of the same stream.
        """
        topics = self.topics
        image_topics = self._topics_of(IMAGE_TYPES)
        if override is not None:
            if override not in topics:
                raise BagError(f"{self.name}: --color-topic {override}: no such topic (image topics: "
                               f"{', '.join(image_topics) or 'none'})")
            if topics[override] not in IMAGE_TYPES:
                raise BagError(f"{self.name}: --color-topic {override}: has type {topics[override]}, "
                               f"expected sensor_msgs/Image or sensor_msgs/CompressedImage")
            return override
        candidates = [t for t in image_topics if not _NOT_COLOUR.search(t) and self.message_count(t) > 0]
        named = [t for t in candidates if _COLOUR.search(t)]
        pool = named or candidates
        if len(pool) > 1:
            raw = [t for t in pool if topics[t] == IMAGE]
            if len(raw) == 1 and all(t.startswith(raw[0]) for t in pool):
                pool = raw  # /camera/color/image_raw beats /camera/color/image_raw/compressed
        if not pool:
            found = f"image topics: {', '.join(image_topics)}" if image_topics else "no image topics at all"
            raise BagError(f"{self.name}: no colour stream: no non-empty sensor_msgs/Image or CompressedImage "
                           f"colour topic ({found}); use --color-topic to choose one")
        if len(pool) > 1:
            raise BagError(f"{self.name}: several colour image topics ({', '.join(pool)}); "
                           f"choose one with --color-topic")
        return pool[0]

    def detect_camera_info_topic(self, color_topic: str, override: str | None = None) -> str:
        """The ``CameraInfo`` topic of ``color_topic``: the nearest ``camera_info`` or
        ``info/camera_info`` up its path (RealSense Viewer and realsense-ros layouts)."""
        topics = self.topics
        if override is not None:
            if topics.get(override) != CAMERA_INFO:
                raise BagError(f"{self.name}: --camera-info-topic {override}: "
                               f"{'no such topic' if override not in topics else 'has type ' + str(topics[override])}"
                               f" (CameraInfo topics: {', '.join(self._topics_of([CAMERA_INFO])) or 'none'})")
            return override
        parts = [p for p in color_topic.split("/") if p]
        looked = []
        for k in range(len(parts), 0, -1):
            prefix = "/" + "/".join(parts[:k])
            for candidate in (f"{prefix}/camera_info", f"{prefix}/info/camera_info"):
                looked.append(candidate)
                if topics.get(candidate) == CAMERA_INFO:
                    return candidate
        raise BagError(f"{self.name}: no sensor_msgs/CameraInfo for colour topic {color_topic} (looked for "
                       f"{', '.join(looked)}; CameraInfo topics in the bag: "
                       f"{', '.join(self._topics_of([CAMERA_INFO])) or 'none'}); use --camera-info-topic")

    def detect_depth_stream(self, color_topic: str) -> DepthStream | None:
        """The depth stream that goes with ``color_topic``, or None when the bag has none.

        realsense-ros: ``<ns>/aligned_depth_to_color/image_raw`` where the colour topic is
        ``<ns>/color/...``. RealSense Viewer: the one ``/device_<d>/sensor_<s>/Depth_<i>/image/data``
        of the colour stream's device. A topic with no messages is no stream.
        """
        topics = self.topics

        def present(topic: str) -> bool:
            return topics.get(topic) == IMAGE and self.message_count(topic) > 0

        parts = color_topic.split("/")
        if "color" in parts:
            namespace = "/".join(parts[: len(parts) - 1 - parts[::-1].index("color")])
            topic = f"{namespace}/{ALIGNED_DEPTH}/image_raw"
            if present(topic):
                return DepthStream("aligned_depth_to_color", topic, self.detect_camera_info_topic(topic))
        viewer = _VIEWER_STREAM.match(color_topic)
        if viewer:
            depth = [t for t in topics if present(t) and (m := _VIEWER_STREAM.match(t))
                     and m["device"] == viewer["device"] and m["stream"] == "Depth"]
            if len(depth) > 1:
                raise BagError(f"{self.name}: several depth streams for {color_topic} ({', '.join(sorted(depth))})")
            if depth:
                return DepthStream("viewer", depth[0], self.detect_camera_info_topic(depth[0]))
        return None

    def viewer_depth_units(self, depth_topic: str) -> float:
        """Metres per depth unit of a Viewer depth stream: its sensor's ``Depth Units`` option."""
        sensor = depth_topic.split("/")[:3]
        topic = "/".join([*sensor, "option", VIEWER_DEPTH_UNITS_OPTION, "value"])
        if self.topics.get(topic) != FLOAT32:
            found = "no such topic" if topic not in self.topics else f"has type {self.topics[topic]}"
            raise BagError(f"{self.name}: {topic}: depth units: missing ({found}); the depth sensor's "
                           f"'{VIEWER_DEPTH_UNITS_OPTION}' option (std_msgs/Float32) scales {depth_topic}")
        values = {float(msg.data) for _, _, msg in self.iter_messages(topic)}
        if len(values) != 1:
            raise BagError(f"{self.name}: {topic}: depth units: expected one value, got "
                           f"{sorted(values) if values else 'no message'}")
        (units,) = values
        if not (math.isfinite(units) and units > 0):
            raise BagError(f"{self.name}: {topic}: depth units: must be positive metres per unit, got {units}")
        return units

    def viewer_extrinsic(self, from_topic: str, to_topic: str) -> RigidTransform:
        """``p_to = R p_from + t`` between two Viewer streams (their ``image/data`` topics).

        librealsense records each stream's extrinsic from its group's reference stream
        (``<stream>/tf/<group>``); the two must share a group, and are composed.
        """
        (group_a, ref_to_from), (group_b, ref_to_to) = self._viewer_tf(from_topic), self._viewer_tf(to_topic)
        if group_a != group_b:
            raise BagError(f"{self.name}: {from_topic} and {to_topic}: extrinsics are in different groups "
                           f"(tf/{group_a} and tf/{group_b}); cannot relate the two streams")
        inverse = np.linalg.inv(ref_to_from)
        composed = ref_to_to @ inverse
        return RigidTransform(rotation=composed[:3, :3], translation=composed[:3, 3])

    def _viewer_tf(self, image_topic: str) -> tuple[str, np.ndarray]:
        stream = image_topic.rsplit("/image/data", 1)[0]
        pattern = re.compile(re.escape(stream) + r"/tf/\d+")
        found = [t for t, mt in self.topics.items() if mt == TRANSFORM and pattern.fullmatch(t)]
        if len(found) != 1:
            raise BagError(f"{self.name}: {stream}/tf/<group>: extrinsic: expected one geometry_msgs/Transform "
                           f"topic, found {', '.join(found) if found else 'none'}")
        (topic,) = found
        for index, _, msg in self.iter_messages(topic):
            where = f"{self.name}: {topic} message {index}"
            with _layout(where):
                q = [float(msg.rotation.x), float(msg.rotation.y), float(msg.rotation.z), float(msg.rotation.w)]
                t = [float(msg.translation.x), float(msg.translation.y), float(msg.translation.z)]
            norm = math.sqrt(sum(c * c for c in q))
            if not all(math.isfinite(v) for v in q + t) or abs(norm - 1.0) > _TF_QUATERNION_TOLERANCE:
                raise BagError(f"{where}: rotation/translation: not a rigid transform: rotation {q} "
                               f"(norm {norm:.6g}), translation {t}")
            from scipy.spatial.transform import Rotation

            matrix = np.eye(4)
            matrix[:3, :3] = Rotation.from_quat(np.asarray(q) / norm).as_matrix()
            matrix[:3, 3] = t
            return topic.rsplit("/", 1)[1], matrix
        raise BagError(f"{self.name}: {topic}: extrinsic: no message")

    # messages

    def _store(self, connection: Any) -> Any:
        """A typestore holding ``connection``'s message type, from the bag's own definition."""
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
                           f"({_describe(exc)})") from exc

    def header_stamps(self, topic: str) -> list[int]:
        """``header.stamp`` (ns) of every message on ``topic``, in recording order."""
        stamps = []
        for index, _, msg in self.iter_messages(topic):
            with _layout(f"{self.name}: {topic} message {index}"):
                stamps.append(header_stamp_ns(msg))
        return stamps

    def camera_info(self, topic: str) -> PinholeIntrinsics:
        """Intrinsics from the first message on ``topic`` (K must be a zero-skew pinhole matrix)."""
        for index, _, msg in self.iter_messages(topic):
            where = f"{self.name}: {topic} message {index}"
            with _layout(where):
                return _parse_camera_info(msg, where)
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
            with _layout(where):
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
        if self.topics.get(topic) != IMAGE:
            raise BagError(f"{self.name}: {topic}: expected sensor_msgs/Image depth, got {self.topics.get(topic)}")
        for index, _, msg in self.iter_messages(topic):
            if keep is not None and index not in keep:
                continue
            where = f"{self.name}: {topic} frame {index}"
            with _layout(where):
                encoding, pixels = decode_depth_image(msg, where)
                stamp = header_stamp_ns(msg)
            yield DepthFrame(index=index, stamp_ns=stamp, encoding=encoding, pixels=pixels)

    def joint_states(self, topic: str) -> list[JointStateRecord]:
        """Every ``sensor_msgs/JointState`` on ``topic``, as joint1..joint7 positions.

        Joints are matched by name (see ``joint_order``); a message without names must carry
        exactly 7 positions, taken as joint1..joint7.
        """
        topics = self.topics
        if topic not in topics:
            raise BagError(f"{self.name}: joint_states.topic {topic}: no such topic (JointState topics: "
                           f"{', '.join(self._topics_of([JOINT_STATE])) or 'none'})")
        if topics[topic] != JOINT_STATE:
            raise BagError(f"{self.name}: joint_states.topic {topic}: has type {topics[topic]}, "
                           f"expected sensor_msgs/JointState")
        records = []
        for index, timestamp, msg in self.iter_messages(topic):
            where = f"{self.name}: {topic} message {index}"
            with _layout(where):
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
_TF_QUATERNION_TOLERANCE = 1e-3
"""librealsense stores extrinsic rotations as float32 quaternions; anything this far from unit norm is corrupt."""


def _deserialize_ros1(store: Any, raw: bytes | memoryview, msgtype: str) -> Any:
    """ROS 1 deserialisation that also reads librealsense's (RealSense Viewer) images.

    librealsense writes ``sensor_msgs/Image`` with the standard definition but, when its
    header's ``frame_id`` (librealsense's "version" field) is ``"1"``, appends a float32
    ``depth_units`` after ``data``. Such a message is 4 bytes longer than its definition.
    """
    from rosbags.serde import SerdeError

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


def _parse_camera_info(msg: Any, where: str) -> PinholeIntrinsics:
    k = [float(v) for v in np.asarray(_field(msg, "k"), dtype=np.float64).reshape(-1)]
    d = tuple(float(v) for v in np.asarray(_field(msg, "d"), dtype=np.float64).reshape(-1))
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise BagError(f"{where}: width/height: expected a calibrated size, got {width}x{height}")
    if len(k) != 9 or not all(math.isfinite(v) for v in k):
        raise BagError(f"{where}: K: expected 9 finite values, got {k}")
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise BagError(f"{where}: K: not a zero-skew pinhole matrix: {k}")
    if not (k[0] > 0 and k[4] > 0):
        raise BagError(f"{where}: K: focal lengths must be positive (uncalibrated camera?), "
                       f"got fx={k[0]}, fy={k[4]}")
    return PinholeIntrinsics(width=width, height=height, fx=k[0], fy=k[4], cx=k[2], cy=k[5],
                             distortion_model=str(msg.distortion_model), distortion=d)


@contextmanager
def _layout(where: str) -> Iterator[None]:
    """A message whose fields are not what its type promises (a corrupt definition in the bag)."""
    try:
        yield
    except BagError:
        raise
    except (AttributeError, TypeError, ValueError, KeyError, IndexError) as exc:
        raise BagError(f"{where}: unexpected message layout: corrupt bag? ({_describe(exc)})") from exc


def _field(msg: Any, name: str) -> Any:
    """CameraInfo fields are ``K``/``D`` in ROS 1 and ``k``/``d`` in ROS 2."""
    for attr in (name, name.upper()):
        if hasattr(msg, attr):
            return getattr(msg, attr)
    raise AttributeError(f"CameraInfo has no field {name!r} (nor {name.upper()!r})")


def _describe(exc: BaseException) -> str:
    text = str(exc) or repr(exc)
    return f"{type(exc).__name__}: {text}"


__all__ = [
    "ALIGNED_DEPTH", "BagError", "COMPRESSED_IMAGE", "CAMERA_INFO", "ColourFrame", "DepthFrame", "DepthStream",
    "IMAGE", "IMAGE_TYPES", "JOINT_STATE", "JointStateRecord", "RAW_ENCODINGS", "RosbagSource", "compressed_image",
    "decode_depth_image", "encode_raw_image", "header_stamp_ns", "is_ros2_bag", "joint_order",
]
