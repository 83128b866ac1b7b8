"""lapp_data.realsense (issue 26): the frame source over librealsense, and the pure ``.db3`` reader's
depth against librealsense's own ``rs.align`` on recordings of three geometries."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

from lapp_data.episode import read_episode
from lapp_data.realsense import RealSenseError, RealSenseFrames
from pipelines import ingest_real
from tests.support.realsense import DEVICE_NAME, GEOMETRIES, SERIAL, Geometry, write_recording

WITHIN_MM, WITHIN_SHARE, MASK_SHARE = 2, 0.98, 0.97
SMALL = Geometry(depth_size=(64, 48), depth_k=(52.0, 52.5, 31.6, 23.2), colour_size=(80, 60),
                 colour_k=(68.0, 68.5, 40.3, 29.8))


def agreement(ours: np.ndarray, theirs: np.ndarray) -> tuple[float, float]:
    """Share of the pixels valid in both within ``WITHIN_MM``, and share of pixels whose validity agrees."""
    both = (ours > 0) & (theirs > 0)
    within = float((np.abs(ours.astype(int) - theirs.astype(int))[both] <= WITHIN_MM).mean())
    return within, float(((ours > 0) == (theirs > 0)).mean())


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_the_pure_reader_agrees_with_rs_align(tmp_path, name):
    geometry = GEOMETRIES[name]
    src = tmp_path / "in"
    src.mkdir()
    write_recording(src / f"{name}.db3", geometry, n_frames=3)
    (src / f"{name}.joints.csv").write_text("0,0,0,0,0,0,0\n")
    (src / f"{name}.labels.yaml").write_text(f"robot: xarm7\nobjects: [{{category: spam, colour: blue}}]\n"
                                             f"joint_states: {{csv: {name}.joints.csv}}\ncontacts: [[false]]\n")
    assert ingest_real.main(["--input", str(src), "--out", str(tmp_path / "out")]) == 0
    episode = read_episode(tmp_path / "out" / f"real_{name}.mcap")
    compared = []
    with RealSenseFrames.recording(src / f"{name}.db3") as frames:
        for frame in frames:  # librealsense's syncer may drop a first frameset; compare what it gives
            ours = episode.images[frame.frame_number].depth_mm
            within, mask = agreement(ours, frame.depth_mm)
            raw_within, _ = agreement(ours, np.rint(frame.aligned_depth * frame.depth_units * 1000))
            compared.append(frame.frame_number)
            print(f"{name} frame {frame.frame_number}: {within:.2%} within {WITHIN_MM} mm (depth-sensor z as "
                  f"rs.align keeps it: {raw_within:.2%}), masks agree on {mask:.2%}")
            assert within >= WITHIN_SHARE and mask >= MASK_SHARE
    assert len(compared) >= 2


def test_a_frame_source_gives_colour_intrinsics_timestamps_and_the_callers_joints(tmp_path):
    written = write_recording(tmp_path / "r.db3", SMALL, n_frames=6)
    calls = []

    def arm():
        calls.append(len(calls))
        return [0.1 * len(calls)] * 7

    with RealSenseFrames.recording(tmp_path / "r.db3", joints=arm) as frames:
        assert (frames.device_name, frames.device_serial) == (DEVICE_NAME, SERIAL)
        got = list(frames)
    assert len(got) >= 2 and len(calls) == len(got)  # the callable is read once per frame, at capture
    assert [f.index for f in got] == list(range(len(got))) and got[-1].frame_number == 5
    fx, fy, cx, cy = SMALL.colour_k
    for k, frame in enumerate(got):
        np.testing.assert_array_equal(frame.colour, written.colour[frame.frame_number])
        i = frame.intrinsics
        assert (i.width, i.height) == SMALL.colour_size
        np.testing.assert_allclose((i.fx, i.fy, i.cx, i.cy), (fx, fy, cx, cy), atol=1e-5)
        assert frame.timestamp_ms == pytest.approx(frame.frame_number * 1000.0 / 30, abs=1e-3)
        assert frame.joints == pytest.approx((0.1 * (k + 1),) * 7)
        assert frame.depth_mm.shape == (60, 80) and frame.depth_units == pytest.approx(0.001)
    with RealSenseFrames.recording(tmp_path / "r.db3", joints=[0.5] * 7) as frames:
        assert all(frame.joints == (0.5,) * 7 for frame in frames)


def test_bad_joints_and_a_missing_camera_are_one_line(tmp_path):
    write_recording(tmp_path / "r.db3", SMALL, n_frames=2)
    with RealSenseFrames.recording(tmp_path / "r.db3", joints=[0.0] * 6) as frames:
        with pytest.raises(RealSenseError, match=r"r\.db3 frame 0: joints: expected 7 finite values"):
            next(iter(frames))
    with pytest.raises(RealSenseError, match="no such recording"):
        RealSenseFrames.recording(tmp_path / "none.db3")
    with pytest.raises(RealSenseError, match="camera 000000000000: librealsense cannot open it") as raised:
        with RealSenseFrames.camera("000000000000"):  # the camera path, with no camera here
            pass
    assert "\n" not in str(raised.value)


def test_the_frame_source_module_is_light():
    code = ("import sys, lapp_data.realsense; heavy = {'pybullet', 'torch', 'pyrealsense2'} & set(sys.modules); "
            "print(sorted(heavy)); raise SystemExit(bool(heavy))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parents[2])
    assert result.returncode == 0, result.stdout + result.stderr
