"""One real recording -> one episode through librealsense: ``ingest_real --reader librealsense``.

Where ``lapp_sim.real_episodes.make_real_episode`` reads a recording's messages itself (the pure
reader, ``lapp_data.rosbag``), this reads what librealsense plays back of it
(``lapp_data.realsense.RealSenseFrames.recording(..., every_frame=True)``: anything librealsense
opens, a ``.db3`` or a ``.bag`` that librealsense wrote): every colour frame in recording order,
librealsense's own depth aligned to it (``rs.align``, converted to millimetres along the colour
axis, the episodes' convention; the producer's ``depth`` is ``rs_align``), the colour stream's
intrinsics and librealsense's timestamps. The label file, the scene and the states are made
exactly as ``make_real_episode`` makes them; the producer says ``reader: librealsense``.

What differs from the pure reader, said plainly: librealsense recordings hold no joint states, so
the label file must name a CSV (``joint_states: {csv: ...}``; a ``topic`` is refused in one line),
and each image's capture configuration is the CSV's ``capture_row`` when the label file gives one;
the colour is stored as a PNG of librealsense's pixels (the same pixels, not the same bytes as the
recording's PNG); the image times are librealsense's frame timestamps (ms, its own clock), not the
recorder's log times; a frame index in ``frames`` is the colour frame's place in the recording, as
for the pure reader.
"""

from __future__ import annotations

import io
import logging
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from lapp_data.episode import ContactTable, EpisodeWriter
from lapp_data.real_labels import joint_csv_path, load_labels, read_joint_csv
from lapp_data.realsense import RealSenseFrames
from lapp_sim.real_episodes import (
    RealEpisodeConfig,
    RealEpisodeError,
    RealEpisodeResult,
    Recording,
    _check_categories,
    _check_depth_readings,
    _check_finite,
    _joint_states,
    capture_joints,
    real_scene,
)

log = logging.getLogger(__name__)

READER = "librealsense"
COLOUR_STREAM = "librealsense color stream"
"""What the messages name as the colour 'topic' (librealsense picks the recording's one colour stream)."""


def _png(rgb: np.ndarray) -> bytes:
    from PIL import Image  # heavy: only when an episode is written

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buffer, format="PNG")  # as the pure reader stores raw rgb8
    return buffer.getvalue()


def make_librealsense_episode(recording: Recording, path: Path, config: RealEpisodeConfig,
                              producer: dict[str, str]) -> RealEpisodeResult:
    """Write the episode of ``recording`` to ``path`` from what librealsense plays of it (module docstring)."""
    labels = load_labels(recording.labels)
    label_name = recording.labels.name
    _check_categories(labels, label_name)
    if labels.joint_states.csv is None:
        raise RealEpisodeError(f"{label_name}: joint_states.topic: the librealsense reader reads no joint-state "
                               f"topic (librealsense recordings hold none); name a CSV (joint_states: {{csv: "
                               f"{recording.name}.joints.csv}}) or use --reader rosbag")
    joints = _joint_states(labels, read_joint_csv(joint_csv_path(recording.labels, labels), label_name), None,
                           label_name)
    if len(joints.q) != labels.num_states:
        raise RealEpisodeError(f"{label_name}: contacts: {labels.num_states} row(s), one per joint state, but "
                               f"{joints.source} has {len(joints.q)} joint state(s)")
    _check_finite(joints)
    keep = None if labels.frames == "all" else set(labels.frames)

    source = RealSenseFrames.recording(recording.bag, every_frame=True, depth_tolerance_ms=config.depth_tolerance_ms)
    with source, ExitStack() as stack:
        name, n_frames = recording.bag.name, source.colour_frames
        if n_frames == 0:
            raise RealEpisodeError(f"{name}: no colour frames (librealsense plays no colour stream of it)")
        for k, index in enumerate(labels.frames if keep is not None else ()):
            if index >= n_frames:
                raise RealEpisodeError(f"{label_name}: frames[{k}]: frame {index} out of range: {name} has "
                                       f"{n_frames} colour frames")
        if not source.has_depth:
            log.warning("%s: no depth stream (librealsense plays none); the episode is RGB only", name)
        writer = intrinsics = None
        written, without_depth = 0, []
        for frame in source:
            if keep is not None and frame.index not in keep:
                continue
            if writer is None:
                intrinsics = frame.intrinsics
                if any(intrinsics.distortion):
                    log.warning("%s: the colour stream has %s distortion %s; it is ignored (episodes store "
                                "pinhole intrinsics only)", name, intrinsics.distortion_model,
                                [round(c, 5) for c in intrinsics.distortion])
                record = {**producer, "bag": name, "labels": label_name, "reader": READER,
                          "joint_states": joints.source, "bag_frames": str(n_frames),
                          "camera_pose_source": "nominal" if labels.camera_pose is None else "label_file",
                          "depth": "rs_align" if source.has_depth else "none"}
                record.update({key: value for key, value in (("device_name", source.device_name),
                                                             ("device_serial", source.device_serial)) if value})
                writer = stack.enter_context(EpisodeWriter(path, real_scene(recording.name, labels, intrinsics),
                                                           record))
            elif (frame.intrinsics.width, frame.intrinsics.height) != (intrinsics.width, intrinsics.height):
                raise RealEpisodeError(f"{name}: colour frame {frame.index}: image is {frame.intrinsics.width}x"
                                       f"{frame.intrinsics.height} but frame 0 is {intrinsics.width}x"
                                       f"{intrinsics.height}")
            if frame.depth_mm is not None and not frame.depth_mm.any():
                without_depth.append(frame.index)
            writer.write_image(_png(frame.colour), "png", timestamp_ns=round(frame.timestamp_ms * 1e6),
                               depth_mm=frame.depth_mm, **capture_joints(joints, 0))
            written += 1
        _check_depth_readings(f"{name}: the librealsense depth stream" if source.has_depth else None,
                              COLOUR_STREAM, without_depth, written)
        writer.write_states(joints.q, ContactTable(object_collision=labels.contacts, object_distance=None,
                                                   table_collision=labels.table_flags(), table_distance=None),
                            timestamps_ns=joints.timestamps_ns)
    return RealEpisodeResult(path=Path(path), n_frames=written, n_states=len(joints.q))


__all__ = ["COLOUR_STREAM", "READER", "make_librealsense_episode"]
