"""``ingest_real --reader librealsense`` (issue 26 item 2): a recording librealsense writes, ingested
by the pure reader and by librealsense, gives the same episode within the readers' agreement; the
option enters the config hash only when used; what librealsense cannot open is one line."""

from __future__ import annotations

import hashlib
import logging

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

from lapp_data.episode import read_episode
from pipelines import ingest_real
from pipelines.common import config_hash
from tests.support.bags import viewer_episode
from tests.support.ingest import pixels
from tests.support.realsense import DEVICE_NAME, GEOMETRIES, SERIAL, write_recording

WITHIN_MM, WITHIN_SHARE, MASK_SHARE = 2, 0.98, 0.97
JOINTS = "0.1,0.2,0.3,0.4,0.5,0.6,0.7\n0,0,0,0,0,0,0\n0,0.5,0,1,0,0.5,0\n"


def labels(src, name, joint_states=None, **fields):
    (src / f"{name}.joints.csv").write_text(JOINTS)
    joint_states = joint_states or f"{{csv: {name}.joints.csv, capture_row: 0}}"
    extra = "".join(f"{key}: {value}\n" for key, value in fields.items())
    (src / f"{name}.labels.yaml").write_text(
        "robot: xarm7\nobjects: [{category: pringles, colour: red}, {category: spam, colour: blue}]\n"
        f"joint_states: {joint_states}\ncontacts: [[false, false], [true, false], [false, true]]\n{extra}")


def run(src, out, *extra):
    return ingest_real.main(["--input", str(src), "--out", str(out), *extra])


def test_both_readers_make_the_same_episode_of_a_db3(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    written = write_recording(src / "scene.db3", GEOMETRIES["d435_like"], n_frames=4)
    labels(src, "scene")
    assert run(src, tmp_path / "pure") == 0
    assert run(src, tmp_path / "rs", "--reader", "librealsense") == 0
    pure, ours = (read_episode(tmp_path / d / "real_scene.mcap") for d in ("pure", "rs"))
    assert "reader" not in pure.producer and pure.producer["depth"] == "viewer_aligned"
    assert ours.producer["reader"] == "librealsense" and ours.producer["depth"] == "rs_align"
    assert (ours.producer["device_name"], ours.producer["device_serial"]) == (DEVICE_NAME, SERIAL)
    assert ours.producer["bag_frames"] == pure.producer["bag_frames"] == "4"
    assert ours.scene == pure.scene  # labels, the camera (pose and intrinsics), the nominal rest
    np.testing.assert_array_equal(ours.joints, pure.joints)
    np.testing.assert_array_equal(ours.object_collision, pure.object_collision)
    assert len(ours.images) == len(pure.images) == 4  # every frame: none dropped by a syncer
    for k, (a, b) in enumerate(zip(pure.images, ours.images, strict=True)):
        np.testing.assert_array_equal(pixels(b), written.colour[k])
        np.testing.assert_array_equal(pixels(a), pixels(b))
        assert a.camera == b.camera
        np.testing.assert_allclose(a.capture_joints, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], atol=1e-7)  # float32
        np.testing.assert_array_equal(b.capture_joints, a.capture_joints)
        assert a.capture_time_offset_ns == b.capture_time_offset_ns == 0
        both = (a.depth_mm > 0) & (b.depth_mm > 0)
        within = float((np.abs(a.depth_mm.astype(int) - b.depth_mm.astype(int))[both] <= WITHIN_MM).mean())
        masks = float(((a.depth_mm > 0) == (b.depth_mm > 0)).mean())
        print(f"frame {k}: {within:.2%} of the pixels valid in both within {WITHIN_MM} mm, masks agree on {masks:.2%}")
        assert within >= WITHIN_SHARE and masks >= MASK_SHARE and both.mean() > 0.8


def test_the_reader_enters_the_config_hash_only_when_used(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_recording(src / "scene.db3", GEOMETRIES["d435_like"], n_frames=2)
    labels(src, "scene", frames="[1]")
    assert run(src, tmp_path / "pure") == 0
    label_bytes = (src / "scene.labels.yaml").read_bytes()
    legacy = config_hash({"stage": "ingest_real", "episode": "scene", "options": {
        "color_topic": None, "camera_info_topic": None, "depth_tolerance_ms": 20.0},
        "labels_sha256": hashlib.sha256(label_bytes).hexdigest(),
        "joints_csv_sha256": hashlib.sha256(JOINTS.encode()).hexdigest()})
    assert read_episode(tmp_path / "pure" / "real_scene.mcap").producer["config_hash"] == legacy
    out = tmp_path / "pure"  # the same folder: another reader's episode is another config, redone
    assert run(src, out, "--reader", "librealsense") == 0
    episode = read_episode(out / "real_scene.mcap")
    assert episode.producer["reader"] == "librealsense" and episode.producer["config_hash"] != legacy
    assert len(episode.images) == 1  # frames: [1], the second colour frame of the recording


def test_what_librealsense_cannot_read_is_one_line(tmp_path, caplog):
    src = tmp_path / "in"
    src.mkdir()
    viewer_episode(src, "legacy")  # a ROS 1 bag written by rosbags, not by librealsense
    write_recording(src / "topic.db3", GEOMETRIES["d435_like"], n_frames=2)
    labels(src, "topic", joint_states="{topic: /xarm/joint_states}")
    write_recording(src / "good.db3", GEOMETRIES["d435_like"], n_frames=2)
    labels(src, "good")
    with caplog.at_level(logging.ERROR):
        assert run(src, tmp_path / "out", "--reader", "librealsense") == 1
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["real_good.mcap"]
    skipped = {r.getMessage().split(":", 1)[0]: r.getMessage() for r in caplog.records
               if r.getMessage().startswith("skipping ")}
    assert set(skipped) == {"skipping legacy.bag", "skipping topic.db3"}
    assert all("\n" not in line for line in skipped.values())
    assert "legacy.bag: librealsense cannot open it" in skipped["skipping legacy.bag"]
    assert "/file_version" in skipped["skipping legacy.bag"]
    assert "topic.labels.yaml: joint_states.topic: the librealsense reader reads no joint-state topic" in \
        skipped["skipping topic.db3"]


def test_topic_options_are_for_the_pure_reader(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        run(tmp_path / "in", tmp_path / "out", "--reader", "librealsense", "--color-topic", "/x")
    assert exit_info.value.code == 2 and "only with --reader rosbag" in capsys.readouterr().err


def test_a_capture_row_beyond_the_csv_is_one_line(tmp_path, caplog):
    src = tmp_path / "in"
    src.mkdir()
    write_recording(src / "scene.db3", GEOMETRIES["d435_like"], n_frames=2)
    labels(src, "scene", joint_states="{csv: scene.joints.csv, capture_row: 3}")
    with caplog.at_level(logging.ERROR):
        assert run(src, tmp_path / "out") == 1
    assert any("scene.labels.yaml: joint_states.capture_row: row 3, but scene.joints.csv has 3 row(s)"
               in r.getMessage() for r in caplog.records)


def test_two_recordings_of_the_same_frames_make_the_same_librealsense_episode(tmp_path):
    """librealsense's recorder logs wall-clock times (no two ``.db3`` files of the same frames are alike);
    the librealsense reader uses only the frames and their own timestamps, so the episodes are the same bytes."""
    episodes = []
    for run_name in ("a", "b"):
        src = tmp_path / run_name
        src.mkdir()
        write_recording(src / "scene.db3", GEOMETRIES["d435_like"], n_frames=3)
        labels(src, "scene")
        assert run(src, tmp_path / f"{run_name}_out", "--reader", "librealsense") == 0
        episodes.append((tmp_path / f"{run_name}_out" / "real_scene.mcap").read_bytes())
    assert (tmp_path / "a" / "scene.db3").read_bytes() != (tmp_path / "b" / "scene.db3").read_bytes()
    assert episodes[0] == episodes[1]
