"""ingest_real's depth: a RealSense Viewer bag aligned into the colour camera against an independent
ray cast, stream detection, and the bad input that skips a recording (issue 12 item 3)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion
from scipy.spatial.transform import Rotation

pytest.importorskip("rosbags")

from lapp_data.episode import read_episode
from lapp_data.rosbag import RosbagSource
from pipelines import ingest_real
from tests.support.bags import (
    ROS_COLOR,
    ROS_DEPTH,
    ROS_DEPTH_INFO,
    VIEWER_COLOR,
    VIEWER_COLOR_TF,
    VIEWER_DEPTH,
    VIEWER_DEPTH_UNITS,
    VIEWER_INFO,
    Msgs,
    random_depth,
    random_frames,
    random_joints,
    realsense_ros_episode,
    viewer_depth_topics,
    viewer_episode,
    write_bag,
    write_labels,
)
from tests.support.ingest import check_episode as _check_episode


def run(src: Path, out: Path, *extra: str) -> int:
    return ingest_real.main(["--input", str(src), "--out", str(out), *extra])


def _write_csv_labels(src: Path, name: str, n_states: int = 2, **fields) -> None:
    csv = src / f"{name}.joints.csv"
    csv.write_text("".join(",".join(repr(float(v)) for v in row) + "\n" for row in random_joints(n_states)))
    write_labels(src / f"{name}.labels.yaml", joint_states={"csv": csv.name},
                 contacts=[[False, True]] * n_states, **fields)


# --- the Viewer's depth, aligned, against a ray cast that never sees the depth camera ---------

COLOUR_K = (36.0, 37.0, 19.3, 14.6)  # fx, fy, cx, cy: 40 x 30 colour
COLOUR_SIZE = (40, 30)
DEPTH_K = (46.0, 45.5, 28.1, 20.7)  # 56 x 42 depth: another size, focal length and principal point
DEPTH_SIZE = (56, 42)
UNITS = 0.0001  # 0.1 mm per unit (a D405-style setting), not the usual 1 mm
BOARD_Z, BOARD_X, BOARD_Y = 0.5, (-0.12, 0.05), (-0.06, 0.08)
"""A board facing the colour camera, 0.5 m away, in the colour camera's optical frame (m)."""
WALL_Z0, WALL_SLOPE = 1.2, 0.15
"""Behind it a wall z = 1.2 + 0.15 x (colour frame)."""


def _depth_to_colour() -> np.ndarray:
    """50 mm to the side, 6 mm down, turned 3 degrees: parallax enough to shadow the wall."""
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec(np.radians(3.0) * np.array([0.2, 0.9, -0.3]) / np.linalg.norm(
        [0.2, 0.9, -0.3])).as_matrix()
    matrix[:3, 3] = (0.05, 0.006, -0.002)
    return matrix


def _hit(origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter of the first surface hit (colour frame), and whether it is the board."""
    s_board = (BOARD_Z - origin[2]) / direction[..., 2]
    x = origin[0] + s_board * direction[..., 0]
    y = origin[1] + s_board * direction[..., 1]
    on_board = (BOARD_X[0] <= x) & (x <= BOARD_X[1]) & (BOARD_Y[0] <= y) & (y <= BOARD_Y[1]) & (s_board > 0)
    s_wall = (WALL_Z0 + WALL_SLOPE * origin[0] - origin[2]) / (direction[..., 2] - WALL_SLOPE * direction[..., 0])
    return np.where(on_board, s_board, s_wall), on_board


def _rays(k, size) -> np.ndarray:
    """Per pixel (OpenCV: pixel (r, c)'s centre at (c, r)) the ray direction with z = 1."""
    fx, fy, cx, cy = k
    cols, rows = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
    return np.stack([(cols - cx) / fx, (rows - cy) / fy, np.ones_like(cols)], axis=-1)


def _viewer_depth_image() -> np.ndarray:
    """What the depth sensor measures: z along its own axis, in 0.1 mm units."""
    d2c = _depth_to_colour()
    rays = _rays(DEPTH_K, DEPTH_SIZE)  # depth frame, z = 1
    s, _ = _hit(d2c[:3, 3], rays @ d2c[:3, :3].T)  # the same rays in the colour frame, from the depth centre
    return np.rint(s / UNITS).astype(np.uint16)  # z_depth = s, as the depth-frame ray has z = 1


def _expected_colour_depth() -> tuple[np.ndarray, np.ndarray]:
    """Depth (mm) the colour camera would see along each of its pixel rays, and the board's pixels."""
    s, on_board = _hit(np.zeros(3), _rays(COLOUR_K, COLOUR_SIZE))
    return s * 1000.0, on_board


def test_viewer_depth_is_aligned_into_the_colour_camera(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    m = Msgs(ros2=False)
    depth = _viewer_depth_image()
    # The reference stream of the extrinsic group is a third stream (as Infrared 1 can be): the
    # ingester must compose the two recorded extrinsics, not read one as depth -> colour.
    reference_to_depth = np.eye(4)
    reference_to_depth[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix()
    reference_to_depth[:3, 3] = (-0.03, 0.001, 0.0)
    colour = random_frames(2, seed=7)
    colour = [np.resize(f, (COLOUR_SIZE[1], COLOUR_SIZE[0], 3)) for f in colour]
    write_bag(src / "rig.bag", {
        **viewer_depth_topics(m, [depth, depth], DEPTH_K, _depth_to_colour(), units=UNITS,
                              reference_to_depth=reference_to_depth),
        VIEWER_COLOR: [m.librealsense_image(f, "rgb8", i=i) for i, f in enumerate(colour)],
        VIEWER_INFO: [m.camera_info(width=COLOUR_SIZE[0], height=COLOUR_SIZE[1], k=COLOUR_K, d=(0.0,) * 5)],
    })
    _write_csv_labels(src, "rig")
    assert run(src, out) == 0

    episode = read_episode(out / "real_rig.mcap")
    assert episode.producer["depth"] == "viewer_aligned"
    expected, on_board = _expected_colour_depth()
    # pixels next to the board's outline take either surface (footprints straddle it)
    edge = binary_dilation(on_board, np.ones((3, 3))) & ~binary_erosion(on_board, np.ones((3, 3)))
    for image in episode.images:
        aligned = image.depth_mm.astype(np.float64)
        assert aligned.shape == (COLOUR_SIZE[1], COLOUR_SIZE[0])
        seen = aligned > 0
        board, wall = on_board & ~edge, ~on_board & ~edge
        # the board faces both cameras; the few holes are the alignment's own (a rotated pixel's footprint
        # is spanned by two opposite corners, as librealsense does, which leaves hairline gaps between them)
        assert seen[board].mean() > 0.95
        np.testing.assert_allclose(aligned[board & seen], expected[board & seen], atol=1.0)  # fronto-parallel: to 1 mm
        # the wall slopes: a colour pixel takes the depth of the depth pixel covering its centre, at most
        # half a depth pixel (about 1.5 cm there) away along a 0.15 slope, plus rounding
        np.testing.assert_allclose(aligned[wall & seen], expected[wall & seen], atol=3.0)
        assert seen[wall].mean() > 0.8
        # where the board hides the wall from the depth camera (offset 50 mm to the side), the colour
        # camera sees wall that was never measured: no reading, not the board's depth smeared over it
        shadow = wall & ~seen
        assert shadow.sum() >= 3 and (aligned[shadow] == 0).all()


# --- which depth stream goes with which colour stream ----------------------------------------


def test_depth_stream_of_the_chosen_camera_namespace(tmp_path):
    m = Msgs(ros2=False)
    f = random_frames(1)[0]
    d = random_depth(1)[0]
    write_bag(tmp_path / "two.bag", {
        "/left/color/image_raw": [m.image(f)], "/left/color/camera_info": [m.camera_info()],
        "/left/aligned_depth_to_color/image_raw": [m.depth_image(d)],
        "/left/aligned_depth_to_color/camera_info": [m.camera_info()],
        "/right/color/image_raw": [m.image(f)], "/right/color/camera_info": [m.camera_info()],
    })
    with RosbagSource(tmp_path / "two.bag") as bag:
        left = bag.detect_depth_stream("/left/color/image_raw")
        assert (left.layout, left.topic, left.camera_info_topic) == (
            "aligned_depth_to_color", "/left/aligned_depth_to_color/image_raw",
            "/left/aligned_depth_to_color/camera_info")
        assert bag.detect_depth_stream("/right/color/image_raw") is None  # never the other camera's depth


# --- bad input: that recording is skipped, the others are written, exit 1 ---------------------


def _aligned(**kwargs):
    def make(src: Path) -> None:
        m = Msgs(ros2=False)
        depth = random_depth(3, seed=5)
        messages = kwargs.get("messages")
        realsense_ros_episode(src, "bad", depth_messages=messages(m, depth) if messages else None,
                              depth_camera_info=kwargs["info"](m) if "info" in kwargs else None)
    return make


def _viewer(**kwargs):
    return lambda src: viewer_episode(src, "bad", **kwargs)


def _pose(orientation):
    return lambda src: viewer_episode(src, "bad", camera_pose={"position": [1.2, 0.0, 1.0],
                                                               "orientation": orientation})


BAD_DEPTH = {
    "aligned depth of another size": (
        _aligned(messages=lambda m, depth: [m.depth_image(d[:, :7], i=i) for i, d in enumerate(depth)]),
        [f"bad.bag: {ROS_DEPTH} frame 0: image is 7x6 but the colour images are 8x6 ({ROS_COLOR})"]),
    "aligned camera_info of other intrinsics": (
        _aligned(info=lambda m: m.camera_info(k=(40.0, 52.0, 4.5, 3.25))),
        [(f"bad.bag: {ROS_DEPTH_INFO}: fx: 40.0 but the colour camera's /camera/color/camera_info has 50.0: "
          "aligned depth must have the colour image's size and intrinsics")]),
    "unknown depth encoding": (
        _aligned(messages=lambda m, depth: [m.depth_image(d, "8UC2", i=i) for i, d in enumerate(depth)]),
        [(f"bad.bag: {ROS_DEPTH} frame 0: encoding: unsupported depth encoding '8UC2'; expected one of "
          "16UC1, mono16, 32FC1")]),
    "a colour frame without depth": (
        _aligned(messages=lambda m, depth: [m.depth_image(d, i=i) for i, d in enumerate(depth[:2])]),
        [(f"bad.bag: {ROS_DEPTH}: no depth frame within 20 ms of {ROS_COLOR} frame 2 (the nearest, depth frame 1, "
          "is -1000.000 ms away); every colour frame needs its depth frame")]),
    "depth frames sharing a stamp": (
        _aligned(messages=lambda m, depth: [m.depth_image(d, i=0) for d in depth]),
        [f"bad.bag: {ROS_DEPTH}: header.stamp: 3 depth frames share the stamp 1700000000000000000 ns"]),
    "missing depth units": (
        _viewer(drop_topics=(VIEWER_DEPTH_UNITS,)),
        [(f"bad.bag: {VIEWER_DEPTH_UNITS}: depth units: missing (no such topic); the depth sensor's "
          f"'Depth Units' option (std_msgs/Float32) scales {VIEWER_DEPTH}")]),
    "missing extrinsic": (
        _viewer(drop_topics=(VIEWER_COLOR_TF,)),
        [("bad.bag: /device_0/sensor_1/Color_0/tf/<group>: extrinsic: expected one geometry_msgs/Transform topic, "
          "found none")]),
    "camera_pose not a rotation": (
        _pose([0.5, 0.5, 0.5, 0.0]),
        [("bad.labels.yaml: camera_pose.orientation: not a rotation: expected a unit quaternion (x, y, z, w) "
          "within 0.001 of norm 1, got [0.5, 0.5, 0.5, 0.0] (norm 0.866025)")]),
    "camera_pose not finite": (
        _pose([float("nan"), 0.0, 0.0, 1.0]),
        ["bad.labels.yaml: camera_pose.orientation[0]: must be finite, got nan"]),
}


@pytest.mark.parametrize("case", list(BAD_DEPTH))
def test_bad_depth_input_skips_that_recording_only(tmp_path, caplog, case):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    good = realsense_ros_episode(src, "good")
    make, messages = BAD_DEPTH[case]
    make(src)
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]  # nothing, not even a partial file
    summary = caplog.text.split("skipped 1 input(s) for bad input")[-1]
    for message in messages:
        assert message in summary, f"{message!r} not in {summary!r}"
    assert "1 written, 0 already done, 1 skipped" in caplog.text


def test_a_bag_without_depth_is_written_rgb_only(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    viewer_episode(src, "rgb", drop_topics=(VIEWER_DEPTH,))
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    episode = read_episode(out / "real_rgb.mcap")
    assert episode.producer["depth"] == "none" and all(i.depth_mm is None for i in episode.images)
    assert [r.getMessage() for r in caplog.records if "RGB only" in r.getMessage()] == [
        (f"rgb.bag: no depth stream for {VIEWER_COLOR} (neither aligned_depth_to_color nor a RealSense Viewer "
         "depth sensor stream); the episode is RGB only")]
