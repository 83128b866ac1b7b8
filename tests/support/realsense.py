"""Real librealsense recordings (``.db3``) written from numpy frames, for the ``.db3`` tests.

``write_recording`` records with ``lapp_data.realsense.record`` (an ``rs.software_device`` with a depth
sensor (Z16, its ``depth_units`` option) and a colour sensor, the depth -> colour extrinsic registered,
and ``rs.recorder``): the file is what the RealSense SDK writes for a camera (the topics, the text
options and extrinsics, ``compressedDepth`` or raw depth). The depth images are a ray cast of a
small scene in the depth camera (a slanted wall and a board in front of it, with holes), so the
alignment into the colour camera has parallax, occlusion and missing readings to get right.
``edit_messages`` / ``drop_topic`` spoil a recording for the bad-input tests. Importing this module
needs pyrealsense2 (the test modules ``importorskip`` it first).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.realsense.record import RecordedDevice, record_frames

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
COLOUR_TOPIC = "/device_0/sensor_1/Color_0/image/data/compressed"
RAW_COLOUR_TOPIC = "/device_0/sensor_1/Color_0/image/data"
DEPTH_TOPIC = "/device_0/sensor_0/Depth_0/image/data/compressedDepth"
DEPTH_UNITS_TOPIC = "/device_0/sensor_0/option/Depth_Units/value"
COLOUR_TF_TOPIC = "/device_0/sensor_1/Color_0/tf/ref_1"
DEVICE_NAME, SERIAL = "Intel RealSense D435", "918273645"


@dataclass(frozen=True)
class Geometry:
    """Two streams' sizes and intrinsics (fx, fy, cx, cy; OpenCV convention), depth -> colour, the scene.

    Sizes are half a D435's (depth 848 x 480, colour 640 x 480) or so: at a test's usual 80 x 60 a
    pixel spans 2 cm at a metre, and librealsense's alignment (each depth pixel fills the colour
    pixels its corners round to, inclusive, nearest wins) moves a slope by a pixel's worth of depth.
    """

    depth_size: tuple[int, int] = (424, 240)
    depth_k: tuple[float, float, float, float] = (212.0, 212.4, 211.7, 119.6)
    colour_size: tuple[int, int] = (320, 240)
    colour_k: tuple[float, float, float, float] = (307.5, 307.9, 160.6, 121.3)
    translation: tuple[float, float, float] = (0.01, 0.0, 0.0)
    """A centimetre, along x by default (a D435's imagers are 15 mm apart)."""
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    angle_deg: float = 1.0
    """A degree, about y by default."""
    units: float = 0.001
    wall: tuple[float, float, float] = (1.0, 0.25, -0.1)
    """The wall z = a / (1 - b x/z - c y/z) along each ray: a plane through (0, 0, a) (depth frame, m)."""
    board: tuple[float, float, float, float, float] = (0.6, -0.15, 0.05, -0.08, 0.1)
    """A board at z, from x0 to x1 and y0 to y1 (depth frame, m)."""

    def depth_to_colour(self) -> np.ndarray:
        axis = np.asarray(self.axis, dtype=np.float64)
        matrix = np.eye(4)
        matrix[:3, :3] = Rotation.from_rotvec(np.radians(self.angle_deg) * axis / np.linalg.norm(axis)).as_matrix()
        matrix[:3, 3] = self.translation
        return matrix


GEOMETRIES = {
    "d435_like": Geometry(),
    "finer_colour": Geometry(depth_size=(424, 240), depth_k=(212.0, 212.0, 211.3, 120.4), colour_size=(480, 270),
                             colour_k=(345.0, 345.5, 239.1, 134.6), translation=(-0.004, 0.009, 0.003),
                             axis=(0.7, -0.5, 0.5), units=0.0001,
                             wall=(1.4, -0.12, 0.08), board=(0.8, -0.05, 0.25, -0.2, 0.0)),
    "coarser_colour": Geometry(depth_size=(424, 240), depth_k=(212.0, 212.0, 212.2, 120.3), colour_size=(212, 120),
                               colour_k=(150.0, 150.0, 105.8, 60.1), translation=(0.0071, -0.0071, 0.0),
                               axis=(0.0, 0.0, 1.0), units=0.0005,
                               wall=(0.9, 0.1, 0.2), board=(0.45, 0.0, 0.12, -0.05, 0.07)),
}
"""Three geometries of different sizes, intrinsics, extrinsics (a centimetre, a degree) and units."""


def scene_depth(geometry: Geometry, frame: int, seed: int = 0) -> np.ndarray:
    """The depth sensor's Z16 image of frame ``frame``: a ray cast of the wall and board, with holes."""
    (w, h), (fx, fy, cx, cy) = geometry.depth_size, geometry.depth_k
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    dx, dy = (u - cx) / fx, (v - cy) / fy
    a, b, c = geometry.wall
    z = a / (1.0 - b * dx - c * dy) + 0.002 * frame  # the wall creeps back 2 mm a frame
    zb, x0, x1, y0, y1 = geometry.board
    on_board = (x0 <= zb * dx) & (zb * dx <= x1) & (y0 <= zb * dy) & (zb * dy <= y1)
    z = np.where(on_board, np.minimum(z, zb), z)
    raw = np.rint(z / geometry.units)
    rng = np.random.default_rng(seed + frame)
    raw[rng.random((h, w)) < 0.001] = 0  # a few lone pixels without a reading
    for _ in range(4):  # and blobs without readings (dark or shiny patches), as a stereo camera has
        r0, c0 = rng.integers(0, h - h // 8), rng.integers(0, w - w // 8)
        raw[r0: r0 + rng.integers(2, h // 8), c0: c0 + rng.integers(2, w // 8)] = 0
    return raw.astype(np.uint16)


def scene_colour(geometry: Geometry, frame: int, seed: int = 0) -> np.ndarray:
    w, h = geometry.colour_size
    return np.random.default_rng(1000 + seed + frame).integers(0, 256, (h, w, 3), dtype=np.uint8)


@dataclass
class Written:
    path: Path
    geometry: Geometry
    depth: list[np.ndarray] = field(default_factory=list)
    colour: list[np.ndarray] = field(default_factory=list)


def write_recording(path: Path, geometry: Geometry = GEOMETRIES["d435_like"], *, n_frames: int = 3,
                    compress: bool = True, depth: bool = True, colour: bool = True, seed: int = 0,
                    units: float | None = None, gap_s: float = 0.03) -> Written:
    """Record ``n_frames`` framesets with librealsense's own recorder (``.db3``; ``lapp_data.realsense.record``)."""
    written = Written(Path(path), geometry)

    def pinhole(size, k) -> PinholeIntrinsics:
        return PinholeIntrinsics(width=size[0], height=size[1], fx=k[0], fy=k[1], cx=k[2], cy=k[3])

    matrix = geometry.depth_to_colour()
    device = RecordedDevice(colour=pinhole(geometry.colour_size, geometry.colour_k) if colour else None,
                            depth=pinhole(geometry.depth_size, geometry.depth_k) if depth else None,
                            depth_units=geometry.units if units is None else units,
                            depth_to_colour=RigidTransform(rotation=matrix[:3, :3], translation=matrix[:3, 3]),
                            name=DEVICE_NAME, serial=SERIAL)

    def frames():
        for i in range(n_frames):
            pair = (scene_colour(geometry, i, seed) if colour else None,
                    scene_depth(geometry, i, seed) if depth else None)
            if depth:
                written.depth.append(pair[1])
            if colour:
                written.colour.append(pair[0])
            yield pair

    record_frames(Path(path), device, frames(), compress=compress, gap_s=gap_s)
    return written


# --- spoiling a recording ---------------------------------------------------------------------

def edit_messages(path: Path, topic: str, edit: Callable[[object], object]) -> int:
    """Replace each message on ``topic`` by ``edit(message)`` (deserialised, edited, serialised back)."""
    with sqlite3.connect(path) as db:
        (topic_id, msgtype), = db.execute("SELECT id, type FROM topics WHERE name = ?", (topic,)).fetchall()
        rows = db.execute("SELECT id, data FROM messages WHERE topic_id = ?", (topic_id,)).fetchall()
        for row_id, data in rows:
            message = edit(ROS2.deserialize_cdr(data, msgtype))
            db.execute("UPDATE messages SET data = ? WHERE id = ?", (bytes(ROS2.serialize_cdr(message, msgtype)),
                                                                     row_id))
    return len(rows)


def drop_topic(path: Path, topic: str) -> None:
    with sqlite3.connect(path) as db:
        db.execute("DELETE FROM messages WHERE topic_id IN (SELECT id FROM topics WHERE name = ?)", (topic,))
        db.execute("DELETE FROM topics WHERE name = ?", (topic,))


def copy_topic(path: Path, topic: str, new_topic: str) -> None:
    """A second stream of the same type and messages (e.g. a second colour stream)."""
    with sqlite3.connect(path) as db:
        (topic_id, msgtype, fmt, qos), = db.execute(
            "SELECT id, type, serialization_format, offered_qos_profiles FROM topics WHERE name = ?", (topic,))
        cursor = db.execute("INSERT INTO topics (name, type, serialization_format, offered_qos_profiles) "
                            "VALUES (?, ?, ?, ?)", (new_topic, msgtype, fmt, qos))
        db.execute("INSERT INTO messages (topic_id, timestamp, data) SELECT ?, timestamp, data FROM messages "
                   "WHERE topic_id = ?", (cursor.lastrowid, topic_id))
