"""Where a RealSense recording keeps its streams: the colour, camera-info and depth topics.

Supported layouts (see ``lapp_data.rosbag``): the RealSense Viewer's ROS 1 bags
(``/device_<d>/sensor_<s>/<Stream>_<i>/image/data``, each stream's ``info/camera_info``, the
depth sensor's ``option/Depth Units/value`` and each stream's extrinsic ``<stream>/tf/<group>``)
the same layout in librealsense's ROS 2 ``.db3`` recordings (``.../image/data/compressed`` colour,
``.../image/data/compressedDepth`` depth, ``std_msgs/String`` options and extrinsics:
``lapp_data.rosbag.librealsense``) and realsense-ros's ROS 1 and ROS 2 bags (``<ns>/color/image_raw``,
``<ns>/color/camera_info``, ``<ns>/aligned_depth_to_color/image_raw``). Each function takes an open ``RosbagSource``
(``lapp_data.rosbag.reader``, which calls them from its methods of the same names).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from lapp_data.depth_alignment import RigidTransform
from lapp_data.rosbag.codecs import (
    CAMERA_INFO,
    COMPRESSED_DEPTH_SUFFIX,
    COMPRESSED_IMAGE,
    FLOAT32,
    IMAGE,
    IMAGE_TYPES,
    TRANSFORM,
)
from lapp_data.rosbag.errors import BagError, message_layout
from lapp_data.rosbag.librealsense import (
    STRING,
    TF_MESSAGE,
    TF_STATIC,
    option_value,
    string_extrinsic,
    tf_static_extrinsic,
)

ALIGNED_DEPTH = "aligned_depth_to_color"
"""realsense-ros's depth resampled into the colour camera: ``<namespace>/aligned_depth_to_color/image_raw``."""
VIEWER_DEPTH_UNITS_OPTION = "Depth Units"
"""The depth sensor option librealsense records as ``/device_<d>/sensor_<s>/option/Depth Units/value``."""
DB3_DEPTH_UNITS_OPTION = "Depth_Units"
"""Its name in librealsense's ROS 2 recordings (``.../option/Depth_Units/value``, a ``std_msgs/String``)."""
_VIEWER_STREAM = re.compile(r"^/device_(?P<device>\d+)/sensor_(?P<sensor>\d+)/(?P<stream>[A-Za-z]+)_\d+/image/data"
                            r"(/compressed|/compressedDepth)?$")

_NOT_COLOUR = re.compile(r"depth|infra|(^|[/_])ir($|[/_\d])|confidence|fisheye|disparity", re.IGNORECASE)
"""Image topics that are not the colour stream (RealSense depth, infrared, fisheye...)."""
_COLOUR = re.compile(r"colou?r|rgb", re.IGNORECASE)
_TF_QUATERNION_TOLERANCE = 1e-3
"""librealsense stores extrinsic rotations as float32 quaternions; anything this far from unit norm is corrupt."""


class Bag(Protocol):
    """What layout detection reads of an open bag (``lapp_data.rosbag.reader.RosbagSource``)."""

    name: str

    @property
    def topics(self) -> dict[str, str | None]: ...

    def topics_of(self, msgtypes: Sequence[str]) -> list[str]: ...

    def message_count(self, topic: str) -> int: ...

    def iter_messages(self, topic: str) -> Iterator[tuple[int, int, Any]]: ...


@dataclass(frozen=True)
class DepthStream:
    """Where a recording's depth is: realsense-ros's aligned depth, or the Viewer's depth sensor."""

    layout: Literal["aligned_depth_to_color", "viewer"]
    topic: str
    camera_info_topic: str


def detect_color_topic(bag: Bag, override: str | None = None) -> str:
    """The colour image topic: ``override`` if given (checked), else auto-detected.

    Image/CompressedImage topics named like depth, infrared or fisheye streams are never
    picked; among the rest, those named ``color``/``colour``/``rgb`` win, and a raw
    ``Image`` topic wins over a ``CompressedImage`` one of the same stream.
    """
    topics = bag.topics
    image_topics = bag.topics_of(IMAGE_TYPES)
    if override is not None:
        if override not in topics:
            raise BagError(f"{bag.name}: --color-topic {override}: no such topic (image topics: "
                           f"{', '.join(image_topics) or 'none'})")
        if topics[override] not in IMAGE_TYPES:
            raise BagError(f"{bag.name}: --color-topic {override}: has type {topics[override]}, "
                           f"expected sensor_msgs/Image or sensor_msgs/CompressedImage")
        return override
    candidates = [t for t in image_topics if not _NOT_COLOUR.search(t) and bag.message_count(t) > 0]
    named = [t for t in candidates if _COLOUR.search(t)]
    pool = named or candidates
    if len(pool) > 1:
        raw = [t for t in pool if topics[t] == IMAGE]
        if len(raw) == 1 and all(t.startswith(raw[0]) for t in pool):
            pool = raw  # /camera/color/image_raw beats /camera/color/image_raw/compressed
    if not pool:
        found = f"image topics: {', '.join(image_topics)}" if image_topics else "no image topics at all"
        raise BagError(f"{bag.name}: no colour stream: no non-empty sensor_msgs/Image or CompressedImage "
                       f"colour topic ({found}); use --color-topic to choose one")
    if len(pool) > 1:
        raise BagError(f"{bag.name}: several colour image topics ({', '.join(pool)}); "
                       f"choose one with --color-topic")
    return pool[0]


def detect_camera_info_topic(bag: Bag, color_topic: str, override: str | None = None) -> str:
    """The ``CameraInfo`` topic of ``color_topic``: the nearest ``camera_info`` or
    ``info/camera_info`` up its path (RealSense Viewer and realsense-ros layouts)."""
    topics = bag.topics
    if override is not None:
        if topics.get(override) != CAMERA_INFO:
            raise BagError(f"{bag.name}: --camera-info-topic {override}: "
                           f"{'no such topic' if override not in topics else 'has type ' + str(topics[override])}"
                           f" (CameraInfo topics: {', '.join(bag.topics_of([CAMERA_INFO])) or 'none'})")
        return override
    parts = [p for p in color_topic.split("/") if p]
    looked = []
    for k in range(len(parts), 0, -1):
        prefix = "/" + "/".join(parts[:k])
        for candidate in (f"{prefix}/camera_info", f"{prefix}/info/camera_info"):
            looked.append(candidate)
            if topics.get(candidate) == CAMERA_INFO:
                return candidate
    raise BagError(f"{bag.name}: no sensor_msgs/CameraInfo for colour topic {color_topic} (looked for "
                   f"{', '.join(looked)}; CameraInfo topics in the bag: "
                   f"{', '.join(bag.topics_of([CAMERA_INFO])) or 'none'}); use --camera-info-topic")


def detect_depth_stream(bag: Bag, color_topic: str) -> DepthStream | None:
    """The depth stream that goes with ``color_topic``, or None when the bag has none.

    realsense-ros: ``<ns>/aligned_depth_to_color/image_raw`` where the colour topic is
    ``<ns>/color/...``. RealSense Viewer: the one ``/device_<d>/sensor_<s>/Depth_<i>/image/data``
    of the colour stream's device. A topic with no messages is no stream.
    """
    topics = bag.topics

    def present(topic: str) -> bool:
        compressed_depth = topics.get(topic) == COMPRESSED_IMAGE and topic.endswith(COMPRESSED_DEPTH_SUFFIX)
        return (topics.get(topic) == IMAGE or compressed_depth) and bag.message_count(topic) > 0

    parts = color_topic.split("/")
    if "color" in parts:
        namespace = "/".join(parts[: len(parts) - 1 - parts[::-1].index("color")])
        topic = f"{namespace}/{ALIGNED_DEPTH}/image_raw"
        if present(topic):
            return DepthStream("aligned_depth_to_color", topic, detect_camera_info_topic(bag, topic))
    viewer = _VIEWER_STREAM.match(color_topic)
    if viewer:
        depth = [t for t in topics if present(t) and (m := _VIEWER_STREAM.match(t))
                 and m["device"] == viewer["device"] and m["stream"] == "Depth"]
        if len(depth) > 1:
            raise BagError(f"{bag.name}: several depth streams for {color_topic} ({', '.join(sorted(depth))})")
        if depth:
            return DepthStream("viewer", depth[0], detect_camera_info_topic(bag, depth[0]))
    return None


def viewer_depth_units(bag: Bag, depth_topic: str) -> float:
    """Metres per depth unit of a Viewer depth stream: its sensor's ``Depth Units`` option."""
    sensor = depth_topic.split("/")[:3]
    topic = "/".join([*sensor, "option", VIEWER_DEPTH_UNITS_OPTION, "value"])
    text_topic = "/".join([*sensor, "option", DB3_DEPTH_UNITS_OPTION, "value"])  # .db3: a std_msgs/String
    if bag.topics.get(topic) != FLOAT32 and (bag.topics.get(text_topic) == STRING or bag.name.endswith(".db3")):
        topic, msgtype = text_topic, STRING
    else:
        msgtype = FLOAT32
    if bag.topics.get(topic) != msgtype:
        found = "no such topic" if topic not in bag.topics else f"has type {bag.topics[topic]}"
        raise BagError(f"{bag.name}: {topic}: depth units: missing ({found}); the depth sensor's "
                       f"'{VIEWER_DEPTH_UNITS_OPTION}' option ({msgtype.replace('/msg/', '/')}) scales {depth_topic}")
    if msgtype == STRING:
        values = {option_value(msg.data, f"{bag.name}: {topic} message {index}")
                  for index, _, msg in bag.iter_messages(topic)}
    else:
        values = {float(msg.data) for _, _, msg in bag.iter_messages(topic)}
    if len(values) > 1 and any(math.isnan(v) for v in values):
        values = {math.nan}  # NaN != NaN: several NaN values are one bad value, said as such below
    if len(values) != 1:
        raise BagError(f"{bag.name}: {topic}: depth units: expected one value, got "
                       f"{sorted(values) if values else 'no message'}")
    (units,) = values
    if not (math.isfinite(units) and units > 0):
        raise BagError(f"{bag.name}: {topic}: depth units: must be positive metres per unit, got {units}")
    return units


def viewer_extrinsic(bag: Bag, from_topic: str, to_topic: str) -> RigidTransform:
    """``p_to = R p_from + t`` between two Viewer streams (their ``image/data`` topics).

    librealsense records each stream's extrinsic from its group's reference stream
    (``<stream>/tf/<group>``); the two must share a group, and are composed.
    """
    (group_a, ref_to_from), (group_b, ref_to_to) = _viewer_tf(bag, from_topic), _viewer_tf(bag, to_topic)
    if group_a != group_b:
        raise BagError(f"{bag.name}: {from_topic} and {to_topic}: extrinsics are in different groups "
                       f"(tf/{group_a} and tf/{group_b}); cannot relate the two streams")
    inverse = np.linalg.inv(ref_to_from)
    composed = ref_to_to @ inverse
    return RigidTransform(rotation=composed[:3, :3], translation=composed[:3, 3])


def _viewer_tf(bag: Bag, image_topic: str) -> tuple[str, np.ndarray]:
    stream = image_topic.rsplit("/image/data", 1)[0]
    pattern = re.compile(re.escape(stream) + r"/tf/\d+")
    found = [t for t, mt in bag.topics.items() if mt == TRANSFORM and pattern.fullmatch(t)]
    if not found:
        text = re.compile(re.escape(stream) + r"/tf/ref_\d+")  # librealsense's ROS 2 writer: a std_msgs/String
        strings = [t for t, mt in bag.topics.items() if mt == STRING and text.fullmatch(t)]
        if len(strings) == 1:
            return _string_tf(bag, strings[0])
        if not strings and bag.topics.get(TF_STATIC) == TF_MESSAGE:
            return _tf_static(bag, image_topic)
        found = strings
    if len(found) != 1:
        raise BagError(f"{bag.name}: {stream}/tf/<group>: extrinsic: expected one geometry_msgs/Transform "
                       f"topic, found {', '.join(found) if found else 'none'}")
    (topic,) = found
    for index, _, msg in bag.iter_messages(topic):
        where = f"{bag.name}: {topic} message {index}"
        with message_layout(where):
            q = [float(msg.rotation.x), float(msg.rotation.y), float(msg.rotation.z), float(msg.rotation.w)]
            t = [float(msg.translation.x), float(msg.translation.y), float(msg.translation.z)]
        norm = math.sqrt(sum(c * c for c in q))
        if not all(math.isfinite(v) for v in q + t) or abs(norm - 1.0) > _TF_QUATERNION_TOLERANCE:
            raise BagError(f"{where}: rotation/translation: not a rigid transform: rotation {q} "
                           f"(norm {norm:.6g}), translation {t}")
        from scipy.spatial.transform import Rotation  # heavy: imported when a Viewer extrinsic is read

        matrix = np.eye(4)
        matrix[:3, :3] = Rotation.from_quat(np.asarray(q) / norm).as_matrix()
        matrix[:3, 3] = t
        return topic.rsplit("/", 1)[1], matrix
    raise BagError(f"{bag.name}: {topic}: extrinsic: no message")


def _string_tf(bag: Bag, topic: str) -> tuple[str, np.ndarray]:
    for index, _, msg in bag.iter_messages(topic):
        where = f"{bag.name}: {topic} message {index}"
        with message_layout(where):
            text = str(msg.data)
        return topic.rsplit("/", 1)[1], string_extrinsic(text, where)
    raise BagError(f"{bag.name}: {topic}: extrinsic: no message")


def _tf_static(bag: Bag, image_topic: str) -> tuple[str, np.ndarray]:
    """A stream's extrinsic from ``/tf_static``: the transform whose child is its images' frame."""
    frame_id = None
    for index, _, msg in bag.iter_messages(image_topic):
        with message_layout(f"{bag.name}: {image_topic} message {index}"):
            frame_id = str(msg.header.frame_id)
        break
    if frame_id is None:
        raise BagError(f"{bag.name}: {image_topic}: no message, so no frame id to find its extrinsic by")
    messages = [(index, msg) for index, _, msg in bag.iter_messages(TF_STATIC)]
    where = f"{bag.name}: {TF_STATIC}"
    with message_layout(where):
        return tf_static_extrinsic(messages, frame_id, where)


__all__ = ["ALIGNED_DEPTH", "DB3_DEPTH_UNITS_OPTION", "VIEWER_DEPTH_UNITS_OPTION", "Bag", "DepthStream",
           "detect_camera_info_topic", "detect_color_topic", "detect_depth_stream", "viewer_depth_units",
           "viewer_extrinsic"]
