"""The images rows' depth, segmentation, camera and capture configuration (shard schema 2).

A model that lifts depth into the robot base frame trusts every one of these values, so each
is checked as that model would use it: the depth and segmentation PNGs decode, are 16-bit
greyscale and have the colour camera's size; depth is in millimetres (``depth_units``) and
has enough readings to be a depth image at all (``MIN_VALID_DEPTH_FRACTION``); segmentation
names only the background, an object of that scene or the robot; the intrinsics are finite
with positive focal lengths; ``camera_to_base`` is a rigid transform; the capture joints are
finite. Nulls must come in the pairs the contract makes (depth with its units, the capture
joints with their time offset), and a scene's images either all have a camera pose or none.

The per-row arithmetic is vectorised; the PNGs are decoded one by one (a default dataset
holds under a thousand images, and decoding is the cost of this check).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from lapp_data import columns
from lapp_data.episode import SEGMENTATION_ROBOT
from lapp_data.image_codec import ImageCodecError, decode_depth_png
from lapp_data.shard_schema import DEPTH_UNITS_M
from lapp_data.validation.manifest_checks import Shard
from lapp_data.validation.report import ValidationReport

MIN_VALID_DEPTH_FRACTION = 0.10
"""The least share of non-zero depth pixels an image may have. Below it the depth is broken
(an all-zero stream, a covered sensor, the wrong topic) rather than a scene: a D435 facing a
table at 0.3-3 m reads most pixels, and the default dataset's worst image reads 83 %."""
ROTATION_TOLERANCE = 1e-6
"""How far ``R^T R`` may be from the identity: poses are written from unit quaternions in float64."""


@dataclass
class ImageChannels:
    """Per images row: what the manifest counts and what the depth statistics summarise."""

    has_depth: np.ndarray
    has_segmentation: np.ndarray
    pose_known: np.ndarray
    valid_fraction: np.ndarray
    """Share of non-zero depth pixels; NaN where the row has no (decodable) depth."""


def _present(table: pa.Table, name: str) -> np.ndarray:
    return ~columns.combined(table, name).is_null().to_numpy(zero_copy_only=False)


def check_image_channels(shard: Shard, table: pa.Table, scene: np.ndarray, n_objects: np.ndarray,
                         report: ValidationReport) -> ImageChannels:
    """Check one images shard's schema-2 columns; ``scene`` is each row's scene (-1: unknown), ``n_objects``
    per scene."""
    scene_ids = columns.combined(table, "scene_id")
    image_ids = columns.as_numpy(table, "image_id")

    def where(r: int) -> str:
        return f"{shard.name} row {r}: scene {scene_ids[r].as_py()} image {image_ids[r]}"

    shapes = np.stack([columns.as_numpy(table, "height"), columns.as_numpy(table, "width")], axis=1).astype(np.int64)
    valid_fraction = _check_depth(table, shapes, where, report)
    _check_segmentation(table, shapes, scene, n_objects, where, report)
    pose_known = _check_camera(table, scene, len(n_objects), where, report)
    _check_capture(table, where, report)
    return ImageChannels(has_depth=_present(table, "depth"), has_segmentation=_present(table, "segmentation"),
                         pose_known=pose_known, valid_fraction=valid_fraction)


def _check_depth(table: pa.Table, shapes: np.ndarray, where: Callable[[int], str],
                 report: ValidationReport) -> np.ndarray:
    """Units, decoding, size and the floor of valid pixels; returns each row's share of valid pixels."""
    has_depth = _present(table, "depth")
    units = columns.combined(table, "depth_units")
    has_units = ~units.is_null().to_numpy(zero_copy_only=False)
    unit_values = units.fill_null(np.nan).to_numpy(zero_copy_only=False)
    report.error_rows(np.flatnonzero(has_depth != has_units),
                      lambda r: f"{where(r)}: depth is {'present' if has_depth[r] else 'null'} but depth_units is "
                                f"{'present' if has_units[r] else 'null'}; they are null together")
    report.error_rows(np.flatnonzero(has_units & (unit_values != np.float32(DEPTH_UNITS_M))),
                      lambda r: f"{where(r)}: depth_units {unit_values[r]:.6g}, expected {DEPTH_UNITS_M} "
                                f"(millimetres)")
    valid_fraction = np.full(table.num_rows, np.nan)
    for r, data in enumerate(columns.combined(table, "depth").to_pylist()):
        depth = None if data is None else _decoded(data, tuple(shapes[r]), f"{where(r)}: depth", report)
        if depth is not None:
            valid_fraction[r] = np.count_nonzero(depth) / depth.size
    report.error_rows(np.flatnonzero(valid_fraction < MIN_VALID_DEPTH_FRACTION),
                      lambda r: f"{where(r)}: depth: {100 * valid_fraction[r]:.1f} % of pixels have a reading, "
                                f"below the floor of {100 * MIN_VALID_DEPTH_FRACTION:.0f} %")
    return valid_fraction


def _check_segmentation(table: pa.Table, shapes: np.ndarray, scene: np.ndarray, n_objects: np.ndarray,
                        where: Callable[[int], str], report: ValidationReport) -> None:
    for r, data in enumerate(columns.combined(table, "segmentation").to_pylist()):
        labels = None if data is None else _decoded(data, tuple(shapes[r]), f"{where(r)}: segmentation", report)
        if labels is None or scene[r] < 0:
            continue
        n = int(n_objects[scene[r]])
        bad = (labels > n) & (labels != SEGMENTATION_ROBOT)
        if bad.any():
            report.error(f"{where(r)}: segmentation: value {int(labels[bad][0])} names no object (the scene has "
                         f"{n}; 0 = background, {SEGMENTATION_ROBOT} = robot)")


def _check_camera(table: pa.Table, scene: np.ndarray, n_scenes: int, where: Callable[[int], str],
                  report: ValidationReport) -> np.ndarray:
    """Intrinsics, a rigid camera_to_base, and a pose known for all or none of a scene's images; returns
    which rows have a pose."""
    intrinsics = columns.fixed_size_rows(table, "intrinsics")
    report.error_rows(np.flatnonzero(~np.isfinite(intrinsics).all(axis=1) | ~(intrinsics[:, :2] > 0).all(axis=1)),
                      lambda r: f"{where(r)}: intrinsics {intrinsics[r].tolist()}: fx, fy, cx, cy must be finite "
                                f"and fx, fy positive")
    pose_known, poses = columns.nullable_fixed_size_rows(table, "camera_to_base")
    _check_rigid(poses.reshape(-1, 4, 4), pose_known, where, report)
    known = scene >= 0
    with_pose = np.bincount(scene[known & pose_known], minlength=n_scenes)
    report.error_rows(np.flatnonzero(known & ~pose_known & (with_pose[np.maximum(scene, 0)] > 0)),
                      lambda r: f"{where(r)}: camera_to_base is null, but not for the scene's other images (a "
                                f"scene's camera pose is measured or nominal as a whole)")
    return pose_known


def _check_capture(table: pa.Table, where: Callable[[int], str], report: ValidationReport) -> None:
    has_joints, joints = columns.nullable_fixed_size_rows(table, "capture_joints")
    report.error_rows(np.flatnonzero(has_joints & ~np.isfinite(joints).all(axis=1)),
                      lambda r: f"{where(r)}: capture_joints not finite: {joints[r].tolist()}")
    has_offset = _present(table, "capture_time_offset_ns")
    report.error_rows(np.flatnonzero(has_joints != has_offset),
                      lambda r: f"{where(r)}: capture_joints is {'present' if has_joints[r] else 'null'} but "
                                f"capture_time_offset_ns is {'present' if has_offset[r] else 'null'}; they are "
                                f"null together")


def _decoded(data: bytes, shape: tuple[int, int], where: str, report: ValidationReport) -> np.ndarray | None:
    """The PNG's pixels when it is 16-bit greyscale of the colour camera's (height, width), else None (reported)."""
    try:
        pixels = decode_depth_png(data, where)
    except ImageCodecError as exc:
        report.error(str(exc))
        return None
    if pixels.shape != shape:
        report.error(f"{where}: {pixels.shape[1]} x {pixels.shape[0]} pixels, the colour image is "
                     f"{shape[1]} x {shape[0]} (width x height); they are aligned")
        return None
    return pixels


def _check_rigid(matrices: np.ndarray, present: np.ndarray, where: Callable[[int], str],
                 report: ValidationReport) -> None:
    """Each present 4 x 4 must be finite, an orthonormal rotation with det +1, and end in the row 0 0 0 1."""
    finite = np.isfinite(matrices).all(axis=(1, 2))
    safe = np.where(finite[:, None, None], matrices, np.eye(4))
    rotation = safe[:, :3, :3]
    gram_error = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
    determinant = np.linalg.det(rotation)
    last_row = (safe[:, 3] == np.array([0.0, 0.0, 0.0, 1.0])).all(axis=1)
    rigid = finite & (gram_error <= ROTATION_TOLERANCE) & (determinant > 0) & last_row
    report.error_rows(np.flatnonzero(present & ~rigid),
                      lambda r: f"{where(r)}: camera_to_base is not a rigid transform (rotation off orthonormal by "
                                f"{gram_error[r]:.2g}, det {determinant[r]:.6g}, last row {safe[r, 3].tolist()}"
                                f"{'' if finite[r] else ', not finite'})")
