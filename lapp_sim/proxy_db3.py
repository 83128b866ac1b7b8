"""A proxy-real capture written as the current RealSense SDK records a D435: one ``.db3``.

``make_proxy_real --format db3`` writes each recording as librealsense itself would
(``lapp_data.realsense.record``: an ``rs.software_device`` recorded by ``rs.recorder``, the layout
the RealSense Viewer writes): a colour stream (RGB8, the render's intrinsics) and a depth stream
(Z16 in ``DEPTH_UNITS``, its ``Depth Units`` option), the depth-to-colour extrinsic and the device's
name and serial number; frame ``i`` is stamped ``i / fps`` s. The recorder's file is then made
canonical (``lapp_data.realsense.canonical``: each frame's messages at its own timestamp instead of
the wall clock's, padding zeroed, pages rebuilt), so a seed's recording is the same bytes every run
and librealsense still plays it. As in the ``.bag`` of
``lapp_sim.proxy_bag``, the depth is rendered aligned to colour, so the depth stream has the colour's
intrinsics and an identity extrinsic (the simplification that module states).

A librealsense recording holds no joint states, so the arm's states go where a user of such a
recording puts them (``datasets/README.md``, "Label file schema"): ``NAME.joints.csv`` beside it
(``write_joint_csv``: a header of joint names, then one row per state, row 0 the configuration the
arm stood in while the frames were taken), named by the label file as
``joint_states: {csv: NAME.joints.csv, capture_row: 0}``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from lapp_data.depth_alignment import PinholeIntrinsics
from lapp_data.episode.schema import JOINT_NAMES
from lapp_data.files import tmp_path, write_text_atomic
from lapp_data.realsense.canonical import canonical_recording
from lapp_data.realsense.record import RecordedDevice, record_frames
from lapp_sim.proxy_bag import DEPTH_UNITS
from lapp_sim.proxy_real import ProxyFrame

DEVICE_NAME = "Intel RealSense D435"
DEVICE_SERIAL = "000000000000"
"""What the proxy's device info says: a D435's name, and a serial number no camera has."""
JOINTS_SUFFIX = ".joints.csv"
CAPTURE_ROW = 0
"""The CSV row of the configuration the frames were taken in (the home configuration)."""


def joint_states_label(name: str) -> dict:
    """The label file's ``joint_states`` of recording ``name``: the CSV beside it, row 0 at capture."""
    return {"csv": f"{name}{JOINTS_SUFFIX}", "capture_row": CAPTURE_ROW}


def write_joint_csv(path: Path, joint_states: np.ndarray) -> Path:
    """``joint_states`` (S x 7, radians) as a CSV with a header of joint names (each value exact: ``repr``)."""
    rows = [",".join(JOINT_NAMES)] + [",".join(repr(float(v)) for v in q) for q in np.atleast_2d(joint_states)]
    write_text_atomic(Path(path), "\n".join(rows) + "\n")
    return Path(path)


def write_viewer_db3(path: Path, frames: list[ProxyFrame], intrinsics: PinholeIntrinsics, fps: int = 30) -> Path:
    """Write ``frames`` to ``path`` as a canonical librealsense ``.db3`` (module docstring), whole or not at all.

    librealsense's recorder picks its format from the file's name, so it writes into a temporary
    folder (a dead writer's is removed by ``make_proxy_real``) under the final name, where it is made
    canonical, then moves it."""
    path = Path(path)
    folder = tmp_path(path)
    folder.mkdir()
    try:
        device = RecordedDevice(colour=intrinsics, depth=intrinsics, depth_units=DEPTH_UNITS, name=DEVICE_NAME,
                                serial=DEVICE_SERIAL, fps=fps)
        written = record_frames(folder / path.name, device,
                                ((frame.colour, frame.depth_mm.astype(np.uint16)) for frame in frames))
        os.replace(canonical_recording(written, frames_per_stream=len(frames)), path)  # none dropped
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return path


__all__ = ["CAPTURE_ROW", "DEVICE_NAME", "DEVICE_SERIAL", "JOINTS_SUFFIX", "joint_states_label", "write_joint_csv",
           "write_viewer_db3"]
