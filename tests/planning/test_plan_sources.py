"""``python -m planning.plan --recording FILE --rig RIG`` and ``--realsense``: the frame from a RealSense
recording (the pure reader, as ingest_real reads it) or from librealsense (a camera's code, run on a
recording), placed by the rig's calibrated camera pose; and their bad input, one line each."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

import yaml
from scipy.spatial.transform import Rotation

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform
from lapp_data.realsense.record import RecordedDevice, record_frames
from lapp_sim.rig import load_rig
from lapp_sim.xarm7 import HOME
from planning.frame_sources import LibrealsenseFrame, RecordingFrame
from planning.plan import main
from tests.support.bags import JOINTS_TOPIC, realsense_ros_episode, ros2_episode
from tests.support.realsense import SERIAL
from tests.support.trained_models import random_rgbd_laco

DEFAULT_RIG = Path(__file__).parents[2] / "configs" / "rigs" / "xarm7_d435_table.yaml"
RIG_CAMERA_ROTATION = Rotation.from_matrix([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]) \
    * Rotation.from_euler("x", 6.0, degrees=True)
"""The test rig's camera: 0.9 m above the table's centre, looking down (x right = the base's -y), tilted 6 deg.
Not the default rig's camera, which sees the table at 30 deg from 1.5 m: there a colour pixel spans a centimetre
of depth, and librealsense's alignment (corners rounded to whole pixels) and the pure reader's differ by that."""
COLOUR = PinholeIntrinsics(width=160, height=120, fx=153.8, fy=153.9, cx=79.9, cy=59.4)
"""The rig's D435 colour stream at a quarter of its size (the rig's intrinsics are 640 x 480)."""
DEPTH = PinholeIntrinsics(width=212, height=120, fx=106.0, fy=106.2, cx=105.6, cy=59.8)
DEPTH_TO_COLOUR = np.array([[0.99996, 0.0, 0.00873, 0.015], [0.0, 1.0, 0.0, 0.0], [-0.00873, 0.0, 0.99996, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])
"""15 mm to the side and half a degree about y, as a D435's imagers are."""
TABLE_TOP, TABLE_X, TABLE_Y = -0.012, (-0.2, 1.0), (-0.8, 0.8)
BOX = ((0.45, 0.57), (-0.25, -0.13), (TABLE_TOP, 0.15))
"""A 12 x 12 x 16 cm box on the table (base frame, m): a cheez-it box, say."""
FREE = "0.6"
"""Above every probability of the random-weight model: LACO calls every state free (test_plan_command's)."""
START = [f"{v:g}" for v in HOME]
WITHIN_MM, WITHIN_SHARE = 2, 0.98


def _ours(err: str) -> list[str]:
    """stderr without the text encoder's weight-loading progress bar (sentence-transformers' own)."""
    return [line for line in err.strip().splitlines() if "Loading weights" not in line]


def ray_cast(camera_to_base: np.ndarray, k: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(z along the camera's axis, m, inf where nothing is hit; 0 none / 1 table / 2 box) per pixel."""
    v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
    ray = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1) @ camera_to_base[:3, :3].T
    origin = camera_to_base[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = (TABLE_TOP - origin[2]) / ray[..., 2]
        x, y = origin[0] + t_table * ray[..., 0], origin[1] + t_table * ray[..., 1]
        on_table = (t_table > 0) & (TABLE_X[0] <= x) & (x <= TABLE_X[1]) & (TABLE_Y[0] <= y) & (y <= TABLE_Y[1])
        near, far = np.zeros_like(u), np.full_like(u, np.inf)
        for axis, (lo, hi) in enumerate(BOX):
            a, b = (lo - origin[axis]) / ray[..., axis], (hi - origin[axis]) / ray[..., axis]
            near, far = np.maximum(near, np.minimum(a, b)), np.minimum(far, np.maximum(a, b))
    on_box = (near <= far) & (near > 0)
    z = np.where(on_box, near, np.where(on_table, t_table, np.inf))
    return z, np.where(on_box, 2, np.where(on_table, 1, 0))


def write_rig(path: Path) -> Path:
    """The default rig with the camera looking down at the table (``RIG_CAMERA_ROTATION``)."""
    rig = yaml.safe_load(DEFAULT_RIG.read_text())
    rig["camera"]["pose"] = {"translation": [0.45, 0.0, 0.9], "rotation": RIG_CAMERA_ROTATION.as_quat().tolist()}
    path.write_text(yaml.safe_dump(rig))
    return path


def scene_recording(path: Path, rig: Path, n_frames: int = 3) -> np.ndarray:
    """A ``.db3`` librealsense's recorder writes of the box on the table, seen from the rig's camera: the
    colour camera's ray-cast depth (mm) as the truth."""
    colour_to_base = load_rig(rig).camera.pose.pose().matrix()
    z, _ = ray_cast(colour_to_base @ DEPTH_TO_COLOUR, DEPTH)
    depth = np.where(np.isfinite(z), np.rint(z / 0.001), 0).astype(np.uint16)
    depth[40:46, 20:30] = 0  # a patch without readings
    truth, hit_colour = ray_cast(colour_to_base, COLOUR)
    colour = np.array([[20, 20, 20], [150, 140, 120], [200, 30, 30]], dtype=np.uint8)[hit_colour]
    colour[::7, ::5] = [90, 200, 60]  # a pattern, so a frame's pixels are its own
    device = RecordedDevice(colour=COLOUR, depth=DEPTH, depth_units=0.001, serial=SERIAL,
                            depth_to_colour=RigidTransform(rotation=DEPTH_TO_COLOUR[:3, :3],
                                                           translation=DEPTH_TO_COLOUR[:3, 3]))
    record_frames(path, device, [(colour, depth)] * n_frames)
    return np.where(np.isfinite(truth), np.rint(truth * 1000), 0).astype(np.uint16)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, Path, np.ndarray]:
    """(the ``.db3``, the rig file, the colour camera's true depth in mm)."""
    folder = tmp_path_factory.mktemp("plan_recording")
    rig = write_rig(folder / "overhead.yaml")
    path = folder / "table_box.db3"
    return path, rig, scene_recording(path, rig, n_frames=6)  # librealsense's playback may drop the first
    # framesets on a loaded machine (a fresh-clone make test beside the pipeline got none of 3); frame 7 stays past the end


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A random-weight RGB-D LACO (it measures the table plane from the frame's depth), exported."""
    return random_rgbd_laco(tmp_path_factory.mktemp("plan_sources_model"))


def agreement(ours: np.ndarray, theirs: np.ndarray) -> float:
    """Share of the pixels valid in both within ``WITHIN_MM``."""
    both = (ours > 0) & (theirs > 0)
    assert both.mean() > 0.3, "the table and the box fill much of the image"
    return float((np.abs(ours.astype(int) - theirs.astype(int))[both] <= WITHIN_MM).mean())


def test_a_recording_and_a_rig_plan_to_a_position_goal(recording, model_dir, tmp_path, capsys):
    path, rig, _ = recording
    out = tmp_path / "plan"
    code = main(["--recording", str(path), "--frame", "1", "--rig", str(rig), "--start-joints", *START,
                 "--model", str(model_dir), "--prompt", "you may push the cheez-it", "--goal-position", "0.4", "0.1",
                 "0.2", "--threshold", FREE, "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    doc = json.loads((out / "plan.json").read_text())
    assert doc["status"] == "ok" and (out / "trajectory.csv").exists() and (out / "plan.rrd").stat().st_size > 0
    frame = doc["frame"]
    assert frame["source"] == "recording" and frame["path"] == str(path) and frame["frame"] == 1
    assert frame["rig"] == str(rig) and frame["joints"] == "start joints" and frame["lacks"] == []
    assert frame["color_topic"] == "/device_0/sensor_1/Color_0/image/data/compressed"
    assert frame["depth"] == "viewer_aligned" and frame["device_serial"] == SERIAL
    np.testing.assert_allclose(doc["trajectory"]["q"][0], HOME, atol=1e-12)
    assert doc["checks"]["min_table_clearance"] >= 0.01, "the table plane is measured from the recording's depth"

    from lapp_model import load  # heavy: torch, only for the API's check of the measured table
    from planning.collision import LacoCollision
    from planning.support_plane import measured_table_height

    frame = RecordingFrame(path, 1, rig, joints=HOME).read().frame
    laco = LacoCollision.from_model(load(model_dir), frame, "cheez-it")
    assert measured_table_height(laco) == pytest.approx(TABLE_TOP, abs=0.01), "the rig's pose puts the table there"


def test_the_recorded_frame_is_librealsenses_and_the_rigs_box_is_where_its_depth_says(recording):
    path, rig, truth = recording
    calls = []

    def arm():  # as a controller's reader: called as each frameset arrives
        calls.append(len(calls))
        return HOME

    live = LibrealsenseFrame.recording(path, rig, arm).read()  # a camera's code path, on the recording
    assert calls, "the joints are read at capture"
    k = live.description["frame_number"]
    assert live.description["source"] == "recording_librealsense" and live.description["depth"] == "rs_align"
    ours = RecordingFrame(path, k, rig, joints=HOME).read().frame
    theirs = live.frame
    np.testing.assert_array_equal(ours.colour, theirs.colour)
    within = agreement(ours.depth_mm, theirs.depth_mm)
    print(f"frame {k}: {within:.2%} of the pixels valid in both within {WITHIN_MM} mm")
    assert within >= WITHIN_SHARE
    assert agreement(ours.depth_mm, truth) >= WITHIN_SHARE, "the depth in the colour camera is the scene's"
    for field in ("width", "height", "fx", "fy", "cx", "cy"):
        assert getattr(ours.camera, field) == pytest.approx(getattr(theirs.camera, field), abs=1e-4)
        assert getattr(ours.camera, field) == pytest.approx(getattr(COLOUR, field), abs=1e-4)
    rig_pose = load_rig(rig).camera.pose.pose().matrix()
    np.testing.assert_allclose(ours.camera.pose.matrix(), rig_pose, atol=1e-12)
    np.testing.assert_allclose(theirs.camera.pose.matrix(), rig_pose, atol=1e-12)
    np.testing.assert_array_equal(ours.capture_joints, HOME)
    np.testing.assert_array_equal(theirs.capture_joints, HOME)


def test_a_ros_bag_or_folder_gives_the_joints_of_its_joint_state_topic(tmp_path):
    ros1 = realsense_ros_episode(tmp_path, n_frames=3, n_states=3)
    sourced = RecordingFrame(tmp_path / "rsros.bag", 1, DEFAULT_RIG).read()
    np.testing.assert_array_equal(sourced.frame.colour, ros1["frames"][1])
    np.testing.assert_array_equal(sourced.frame.depth_mm, ros1["depth"][1])
    np.testing.assert_array_equal(sourced.frame.capture_joints, ros1["joints"][1])
    assert sourced.description["joints"].startswith(f"{JOINTS_TOPIC} message 1 (+3.000 ms")
    assert sourced.description["depth"] == "aligned_depth_to_color"
    ros2 = ros2_episode(tmp_path, "r2", "sqlite3", compressed=True, n_states=3)
    sourced = RecordingFrame(tmp_path / "r2", 2, DEFAULT_RIG, joints=HOME).read()  # the topic's joints win
    np.testing.assert_array_equal(sourced.frame.colour, ros2["frames"][2])
    np.testing.assert_array_equal(sourced.frame.capture_joints, ros2["joints"][2])
    assert sourced.frame.depth_mm is None and sourced.description["lacks"] == ["depth"]


@pytest.mark.parametrize("case, says", [
    ("no rig", "--recording: needs --rig RIG.yaml"),
    ("no start joints", ("table_box.db3: the recording has no joint states (no sensor_msgs/JointState topic): "
                         "give the arm's joints at capture with --start-joints")),
    ("frame 7", ("table_box.db3: --frame 7: /device_0/sensor_1/Color_0/image/data/compressed has 6 colour "
                 "frame(s) (0..5)")),
    ("joint topic", "table_box.db3: --joint-topic /nope: no such sensor_msgs/JointState topic"),
    ("unreadable", "junk.db3: cannot open recording: truncated or corrupt?"),
    ("missing", "nothing.db3: no such recording"),
    ("camera without joints", "--realsense: needs --start-joints"),
    ("no camera", "no RealSense camera connected (librealsense finds none)"),
    ("no such camera", "camera 000000000000: librealsense cannot open it"),
])
def test_bad_input_is_one_line_exit_1(recording, model_dir, tmp_path, capsys, case, says):
    path, rig, _ = recording
    (tmp_path / "junk.db3").write_bytes(b"not a recording\n" * 64)
    source = {"unreadable": ["--recording", str(tmp_path / "junk.db3")],
              "missing": ["--recording", str(tmp_path / "nothing.db3")],
              "frame 7": ["--recording", str(path), "--frame", "7"],
              "joint topic": ["--recording", str(path), "--joint-topic", "/nope"],
              "no camera": ["--realsense"], "camera without joints": ["--realsense"],
              "no such camera": ["--realsense", "000000000000"]}.get(case, ["--recording", str(path)])
    if case.endswith("camera"):
        import pyrealsense2 as rs  # optional SDK, importorskip'd above: is a camera connected here?

        if len(rs.context().query_devices()):
            pytest.skip("a RealSense camera is connected")
    rig = [] if case == "no rig" else ["--rig", str(rig)]
    start = [] if case in ("no start joints", "camera without joints") else ["--start-joints", *START]
    code = main([*source, *rig, *start, "--model", str(model_dir), "--prompt", "mug", "--goal-position", "0.4",
                 "0.1", "0.2", "--out", str(tmp_path / "o")])
    lines = _ours(capsys.readouterr().err)
    assert code == 1 and len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], lines
    assert not (tmp_path / "o").exists(), "nothing is written, no model loaded, for bad input"
