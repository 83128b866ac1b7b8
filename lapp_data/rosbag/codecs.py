"""Decoding the messages an episode is made from: images, depth, camera info, joint states.

Every function takes one deserialised ROS message (ROS 1 and ROS 2 alike) and ``where``, the
start of any error message (``scene_03.bag: /camera/color/image_raw frame 4``); a message
that cannot be decoded raises ``BagError`` naming its field.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from lapp_data.bounds import MAX_IMAGE_SIDE
from lapp_data.depth_alignment import ENCODINGS as DEPTH_ENCODINGS
from lapp_data.depth_alignment import PinholeIntrinsics
from lapp_data.episode.schema import IMAGE_MAGIC, JOINT_NAMES
from lapp_data.image_codec import PNG_SIGNATURE, ImageCodecError, decode_depth_png, png_header
from lapp_data.rosbag.errors import BagError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT32 = "std_msgs/msg/Float32"
TRANSFORM = "geometry_msgs/msg/Transform"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
COMPRESSED_DEPTH_SUFFIX = "/compressedDepth"
"""``image_transport``'s compressed depth (what librealsense's ROS 2 writer records): a
``CompressedImage`` whose ``format`` is ``16UC1; compressedDepth png`` and whose ``data`` is a
12-byte header (``compressed_depth_image_transport``'s ``ConfigHeader``: an int32 format, two
float32 quantisation parameters, unused for 16-bit depth) and a 16-bit greyscale PNG."""
COMPRESSED_DEPTH_HEADER_BYTES = 12

RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
DEPTH_DTYPES = {"16UC1": np.dtype("<u2"), "mono16": np.dtype("<u2"), "32FC1": np.dtype("<f4")}
assert tuple(DEPTH_DTYPES) == DEPTH_ENCODINGS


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
class JointStateRecord:
    index: int
    """0-based index among the joint-state topic's messages."""
    timestamp_ns: int
    stamp_ns: int
    """The message's ``header.stamp`` (what the capture configuration of an image is matched on)."""
    position: tuple[float, ...]
    """joint1..joint7, reordered by name (values not yet checked for finiteness)."""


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


# --- images ----------------------------------------------------------------------------------

def encode_raw_image(msg: Any, where: str) -> tuple[bytes, int, int]:
    """PNG bytes, width and height of a ``sensor_msgs/Image`` (``step`` padding dropped).

    Colour encodings become an RGB PNG (alpha dropped: a camera's alpha is constant),
    ``mono8`` a greyscale PNG.
    """
    from PIL import Image  # heavy: imported when a raw image is encoded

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


def decode_compressed_depth(msg: Any, where: str) -> tuple[str, np.ndarray]:
    """Encoding (``16UC1``: the sensor's units) and H x W uint16 pixels of a ``compressedDepth`` message."""
    fmt = str(msg.format)
    encoding = fmt.split(";", 1)[0].strip()
    if encoding not in ("16UC1", "mono16") or "compressedDepth" not in fmt:
        raise BagError(f"{where}: format: unsupported compressed depth {fmt!r}; expected '16UC1; compressedDepth png'")
    data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
    payload = data[COMPRESSED_DEPTH_HEADER_BYTES:]
    if not payload.startswith(PNG_SIGNATURE):
        raise BagError(f"{where}: data: the compressedDepth payload is not a PNG (after its "
                       f"{COMPRESSED_DEPTH_HEADER_BYTES}-byte header, first bytes {payload[:8]!r}; "
                       f"{len(data)} bytes in all)")
    try:
        width, height, _, _ = png_header(payload, f"{where}: data")
        for name, side in (("width", width), ("height", height)):
            MAX_IMAGE_SIDE.check(side, f"{where}: data: PNG {name}", BagError)  # before decoding a huge image
        return "16UC1", decode_depth_png(payload, f"{where}: data")
    except ImageCodecError as exc:
        raise BagError(str(exc)) from None


def header_stamp_ns(msg: Any) -> int:
    """``header.stamp`` in nanoseconds (ROS 1 and ROS 2 alike: ``sec`` and ``nanosec``)."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def compressed_image(msg: Any, where: str) -> tuple[Literal["png", "jpeg"], bytes, int, int]:
    """Format, bytes, width and height of a ``sensor_msgs/CompressedImage`` (JPEG or PNG, by magic bytes)."""
    from PIL import Image, UnidentifiedImageError  # heavy: imported when a compressed image is read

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


def parse_camera_info(msg: Any, where: str) -> PinholeIntrinsics:
    """Intrinsics of a ``sensor_msgs/CameraInfo`` (K must be a zero-skew pinhole matrix)."""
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



def _field(msg: Any, name: str) -> Any:
    """CameraInfo fields are ``K``/``D`` in ROS 1 and ``k``/``d`` in ROS 2."""
    for attr in (name, name.upper()):
        if hasattr(msg, attr):
            return getattr(msg, attr)
    raise AttributeError(f"CameraInfo has no field {name!r} (nor {name.upper()!r})")


__all__ = [
    "CAMERA_INFO", "COMPRESSED_DEPTH_SUFFIX", "COMPRESSED_IMAGE", "DEPTH_DTYPES", "FLOAT32", "IMAGE", "IMAGE_TYPES",
    "JOINT_STATE", "RAW_ENCODINGS", "TRANSFORM", "ColourFrame", "DepthFrame", "JointStateRecord", "compressed_image",
    "decode_compressed_depth", "decode_depth_image", "encode_raw_image", "header_stamp_ns", "joint_order",
    "parse_camera_info",
]
