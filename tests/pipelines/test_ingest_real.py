"""Real-data ingester: ROS 1 / ROS 2 bags + label files -> episode MCAP files.

Every bag is built with the ``rosbags`` writers (no binary fixtures; ``tests/support/bags.py``):
RealSense Viewer and realsense-ros ROS 1 layouts, ROS 2 sqlite3 and ROS 2 MCAP storage.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("rosbags")

from lapp_data.episode import read_episode
from lapp_data.point_map import metres_to_depth_image
from lapp_data.real_labels import load_labels, parse_labels, read_joint_csv
from lapp_data.rosbag import BagError, RosbagSource, encode_raw_image, joint_order
from lapp_data.specs import SpecError
from lapp_sim.real_episodes import episode_seed
from pipelines import ingest_real
from tests.support.bags import (
    JOINT_STAMP_OFFSET_NS,
    JOINTS_TOPIC,
    ROS_COLOR,
    ROS_DEPTH,
    ROS_INFO,
    T0,
    VIEWER_COLOR,
    VIEWER_DEPTH,
    VIEWER_INFO,
    H,
    Msgs,
    W,
    encoded_image,
    random_frames,
    random_joints,
    realsense_ros_episode,
    ros2_episode,
    viewer_episode,
    write_bag,
    write_labels,
)
from tests.support.ingest import (
    BAD_CASES,
    check_episode as _check_episode,
    pixels as _pixels,
    truncate as _truncate,
)


def run(input_dir: Path, out_dir: Path, *extra: str) -> int:
    return ingest_real.main(["--input", str(input_dir), "--out", str(out_dir), *extra])


# --- round trips ------------------------------------------------------------------------------


def test_all_four_layouts_round_trip(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    viewer = viewer_episode(src)
    rsros = realsense_ros_episode(src)
    sqlite = ros2_episode(src, "ros2_sqlite", "sqlite3", compressed=False, depth_metres=True)
    mcap = ros2_episode(src, "ros2_mcap", "mcap", compressed=True, frames=[0, 1])

    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    assert sorted(p.name for p in out.iterdir()) == ["real_ros2_mcap.mcap", "real_ros2_sqlite.mcap",
                                                      "real_rsros.mcap", "real_viewer.mcap"]

    ep = _check_episode(out / "real_viewer.mcap", viewer, VIEWER_COLOR)
    assert ep.producer["camera_info_topic"] == VIEWER_INFO
    assert ep.producer["joint_states"] == "joint_states.csv viewer.joints.csv"
    assert not ep.table_collision.any()
    # the nominal simulator camera pose, the nominal table, HOME
    from lapp_data.scene import CameraSpec
    from lapp_sim.scene_sampler import CameraConfig
    from lapp_sim.xarm7 import HOME

    nominal = CameraConfig()
    assert ep.scene.camera.pose == CameraSpec.look_at(nominal.eye, nominal.target, nominal.vertical_fov_deg, W, H).pose
    assert ep.scene.robot.home == tuple(float(v) for v in HOME)
    assert ep.scene.table.size == (1.4, 1.6, 0.05) and ep.scene.table.pose.position == (0.35, 0.0, 0.0)
    assert ep.scene.seed == episode_seed("viewer")
    assert {k: ep.producer[k] for k in ("depth", "depth_topic", "camera_pose_source")} == \
        {"depth": "viewer_aligned", "depth_topic": VIEWER_DEPTH, "camera_pose_source": "nominal"}
    assert all(i.depth_mm.shape == (H, W) and (i.depth_mm > 0).any() for i in ep.images)
    assert all(i.capture_joints is None for i in ep.images)  # CSV joints are no time series

    ep = _check_episode(out / "real_rsros.mcap", rsros, ROS_COLOR)
    assert ep.table_collision.tolist() == [True, False, True]
    assert ep.state_timestamps_ns[0] == T0 + 4  # the bag's log time (topic offset 4)
    assert ep.images[0].timestamp_ns == T0 + 2
    assert (ep.producer["depth"], ep.producer["depth_topic"]) == ("aligned_depth_to_color", ROS_DEPTH)
    for k, image in enumerate(ep.images):  # 16UC1 millimetres pass through (row padding dropped)
        np.testing.assert_array_equal(image.depth_mm, rsros["depth"][k])
        np.testing.assert_array_equal(image.capture_joints, rsros["joints"][k].astype(np.float32))
        assert image.capture_time_offset_ns == JOINT_STAMP_OFFSET_NS

    ep = _check_episode(out / "real_ros2_sqlite.mcap", sqlite, "/camera/camera/color/image_raw")
    assert ep.producer["depth"] == "aligned_depth_to_color"
    for k, image in enumerate(ep.images):  # 32FC1 metres -> mm; nan, inf, <= 0 and > 65.535 m -> 0
        np.testing.assert_array_equal(image.depth_mm, metres_to_depth_image(sqlite["depth"][k]))
        assert image.depth_mm[0, :4].tolist() == [0, 0, 0, 0]
    # two joint states, stamped with images 0 and 1: image 2 gets the later one, 1 s before it
    assert [(i.capture_time_offset_ns, i.capture_joints.tolist()) for i in ep.images] == \
        [(0, sqlite["joints"][0].astype(np.float32).tolist()), (0, sqlite["joints"][1].astype(np.float32).tolist()),
         (-10**9, sqlite["joints"][1].astype(np.float32).tolist())]

    ep = _check_episode(out / "real_ros2_mcap.mcap", mcap, "/camera/camera/color/image_raw/compressed",
                        frame_indices=[0, 1])
    assert [i.format for i in ep.images] == ["png", "jpeg"]
    assert ep.images[1].data == bytes(mcap["images"][1].data)  # JPEG passed through byte for byte
    assert ep.producer["depth"] == "none" and "depth_topic" not in ep.producer
    assert all(i.depth_mm is None for i in ep.images)
    rgb_only = [r.getMessage() for r in caplog.records if "RGB only" in r.getMessage()]
    assert rgb_only == [("ros2_mcap: no depth stream for /camera/camera/color/image_raw/compressed (neither "
                         "aligned_depth_to_color nor a RealSense Viewer depth sensor stream); the episode is RGB only")]


def test_label_options_pose_camera_home_and_frames(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    home = [0.1, -0.5, 0.0, 0.3, 0.0, 0.8, 0.0]
    expected = viewer_episode(
        src, n_frames=4, frames=[3, 1],
        objects=[{"category": "pringles", "colour": "red", "pose": {"position": [0.4, 0.1, 0.0], "yaw": 0.5}},
                 {"category": "spam", "colour": "blue"}],
        camera_pose={"position": [1.2, 0.0, 1.0], "orientation": [0.7071, 0.0, 0.0, 0.7071]}, home=home)
    assert run(src, out) == 0
    episode = read_episode(out / "real_viewer.mcap")
    assert len(episode.images) == 2  # frames are kept in recording order
    np.testing.assert_array_equal(_pixels(episode.images[0]), expected["frames"][1])
    np.testing.assert_array_equal(_pixels(episode.images[1]), expected["frames"][3])
    pose = episode.scene.objects[0].pose
    assert pose.position == (0.4, 0.1, 0.0)
    np.testing.assert_allclose(pose.orientation, (0.0, 0.0, np.sin(0.25), np.cos(0.25)))
    assert episode.scene.objects[1].pose is None
    assert episode.producer["camera_pose_source"] == "label_file"
    cam = episode.images[0].camera.pose
    assert cam.position == (1.2, 0.0, 1.0)
    np.testing.assert_allclose(cam.orientation, (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)))
    assert episode.scene.robot.home == tuple(home)


def test_raw_encodings_and_step_padding():
    m = Msgs(ros2=False)
    pixels = random_frames(1, seed=5)[0]
    for encoding in ("rgb8", "bgr8", "rgba8", "bgra8"):
        data, w, h = encode_raw_image(m.image(pixels, encoding, pad=7), "x")
        assert (w, h) == (W, H)
        np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), pixels)
    data, _, _ = encode_raw_image(m.image(pixels, "mono8", pad=1), "x")
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), pixels[:, :, 0])
    with pytest.raises(BagError, match="encoding: unsupported 'yuv422'"):
        encode_raw_image(m.image(pixels, "yuv422"), "scene.bag: /c frame 0")
    bad = m.image(pixels, "rgb8")
    bad.data = bad.data[:-3]
    with pytest.raises(BagError, match="data: expected step x height"):
        encode_raw_image(bad, "x")


def test_joint_order():
    assert joint_order([f"joint{i}" for i in (7, 6, 5, 4, 3, 2, 1)], "x") == [6, 5, 4, 3, 2, 1, 0]
    assert joint_order([f"xarm7_joint{i}" for i in range(1, 8)] + ["gripper"], "x") == list(range(7))
    with pytest.raises(BagError, match="missing joint.*joint7"):
        joint_order([f"joint{i}" for i in range(1, 7)], "x")


def test_color_topic_detection_ignores_depth_and_infrared(tmp_path):
    m = Msgs(ros2=False)
    f = random_frames(1)[0]
    write_bag(tmp_path / "a.bag", {
        VIEWER_DEPTH: [m.image(f, "16UC1")], "/device_0/sensor_0/Infrared_1/image/data": [m.image(f, "mono8")],
        VIEWER_COLOR: [m.image(f)], VIEWER_INFO: [m.camera_info()]})
    with RosbagSource(tmp_path / "a.bag") as bag:
        assert bag.detect_color_topic() == VIEWER_COLOR
        assert bag.detect_camera_info_topic(VIEWER_COLOR) == VIEWER_INFO
    write_bag(tmp_path / "b.bag", {ROS_COLOR: [m.image(f)],
                                   ROS_COLOR + "/compressed": [m.compressed(encoded_image(f, "PNG"), "png")],
                                   ROS_INFO: [m.camera_info()]})
    with RosbagSource(tmp_path / "b.bag") as bag:
        assert bag.detect_color_topic() == ROS_COLOR
        assert bag.detect_camera_info_topic(ROS_COLOR + "/compressed") == ROS_INFO


def test_ros2_bag_without_stored_definitions(tmp_path):
    """Humble-era rosbag2 sqlite3 bags store no message definitions: the standard ones are used."""
    import sqlite3

    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    expected = ros2_episode(src, "old", "sqlite3", compressed=False)
    (db,) = (src / "old").glob("*.db3")
    with sqlite3.connect(db) as connection:
        connection.execute("DELETE FROM message_definitions")
    assert run(src, out) == 0
    _check_episode(out / "real_old.mcap", expected, "/camera/camera/color/image_raw")


def test_joint_csv_with_and_without_header(tmp_path):
    q = random_joints(3)
    plain = tmp_path / "plain.csv"
    plain.write_text("".join(",".join(str(v) for v in row) + "\n" for row in q) + "\n")
    joints, where = read_joint_csv(plain, "x.labels.yaml")
    np.testing.assert_array_equal(joints, q)
    assert where[2] == "plain.csv: row 2 (line 3)"
    shuffled = tmp_path / "shuffled.csv"
    order = [6, 0, 1, 2, 3, 4, 5]
    shuffled.write_text(",".join(f"joint{j + 1}" for j in order) + "\n"
                        + "".join(",".join(str(row[j]) for j in order) + "\n" for row in q))
    joints, _ = read_joint_csv(shuffled, "x.labels.yaml")
    np.testing.assert_array_equal(joints, q)
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c,d,e,f,g\n" + ",".join("0" * 7) + "\n")
    with pytest.raises(SpecError, match="bad.csv: header \\(line 1\\): name: missing joint"):
        read_joint_csv(bad, "x.labels.yaml")
    word = tmp_path / "word.csv"
    word.write_text("0,0,0,0,0,0,0\n0,0,zero,0,0,0,0\n")
    with pytest.raises(SpecError, match=r"word.csv: row 1 \(line 2\): joint3: not a number: 'zero'"):
        read_joint_csv(word, "x.labels.yaml")


def test_make_real_episode_without_the_command_line(tmp_path):
    """The library call the CLI wraps: one recording, any producer, no discovery or resume."""
    from lapp_sim.real_episodes import RealEpisodeConfig, Recording, make_real_episode

    expected = realsense_ros_episode(tmp_path)
    recording = Recording("rsros", tmp_path / "rsros.bag", tmp_path / "rsros.labels.yaml")
    producer = {"version": "0.0.0", "stage": "notebook", "config_hash": "by hand"}
    result = make_real_episode(recording, tmp_path / "out" / "one.mcap", RealEpisodeConfig(), producer)
    assert (result.path, result.n_frames, result.n_states) == (tmp_path / "out" / "one.mcap", 3, 3)
    ep = read_episode(result.path)
    assert {k: ep.producer[k] for k in ("stage", "config_hash", "bag", "color_topic", "bag_frames")} == \
        {"stage": "notebook", "config_hash": "by hand", "bag": "rsros.bag", "color_topic": ROS_COLOR,
         "bag_frames": "3"}
    assert ep.scene.seed == episode_seed("rsros")
    np.testing.assert_allclose(ep.joints, expected["joints"].astype(np.float32))
    assert ep.table_collision.tolist() == [True, False, True]


def test_joint_names_are_defined_once():
    from lapp_data.episode import schema
    from lapp_data.rosbag import codecs
    from lapp_sim import xarm7

    assert xarm7.JOINT_NAMES is schema.JOINT_NAMES and codecs.JOINT_NAMES is schema.JOINT_NAMES


# --- --color-topic, resume --------------------------------------------------------------------


def test_color_topic_override(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    m = Msgs(ros2=False)
    left, right = random_frames(2, seed=40), random_frames(2, seed=41)
    joints = random_joints(1)
    write_bag(src / "stereo.bag", {
        "/left/color/image_raw": [m.image(f) for f in left], "/left/color/camera_info": [m.camera_info()],
        "/right/color/image_raw": [m.image(f) for f in right], "/right/color/camera_info": [m.camera_info()],
        JOINTS_TOPIC: [m.joint_state(joints[0])]})
    write_labels(src / "stereo.labels.yaml", joint_states={"topic": JOINTS_TOPIC}, contacts=[[True, False]])

    with caplog.at_level(logging.ERROR):
        assert run(src, out) == 1
    assert "several colour image topics" in caplog.text and "--color-topic" in caplog.text
    assert not (out / "real_stereo.mcap").exists()

    assert run(src, out, "--color-topic", "/right/color/image_raw") == 0
    episode = read_episode(out / "real_stereo.mcap")
    assert episode.producer["color_topic"] == "/right/color/image_raw"
    assert episode.producer["camera_info_topic"] == "/right/color/camera_info"
    for image, pixels in zip(episode.images, right, strict=True):
        np.testing.assert_array_equal(_pixels(image), pixels)

    caplog.clear()
    with caplog.at_level(logging.ERROR):
        assert run(src, out, "--color-topic", "/nope", "--force") == 1
    assert "stereo.bag: --color-topic /nope: no such topic" in caplog.text
    # the earlier episode was made with another --color-topic: not what this run asked for, so it
    # is removed rather than left for build_shards (tests/pipelines/test_ingest_real_reliability.py)
    assert "its stale earlier episode real_stereo.mcap was removed" in caplog.text
    assert not (out / "real_stereo.mcap").exists()


def test_resume_skips_finished_episodes(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    viewer_episode(src)
    realsense_ros_episode(src)
    assert run(src, out) == 0
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}

    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    assert "0 written, 2 already done, 0 skipped" in caplog.text
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == stamps

    # an incomplete output, and an edited label file, are redone; --force redoes everything
    (out / "real_rsros.mcap").write_bytes(b"partial")
    labels = src / "viewer.labels.yaml"
    labels.write_text(labels.read_text().replace("colour: blue", "colour: gray"))
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    assert "2 written, 0 already done" in caplog.text
    assert read_episode(out / "real_viewer.mcap").scene.objects[1].colour == "gray"
    read_episode(out / "real_rsros.mcap")
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert run(src, out, "--force") == 0
    assert "2 written, 0 already done" in caplog.text


def test_stale_partial_file_is_removed(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    out.mkdir()
    viewer_episode(src)
    dead = out / "real_viewer.mcap.partial-999999999"
    dead.write_bytes(b"junk")
    assert run(src, out) == 0
    assert not dead.exists()


# --- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_skips_that_episode_only(tmp_path, caplog, case):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    viewer_episode(src, "bad", n_frames=3, n_states=4)
    good = realsense_ros_episode(src, "good")
    edit, messages = BAD_CASES[case]
    edit(src)

    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]  # nothing at all for the bad one
    summary = caplog.text.split("skipped 1 input(s) for bad input")[-1]
    for message in messages:
        assert message in summary, f"{message!r} not in {summary!r}"
    assert "1 written, 0 already done, 1 skipped" in caplog.text


def test_ros2_truncated_storage_and_orphan_label(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    ros2_episode(src, "cut", "mcap", compressed=True)
    (mcap_file,) = (src / "cut").glob("*.mcap")
    _truncate(mcap_file, 0.6)
    sqlite = ros2_episode(src, "fine", "sqlite3", compressed=False)
    write_labels(src / "orphan.labels.yaml", joint_states={"topic": "/j"}, contacts=[[True, True]])

    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    _check_episode(out / "real_fine.mcap", sqlite, "/camera/camera/color/image_raw")
    assert not (out / "real_cut.mcap").exists()
    summary = caplog.text.split("skipped 2 input(s)")[-1]
    assert "cut: " in summary and "corrupt" in summary
    assert "orphan.labels.yaml: no recording orphan.bag or ROS 2 bag folder orphan/" in summary


def test_camera_info_size_must_match_frames(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    m = Msgs(ros2=False)
    write_bag(src / "odd.bag", {ROS_COLOR: [m.image(f) for f in random_frames(2)],
                                ROS_INFO: [m.camera_info(width=640, height=480)],
                                JOINTS_TOPIC: [m.joint_state(random_joints(1)[0])]})
    write_labels(src / "odd.labels.yaml", joint_states={"topic": JOINTS_TOPIC}, contacts=[[True, False]])
    with caplog.at_level(logging.ERROR):
        assert run(src, out) == 1
    assert f"odd.bag: {ROS_COLOR} frame 0: image is 8x6 but {ROS_INFO} says 640x480" in caplog.text
    assert not out.exists() or not list(out.iterdir())


# --- the label file on its own ----------------------------------------------------------------


def test_label_loader_messages(tmp_path):
    path = write_labels(tmp_path / "scene_03.labels.yaml", joint_states={"csv": "scene_03.joints.csv"},
                        contacts=[[False, True], [True, True], [False, True, True]])
    with pytest.raises(SpecError, match=r"^scene_03\.labels\.yaml: contacts\[2\]: expected 2 flags \(one per object\), "
                                        r"got 3$"):
        load_labels(path)
    ok = parse_labels({"robot": "xarm7", "objects": [{"category": "spam", "colour": "red"}],
                       "joint_states": {"topic": "/j"}, "contacts": [[True], [False]], "table_contacts": [False, True]},
                      "x.labels.yaml")
    assert ok.frames == "all" and ok.num_states == 2 and ok.table_flags() == (False, True)
    with pytest.raises(SpecError, match=r"x\.labels\.yaml: joint_states\.topic/csv: expected exactly one"):
        parse_labels({"robot": "xarm7", "objects": [{"category": "spam", "colour": "red"}],
                      "joint_states": {"topic": "/j", "csv": "a.csv"}, "contacts": [[True]]}, "x.labels.yaml")
    with pytest.raises(SpecError, match=r"x\.labels\.yaml: home\[2\]: must be finite"):
        parse_labels({"robot": "xarm7", "objects": [{"category": "spam", "colour": "red"}],
                      "joint_states": {"topic": "/j"}, "contacts": [[True]], "home": [0, 0, float("nan"), 0, 0, 0, 0]},
                     "x.labels.yaml")


def test_label_split_pins_the_dataset_split(tmp_path):
    """``split:`` in a label file decides the recording's dataset split; without it, the hash does."""
    import json

    from lapp_data.scene import SceneSpec
    from lapp_data.shards import SplitConfig, assign_split
    from pipelines import build_shards

    src, out, shards = tmp_path / "in", tmp_path / "episodes", tmp_path / "shards"
    src.mkdir()
    viewer_episode(src, name="held_out", split="test")
    viewer_episode(src, name="checked", split="val")
    viewer_episode(src, name="free")
    assert run(src, out) == 0
    held_out = read_episode(out / "real_held_out.mcap").scene
    assert held_out.dataset_split == "real_test"
    free = read_episode(out / "real_free.mcap").scene
    assert free.dataset_split is None and "dataset_split" not in free.to_dict()  # unset: not written
    assert SceneSpec.from_json(held_out.to_json()) == held_out
    assert build_shards.main(["--episodes", str(out), "--out", str(shards)]) == 0
    counts = json.loads((shards / "manifest.json").read_text())["counts"]["scenes"]
    hashed = assign_split("real_free", "real", "real", SplitConfig())
    expected = {"real_test": 1, "real_val": 1}
    expected[hashed] = expected.get(hashed, 0) + 1
    assert counts == expected
    with pytest.raises(ValueError, match="twin_test.*real_train, real_val, real_test"):
        assign_split("real_x", "real", "real", SplitConfig(), "twin_test")
    with pytest.raises(ValueError, match="test_unseen_class"):
        assign_split("sim_x", "unseen_class", "sim", SplitConfig(), "test")


def test_label_split_must_be_a_known_split(tmp_path):
    path = write_labels(tmp_path / "x.labels.yaml", joint_states={"topic": "/j"}, contacts=[[False, False]],
                        split="holdout")
    with pytest.raises(SpecError, match=r"x.labels.yaml: split"):
        load_labels(path)


@pytest.mark.parametrize("text", ["contacts: !!float ;\n", "contacts: " + "1" * 5000 + "\n", "\x00",
                                  "contacts: &a [1, *a]\n", "contacts: [[[[" * 30 + "]]]]" * 30 + "\n"],
                         ids=["a bad float", "an integer of 5000 digits", "a NUL", "a list inside itself", "deep"])
def test_a_label_file_pyyaml_fails_on_still_has_a_config_hash(tmp_path, text):
    """The resume hash parses the label bytes as load_labels does (bounded): a label file PyYAML's constructors
    fail on (ValueError, not YAMLError) was a traceback there, before its episode could fail properly (issue 25)."""
    from lapp_sim.real_episodes import RealEpisodeConfig, Recording

    labels = tmp_path / "rec.labels.yaml"
    labels.write_text(text)
    recording = Recording(name="rec", bag=tmp_path / "rec.bag", labels=labels)
    digest = ingest_real.episode_config_hash(recording, RealEpisodeConfig())
    labels.write_text(text + "# edited\n")
    assert len(digest) == 64 and ingest_real.episode_config_hash(recording, RealEpisodeConfig()) != digest
