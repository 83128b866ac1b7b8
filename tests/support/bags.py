"""Synthetic ROS 1 / ROS 2 recordings and label files for the ``ingest_real`` tests.

Every bag is built with the ``rosbags`` writers (no binary fixtures): RealSense Viewer and
realsense-ros ROS 1 layouts, ROS 2 sqlite3 and ROS 2 MCAP storage. Shared by
``test_ingest_real.py`` and ``test_reliability_ingest_real.py``; importing it needs ``rosbags``
(the test modules ``importorskip`` it first).
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import yaml
from PIL import Image
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
W, H = 8, 6
K = (50.0, 52.0, 4.5, 3.25)  # fx, fy, cx, cy (camera_info, OpenCV convention)
VIEWER_COLOR = "/device_0/sensor_1/Color_0/image/data"
VIEWER_INFO = "/device_0/sensor_1/Color_0/info/camera_info"
VIEWER_DEPTH = "/device_0/sensor_0/Depth_0/image/data"
VIEWER_DEPTH_INFO = "/device_0/sensor_0/Depth_0/info/camera_info"
VIEWER_DEPTH_UNITS = "/device_0/sensor_0/option/Depth Units/value"
VIEWER_DEPTH_TF = "/device_0/sensor_0/Depth_0/tf/0"
VIEWER_COLOR_TF = "/device_0/sensor_1/Color_0/tf/0"
ROS_COLOR = "/camera/color/image_raw"
ROS_INFO = "/camera/color/camera_info"
ROS_DEPTH = "/camera/aligned_depth_to_color/image_raw"
ROS_DEPTH_INFO = "/camera/aligned_depth_to_color/camera_info"
JOINTS_TOPIC = "/xarm/joint_states"
T0 = 1_700_000_000 * 10**9
STAMP0 = 1_700_000_000 * 10**9
"""``header.stamp`` of message 0 (``Msgs.header``); message i is stamped i seconds later."""
JOINT_STAMP_OFFSET_NS = 3_000_000
"""realsense_ros_episode stamps its joint states 3 ms after the image of the same index."""


# --- building bags ----------------------------------------------------------------------------

def random_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)]


def random_joints(n: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.5, 1.5, (n, 7))


class Msgs:
    """Message constructors for one ROS version."""

    def __init__(self, ros2: bool):
        self.ros2 = ros2
        self.store = ROS2 if ros2 else ROS1
        self.t = self.store.types

    def header(self, i: int, frame_id: str = "camera_color_optical_frame", offset_ns: int = 0):
        stamp = self.t["builtin_interfaces/msg/Time"](sec=1_700_000_000 + i, nanosec=offset_ns)
        if self.ros2:
            return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
        return self.t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=frame_id)

    def librealsense_image(self, pixels: np.ndarray, encoding: str = "rgb8", i: int = 0):
        """As librealsense (the RealSense Viewer) writes it: header "version" (frame_id) "1" and a
        float32 ``depth_units`` appended after the standard fields."""
        msg = self.image(pixels, encoding, i=i)
        msg.header = self.header(i, frame_id="1")
        return msg, struct.pack("<f", 0.001 if encoding == "16UC1" else 0.0)

    def image(self, pixels: np.ndarray, encoding: str = "rgb8", pad: int = 0, i: int = 0):
        if encoding in ("bgr8", "bgra8"):
            pixels = pixels[:, :, ::-1]
        if encoding in ("rgba8", "bgra8"):
            pixels = np.concatenate([pixels, np.full(pixels.shape[:2] + (1,), 255, np.uint8)], axis=2)
        if encoding in ("mono8", "16UC1"):
            pixels = pixels[:, :, :1]
        if encoding == "16UC1":
            pixels = np.concatenate([pixels, pixels], axis=2)
        h, w, c = pixels.shape
        rows = np.zeros((h, w * c + pad), np.uint8)
        rows[:, : w * c] = pixels.reshape(h, w * c)
        return self.t["sensor_msgs/msg/Image"](header=self.header(i), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=w * c + pad, data=rows.reshape(-1))

    def depth_image(self, depth: np.ndarray, encoding: str = "16UC1", i: int = 0, pad: int = 0,
                    bigendian: bool = False, offset_ns: int = 0):
        """A depth ``sensor_msgs/Image`` of ``depth`` (uint16 for 16UC1/mono16, float32 for 32FC1)."""
        dtype = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}.get(encoding, "u2")
        pixels = np.asarray(depth).astype((">" if bigendian else "<") + dtype)
        h, w = pixels.shape
        rows = np.zeros((h, w * pixels.itemsize + pad), np.uint8)
        rows[:, : w * pixels.itemsize] = pixels.view(np.uint8).reshape(h, -1)
        return self.t["sensor_msgs/msg/Image"](header=self.header(i, offset_ns=offset_ns), height=h, width=w,
                                               encoding=encoding, is_bigendian=int(bigendian),
                                               step=w * pixels.itemsize + pad, data=rows.reshape(-1))

    def viewer_depth_image(self, depth: np.ndarray, i: int = 0, units: float = 0.001):
        """A depth frame as librealsense writes it: Z16 as ``mono16``, version "1", ``depth_units`` appended."""
        msg = self.depth_image(depth, "mono16", i=i)
        msg.header = self.header(i, frame_id="1")
        return msg, struct.pack("<f", units)

    def float32(self, value: float):
        return self.t["std_msgs/msg/Float32"](data=value)

    def transform(self, matrix: np.ndarray):
        """``geometry_msgs/Transform`` of a 4 x 4 rigid transform (``p_to = R p_from + t``)."""
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(matrix[:3, :3]).as_quat()
        t = self.t
        return t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(matrix[0, 3]), y=float(matrix[1, 3]),
                                                       z=float(matrix[2, 3])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)))

    def compressed(self, data: bytes, fmt: str, i: int = 0):
        return self.t["sensor_msgs/msg/CompressedImage"](header=self.header(i), format=fmt,
                                                         data=np.frombuffer(data, np.uint8))

    def camera_info(self, width: int = W, height: int = H, k=K, d=(0.1, -0.05, 0.0, 0.0, 0.0)):
        fx, fy, cx, cy = k
        kk = np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
        p = np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        fields = dict(d=np.array(d, dtype=np.float64), k=kk, r=np.eye(3).reshape(-1), p=p)
        if not self.ros2:
            fields = {name.upper(): value for name, value in fields.items()}
        return self.t["sensor_msgs/msg/CameraInfo"](header=self.header(0), height=height, width=width,
                                                    distortion_model="plumb_bob", binning_x=0, binning_y=0,
                                                    roi=roi, **fields)

    def joint_state(self, q, names=None, i: int = 0, offset_ns: int = 0):
        names = list(names) if names is not None else [f"joint{j}" for j in range(1, 8)]
        q = np.asarray(q, dtype=np.float64)
        return self.t["sensor_msgs/msg/JointState"](header=self.header(i, offset_ns=offset_ns), name=names, position=q,
                                                    velocity=np.zeros(0), effort=np.zeros(0))


def write_bag(path: Path, topics: dict[str, list], ros2: bool = False, storage: str = "sqlite3") -> Path:
    """``topics`` maps topic -> messages; message i of every topic is logged at T0 + i ms (+ topic offset).

    A message may be ``(msg, trailer)``: ``trailer`` bytes are appended to its serialisation.
    """
    store = ROS2 if ros2 else ROS1
    if ros2:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    else:
        writer = Writer1(path)
    with writer:
        for offset, (topic, messages) in enumerate(topics.items()):
            if not messages:
                continue
            first = messages[0][0] if isinstance(messages[0], tuple) else messages[0]
            msgtype = first.__msgtype__
            connection = writer.add_connection(topic, msgtype, typestore=store)
            for i, item in enumerate(messages):
                msg, trailer = item if isinstance(item, tuple) else (item, b"")
                raw = store.serialize_cdr(msg, msgtype) if ros2 else store.serialize_ros1(msg, msgtype)
                writer.write(connection, T0 + i * 10**6 + offset, bytes(raw) + trailer)
    return path


def random_depth(n: int, width: int = W, height: int = H, seed: int = 3) -> list[np.ndarray]:
    """uint16 millimetre images, 0.3-3 m, with some pixels without a reading (0)."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        depth = rng.integers(300, 3000, (height, width)).astype(np.uint16)
        depth[rng.random((height, width)) < 0.1] = 0
        frames.append(depth)
    return frames


def viewer_depth_topics(m: Msgs, depth: list[np.ndarray], depth_k, depth_to_colour: np.ndarray,
                        units: float | None = 0.001, reference_to_depth: np.ndarray | None = None) -> dict:
    """The topics a RealSense Viewer bag holds for a depth stream beside its colour stream.

    The extrinsics are written as librealsense does, each stream's from its group's reference
    stream: ``reference_to_depth`` (the identity when depth is the reference, as on a D435)
    and ``depth_to_colour @ reference_to_depth``.
    """
    reference_to_depth = np.eye(4) if reference_to_depth is None else reference_to_depth
    h, w = depth[0].shape
    topics = {
        VIEWER_DEPTH: [m.viewer_depth_image(d, i=i, units=units or 0.0) for i, d in enumerate(depth)],
        VIEWER_DEPTH_INFO: [m.camera_info(width=w, height=h, k=depth_k, d=(0.0,) * 5)],
        VIEWER_DEPTH_TF: [m.transform(reference_to_depth)],
        VIEWER_COLOR_TF: [m.transform(depth_to_colour @ reference_to_depth)],
    }
    if units is not None:
        topics[VIEWER_DEPTH_UNITS] = [m.float32(units)]
    return topics


D435_LIKE_EXTRINSIC = np.array([[0.99995, -0.00698, 0.00698, 0.015],
                                [0.00703, 0.99996, -0.00523, 0.0003],
                                [-0.00694, 0.00528, 0.99996, -0.0004],
                                [0.0, 0.0, 0.0, 1.0]])
"""Depth -> colour of a D435-like rig: 15 mm to the side, turned a fraction of a degree."""


def _orthonormal(matrix: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(matrix[:3, :3])
    out = matrix.copy()
    out[:3, :3] = u @ vt
    return out


def write_labels(path: Path, **fields) -> Path:
    data = {"robot": "xarm7", "objects": [{"category": "pringles", "colour": "red"},
                                          {"category": "spam", "colour": "blue"}]}
    data.update(fields)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def random_flags(n_states: int, n_objects: int = 2, seed: int = 2) -> list[list[bool]]:
    rng = np.random.default_rng(seed)
    return [[bool(v) for v in rng.random(n_objects) < 0.5] for _ in range(n_states)]


def viewer_episode(folder: Path, name: str = "viewer", n_frames: int = 3, n_states: int = 4,
                   drop_topics: tuple[str, ...] = (), **labels) -> dict:
    """ROS 1 bag in RealSense Viewer layout (colour + a depth stream of its own intrinsics), joints from a CSV."""
    m = Msgs(ros2=False)
    frames = random_frames(n_frames, seed=10)
    depth = random_depth(n_frames, seed=11)
    topics = {
        **viewer_depth_topics(m, depth, (9.0, 9.0, 3.5, 2.5), _orthonormal(D435_LIKE_EXTRINSIC)),
        VIEWER_COLOR: [m.librealsense_image(f, "rgb8", i=i) for i, f in enumerate(frames)],
        VIEWER_INFO: [m.camera_info()],
    }
    write_bag(folder / f"{name}.bag", {t: msgs for t, msgs in topics.items() if t not in drop_topics})
    joints = random_joints(n_states, seed=12)
    csv = folder / f"{name}.joints.csv"
    csv.write_text("joint1,joint2,joint3,joint4,joint5,joint6,joint7\n"
                   + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in joints))
    flags = random_flags(n_states, seed=13)
    fields = dict(frames="all", joint_states={"csv": csv.name}, contacts=flags)
    fields.update(labels)
    write_labels(folder / f"{name}.labels.yaml", **fields)
    return {"frames": frames, "joints": joints, "flags": flags, "name": name, "depth": depth}


def realsense_ros_episode(folder: Path, name: str = "rsros", n_frames: int = 3, n_states: int = 3,
                          joint_messages=None, depth_messages=None, depth_camera_info=None, **labels) -> dict:
    """ROS 1 bag in realsense-ros layout: bgr8 with row padding, aligned 16UC1 depth (row padding
    too), JointState topic with shuffled names and a gripper joint, stamped 3 ms after the images."""
    m = Msgs(ros2=False)
    frames = random_frames(n_frames, seed=20)
    depth = random_depth(n_frames, seed=22)
    joints = random_joints(n_states, seed=21)
    names = ["joint3", "joint1", "drive_joint", "joint2", "joint7", "joint5", "joint4", "joint6"]
    if joint_messages is None:
        joint_messages = []
        for i, q in enumerate(joints):
            by_name = {f"joint{j + 1}": q[j] for j in range(7)} | {"drive_joint": 0.4}
            joint_messages.append(m.joint_state([by_name[n] for n in names], names, i=i,
                                                offset_ns=JOINT_STAMP_OFFSET_NS))
    if depth_messages is None:
        depth_messages = [m.depth_image(d, "16UC1", i=i, pad=4) for i, d in enumerate(depth)]
    write_bag(folder / f"{name}.bag", {
        ROS_DEPTH: depth_messages,
        ROS_DEPTH_INFO: [depth_camera_info or m.camera_info()],
        ROS_COLOR: [m.image(f, "bgr8", pad=5, i=i) for i, f in enumerate(frames)],
        ROS_INFO: [m.camera_info()],
        JOINTS_TOPIC: joint_messages,
    })
    flags = random_flags(n_states, seed=23)
    fields = dict(frames="all", joint_states={"topic": JOINTS_TOPIC}, contacts=flags,
                  table_contacts=[i % 2 == 0 for i in range(n_states)])
    fields.update(labels)
    write_labels(folder / f"{name}.labels.yaml", **fields)
    return {"frames": frames, "joints": joints, "flags": flags, "name": name, "depth": depth}


def encoded_image(pixels: np.ndarray, fmt: str) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format=fmt)
    return buffer.getvalue()


def ros2_episode(folder: Path, name: str, storage: str, compressed: bool, n_frames: int = 3,
                 n_states: int = 2, depth_metres: bool = False, **labels) -> dict:
    """realsense-ros 4 (namespaced topics); ``depth_metres``: with ``32FC1`` aligned depth, in metres."""
    m = Msgs(ros2=True)
    frames = random_frames(n_frames, seed=30)
    if compressed:  # PNG frames and one JPEG frame
        images = [m.compressed(encoded_image(f, "JPEG" if i == 1 else "PNG"), "jpeg" if i == 1 else "png", i=i)
                  for i, f in enumerate(frames)]
    else:
        images = [m.image(f, "rgba8", pad=3, i=i) for i, f in enumerate(frames)]
    color = "/camera/camera/color/image_raw" + ("/compressed" if compressed else "")
    joints = random_joints(n_states, seed=31)
    topics = {color: images, "/camera/camera/color/camera_info": [m.camera_info()],
              "/joint_states": [m.joint_state(q, i=i) for i, q in enumerate(joints)]}
    depth = None
    if depth_metres:
        depth = [(d / 1000.0).astype(np.float32) for d in random_depth(n_frames, seed=33)]
        for d in depth:
            d[0, :4] = [np.nan, np.inf, -1.0, 70.0]  # no reading, and one farther than 16 bits of mm hold
        topics["/camera/camera/aligned_depth_to_color/image_raw"] = [m.depth_image(d, "32FC1", i=i)
                                                                     for i, d in enumerate(depth)]
        topics["/camera/camera/aligned_depth_to_color/camera_info"] = [m.camera_info()]
    write_bag(folder / name, topics, ros2=True, storage=storage)
    flags = random_flags(n_states, seed=32)
    fields = dict(joint_states={"topic": "/joint_states"}, contacts=flags)
    fields.update(labels)
    write_labels(folder / f"{name}.labels.yaml", **fields)
    return {"frames": frames, "joints": joints, "flags": flags, "name": name, "images": images, "depth": depth}
