"""What librealsense's ROS 2 writer (``.db3`` recordings) stores as text: device info, options, extrinsics.

The RealSense SDK's ROS 2 recordings keep the Viewer's topic layout
(``/device_<d>/sensor_<s>/<Stream>_<i>/...``) but store what the ROS 1 writer gave typed
messages as ``std_msgs/String`` of ``key=value`` pairs separated by ``;``:

- ``/device_<d>/info``: ``Name=Intel RealSense D435;Serial Number=123456789;...``;
- ``/device_<d>/sensor_<s>/option/Depth_Units/value``: ``0.001000`` (metres per unit);
- ``<stream>/tf/ref_<g>``: ``rotation=r0,...,r8;translation=tx,ty,tz``, the extrinsic from the
  group's reference stream to this stream (``p_stream = R p_ref + t``) with ``rotation`` as
  librealsense's ``rs2_extrinsics`` holds it, column-major;
- ``/tf_static`` (``tf2_msgs/TFMessage``): the same extrinsics as ROS transforms, each stream's
  frame (its images' ``header.frame_id``) as a child of ``ref_<g>`` (``p_ref = T p_stream``).

Each function takes ``where``, the start of its error message, and raises ``BagError`` naming
the field.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lapp_data.rosbag.errors import BagError

STRING = "std_msgs/msg/String"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC = "/tf_static"
ROTATION_TOLERANCE = 1e-4
"""librealsense prints rotations with 6 decimals: ``R Rᵀ`` is that far from the identity at most
(about 3e-6); anything farther is not a rotation. The matrix read is then made exactly orthonormal."""
DEVICE_FIELDS = {"Name": "device_name", "Serial Number": "device_serial"}
"""``/device_<d>/info`` keys -> the episode producer's records."""


def key_values(text: str, where: str, strict: bool = True) -> dict[str, str]:
    """``k1=v1;k2=v2`` -> ``{k1: v1, k2: v2}`` (empty pieces ignored; others without ``=`` too
    unless ``strict``)."""
    found = {}
    for piece in str(text).split(";"):
        if not piece.strip():
            continue
        key, sep, value = piece.partition("=")
        if not sep and not strict:
            continue
        if not sep:
            raise BagError(f"{where}: data: expected key=value pairs separated by ';', got {piece!r}")
        found[key.strip()] = value.strip()
    return found


def option_value(text: str, where: str) -> float:
    """An option topic's ``std_msgs/String`` value (``0.001000``) as a number."""
    try:
        return float(str(text).strip())
    except ValueError:
        raise BagError(f"{where}: data: not a number: {str(text)[:60]!r}") from None


def _numbers(text: str, count: int, where: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise BagError(f"{where}: expected {count} numbers separated by ',', got {text[:120]!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise BagError(f"{where}: expected {count} finite numbers, got {values}")
    return values


def rigid_matrix(rotation: np.ndarray, translation: np.ndarray, where: str) -> np.ndarray:
    """A 4 x 4 ``[R | t]`` of a rotation within ``ROTATION_TOLERANCE`` (made exactly orthonormal)."""
    error = float(np.abs(rotation @ rotation.T - np.eye(3)).max())
    det = float(np.linalg.det(rotation))
    if error > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise BagError(f"{where}: rotation: not a rotation (|R R^T - I| = {error:.3g}, det = {det:.6g}): "
                       f"{np.round(rotation, 6).tolist()}")
    u, _, vt = np.linalg.svd(rotation)
    matrix = np.eye(4)
    matrix[:3, :3] = u @ vt
    matrix[:3, 3] = translation
    return matrix


def string_extrinsic(text: str, where: str) -> np.ndarray:
    """``rotation=...;translation=...`` (a ``tf/ref_<g>`` topic) -> 4 x 4 reference -> stream."""
    fields = key_values(text, where)
    for name in ("rotation", "translation"):
        if name not in fields:
            raise BagError(f"{where}: {name}: missing (got {', '.join(fields) or 'nothing'})")
    column_major = _numbers(fields["rotation"], 9, f"{where}: rotation")
    translation = _numbers(fields["translation"], 3, f"{where}: translation")
    rotation = np.asarray(column_major, dtype=np.float64).reshape(3, 3).T
    return rigid_matrix(rotation, np.asarray(translation), where)


def tf_static_extrinsic(messages: list[tuple[int, Any]], frame_id: str, where: str) -> tuple[str, np.ndarray]:
    """From ``/tf_static`` messages (``(index, TFMessage)``): the group and 4 x 4 reference -> stream
    of the stream whose frame is ``frame_id`` (its latest transform, as tf keeps it)."""
    from scipy.spatial.transform import Rotation  # heavy: only when an extrinsic is read from /tf_static

    found = [(index, t) for index, msg in messages for t in msg.transforms if str(t.child_frame_id) == frame_id]
    if not found:
        raise BagError(f"{where}: extrinsic: no transform of child frame {frame_id!r}")
    index, transform = found[-1]  # librealsense republishes every static transform so far: the latest holds
    here = f"{where} message {index}"
    q = transform.transform.rotation
    t = transform.transform.translation
    quat = np.array([float(q.x), float(q.y), float(q.z), float(q.w)])
    shift = np.array([float(t.x), float(t.y), float(t.z)])
    norm = float(np.linalg.norm(quat))
    if not (np.isfinite(quat).all() and np.isfinite(shift).all()) or abs(norm - 1.0) > ROTATION_TOLERANCE:
        raise BagError(f"{here}: transform: not a rigid transform: rotation {quat.tolist()} (norm {norm:.6g}), "
                       f"translation {shift.tolist()}")
    stream_to_ref = np.eye(4)
    stream_to_ref[:3, :3] = Rotation.from_quat(quat / norm).as_matrix()
    stream_to_ref[:3, 3] = shift
    return str(transform.header.frame_id), np.linalg.inv(stream_to_ref)


def device_records(text: str, where: str) -> dict[str, str]:
    """The producer's ``device_name`` / ``device_serial`` from a ``/device_<d>/info`` string."""
    fields = key_values(text, where, strict=False)  # device details are provenance, never a reason to refuse
    return {record: fields[key] for key, record in DEVICE_FIELDS.items() if fields.get(key)}


__all__ = ["DEVICE_FIELDS", "ROTATION_TOLERANCE", "STRING", "TF_MESSAGE", "TF_STATIC", "device_records",
           "key_values", "option_value", "rigid_matrix", "string_extrinsic", "tf_static_extrinsic"]
