"""A proxy-real capture written as the RealSense Viewer records a D435: one ROS 1 ``.bag``.

The proxy-real domain must reach the model through exactly the path a real recording takes, so
its frames (``lapp_sim.proxy_real``) are written in the layout ``lapp_data.rosbag`` reads
as a Viewer recording, and ``pipelines.ingest_real`` turns them into episodes like any other:

- ``/device_0/sensor_1/Color_0/image/data``: ``rgb8`` ``sensor_msgs/Image``, with its
  ``info/camera_info`` (the rig's calibrated intrinsics scaled to the rendered size);
- ``/device_0/sensor_0/Depth_0/image/data``: ``mono16`` depth in the sensor's ``Depth Units``
  (``option/Depth Units/value``: 0.001 m), with its ``camera_info`` and each stream's extrinsic
  ``tf/0`` from the group's reference (the depth stream);
- ``/xarm/joint_states``: ``sensor_msgs/JointState`` (joint1..joint7), the robot's driver logged
  into the same bag. State 0 is the configuration the arm stood in while the frames were taken,
  stamped at the middle of the frames, so it is every frame's nearest joint state and
  ``ingest_real`` records it as each frame's capture configuration (which the RGB-D model needs
  to remove the arm's own points); the labelled states follow one second after the last frame,
  ``JOINT_PERIOD_NS`` apart, as the arm moved through them.

As librealsense writes them, image headers carry its version ("1") as ``frame_id`` and a float32
(the depth units, 0 for colour) is appended after each image's fields; frame ``i`` is stamped
``i / fps`` seconds after the start, colour and depth alike.

Simplification, said plainly: the depth is rendered aligned to colour, so the depth stream is
written with the colour's intrinsics and an identity extrinsic. A D435's depth imager sits
about 15 mm beside its colour imager, and the reprojection's own holes are not modelled.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from lapp_data.depth_alignment import PinholeIntrinsics
from lapp_data.episode.schema import JOINT_NAMES
from lapp_sim.proxy_real import ProxyFrame

COLOUR_TOPIC = "/device_0/sensor_1/Color_0/image/data"
COLOUR_INFO_TOPIC = "/device_0/sensor_1/Color_0/info/camera_info"
COLOUR_TF_TOPIC = "/device_0/sensor_1/Color_0/tf/0"
DEPTH_TOPIC = "/device_0/sensor_0/Depth_0/image/data"
DEPTH_INFO_TOPIC = "/device_0/sensor_0/Depth_0/info/camera_info"
DEPTH_TF_TOPIC = "/device_0/sensor_0/Depth_0/tf/0"
DEPTH_UNITS_TOPIC = "/device_0/sensor_0/option/Depth Units/value"
DEPTH_UNITS = 0.001
"""Metres per depth unit: the D435's default, and the millimetres of ``ProxyFrame.depth_mm``."""
JOINTS_TOPIC = "/xarm/joint_states"
JOINT_PERIOD_NS = 100_000_000
"""Time between the labelled joint states after the frames (10 Hz)."""
LIBREALSENSE_VERSION = "1"
"""What librealsense writes as an image header's ``frame_id``."""
START_NS = 1_700_000_000 * 10**9
"""The recording's first stamp (any fixed time: the ingest uses stamps only relative to each other)."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore  # heavy: rosbags, only when a bag is written

    return get_typestore(Stores.ROS1_NOETIC)


def _header(types, index: int, stamp_ns: int, frame_id: str):
    stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return types["std_msgs/msg/Header"](seq=index, stamp=stamp, frame_id=frame_id)


def _image(types, header, pixels: np.ndarray, encoding: str):
    data = np.ascontiguousarray(pixels)
    height, width = data.shape[:2]
    step = data.nbytes // height
    return types["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding=encoding,
                                          is_bigendian=0, step=step, data=data.view(np.uint8).reshape(-1))


def _camera_info(types, header, intrinsics: PinholeIntrinsics):
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return types["sensor_msgs/msg/CameraInfo"](
        header=header, height=intrinsics.height, width=intrinsics.width, distortion_model="plumb_bob",
        D=np.zeros(5), K=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]), R=np.eye(3).reshape(-1),
        P=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]), binning_x=0, binning_y=0, roi=roi)


def _identity_transform(types):
    vector = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    rotation = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    return types["geometry_msgs/msg/Transform"](translation=vector, rotation=rotation)


def _joint_state(types, header, q: np.ndarray):
    return types["sensor_msgs/msg/JointState"](header=header, name=list(JOINT_NAMES),
                                               position=np.asarray(q, dtype=np.float64), velocity=np.zeros(0),
                                               effort=np.zeros(0))


def write_viewer_bag(path: Path, frames: list[ProxyFrame], intrinsics: PinholeIntrinsics, joint_states: np.ndarray,
                     fps: float = 30.0) -> Path:
    """Write ``frames`` and ``joint_states`` to ``path`` as a RealSense Viewer ROS 1 bag (module docstring).

    ``intrinsics`` are the rendered camera's in the OpenCV convention
    (``RigCamera.render_intrinsics``), what the Viewer stores as the colour stream's calibration;
    ``joint_states`` (S x 7, radians) are written in order, row 0 the arm's configuration during the frames.
    """
    from rosbags.rosbag1 import Writer  # heavy: rosbags, only when a bag is written

    store = _typestore()
    types = store.types
    period_ns = round(1e9 / fps)
    static = _header(types, 0, START_NS, LIBREALSENSE_VERSION)
    messages: dict[str, list[tuple[int, object, bytes]]] = {
        COLOUR_INFO_TOPIC: [(START_NS, _camera_info(types, static, intrinsics), b"")],
        DEPTH_INFO_TOPIC: [(START_NS, _camera_info(types, static, intrinsics), b"")],
        DEPTH_UNITS_TOPIC: [(START_NS, types["std_msgs/msg/Float32"](data=DEPTH_UNITS), b"")],
        DEPTH_TF_TOPIC: [(START_NS, _identity_transform(types), b"")],
        COLOUR_TF_TOPIC: [(START_NS, _identity_transform(types), b"")],
        COLOUR_TOPIC: [], DEPTH_TOPIC: [], JOINTS_TOPIC: [],
    }
    for index, frame in enumerate(frames):
        stamp = START_NS + index * period_ns
        header = _header(types, index, stamp, LIBREALSENSE_VERSION)
        messages[COLOUR_TOPIC].append((stamp, _image(types, header, frame.colour, "rgb8"), struct.pack("<f", 0.0)))
        messages[DEPTH_TOPIC].append((stamp, _image(types, header, frame.depth_mm.astype("<u2"), "mono16"),
                                      struct.pack("<f", DEPTH_UNITS)))
    last_frame = START_NS + (len(frames) - 1) * period_ns
    stamps = [START_NS + (last_frame - START_NS) // 2] + [
        last_frame + 10**9 + k * JOINT_PERIOD_NS for k in range(len(joint_states) - 1)]
    for index, (stamp, q) in enumerate(zip(stamps, np.atleast_2d(joint_states))):
        header = _header(types, index, stamp, "")
        messages[JOINTS_TOPIC].append((stamp, _joint_state(types, header, q), b""))
    path = Path(path)
    with Writer(path) as writer:
        for topic, items in messages.items():
            msgtype = items[0][1].__msgtype__
            connection = writer.add_connection(topic, msgtype, typestore=store)
            for stamp, msg, trailer in items:
                writer.write(connection, stamp, bytes(store.serialize_ros1(msg, msgtype)) + trailer)
    return path


__all__ = ["COLOUR_TOPIC", "DEPTH_TOPIC", "DEPTH_UNITS", "JOINTS_TOPIC", "write_viewer_bag"]
