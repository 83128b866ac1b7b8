"""``make_proxy_real --format db3`` (issue 26 item 4): proxy-real recordings written by librealsense's own
recorder, played by librealsense, and ingested into the episodes the ``.bag`` of the same seed gives.

What differs between a ``.db3`` and a ``.bag`` episode of one scene, and why: the producer (the file, its
topics, ``joint_states``: the CSV instead of the bag's topic, the device's name and serial number, the
config hash); each image's capture configuration is the same home configuration, but its time offset is
0 (the CSV's ``capture_row``) instead of the bag's (the joint message stamped mid-capture); the state
times (the CSV's states have the episode's default times); the intrinsics are the bag's rounded to
float32 (librealsense's ``rs2_intrinsics``, under 1e-5 px). Colour, depth, the camera pose, the scene,
joint states and labels are equal, and so are the image times but for the bag's epoch (frame ``i`` at
``i / 30`` s: the recorder's wall-clock stamps are replaced by the frames' own,
``lapp_data.realsense.canonical``), so two runs of a seed give the same ``.db3`` bytes and episodes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import yaml

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

from lapp_data.episode import read_episode
from lapp_data.realsense import RealSenseFrames
from pipelines import ingest_real, make_proxy_real
from tests.support.ingest import pixels
from tests.support.paths import DEFAULT_RIG

WITHIN_MM, WITHIN_SHARE, MASK_SHARE = 2, 0.98, 0.97
ARGS = ["--rig", str(DEFAULT_RIG), "--scenes", "1", "--frames-per-scene", "2", "--states-per-scene", "4",
        "--test-scenes", "1", "--seed", "3"]


def same_camera(db3, bag) -> None:
    """The same camera; a ``.db3``'s intrinsics are librealsense's float32 (``rs2_intrinsics``)."""
    assert replace(db3, fx=bag.fx, fy=bag.fy, cx=bag.cx, cy=bag.cy) == bag
    np.testing.assert_allclose((db3.fx, db3.fy, db3.cx, db3.cy), (bag.fx, bag.fy, bag.cx, bag.cy), atol=1e-4)
    assert (db3.fx, db3.fy, db3.cx, db3.cy) == tuple(float(np.float32(v)) for v in (bag.fx, bag.fy, bag.cx, bag.cy))


@pytest.fixture(scope="module")
def proxies(tmp_path_factory):
    root = tmp_path_factory.mktemp("proxy")
    assert make_proxy_real.main([*ARGS, "--out", str(root / "bag")]) == 0
    for folder in ("db3", "db3_again"):
        assert make_proxy_real.main([*ARGS, "--format", "db3", "--out", str(root / folder)]) == 0
    for folder, reader in (("bag", "rosbag"), ("db3", "rosbag"), ("db3", "librealsense"), ("db3_again", "rosbag"),
                           ("db3_again", "librealsense")):
        assert ingest_real.main(["--input", str(root / folder), "--out", str(root / f"{folder}_{reader}"),
                                 "--reader", reader]) == 0
    return root


@pytest.mark.slow
def test_the_db3_folder_beside_the_bag_folder(proxies):
    names = {p.name for p in (proxies / "db3").iterdir()}
    assert names == {"proxy_00000.db3", "proxy_00000.joints.csv", "proxy_00000.labels.yaml",
                     "proxy_00000.truth.json", "make_proxy_real.json", "make_proxy_real.run.json"}
    bag, db3 = (json.loads((proxies / f / "make_proxy_real.json").read_text()) for f in ("bag", "db3"))
    assert "format" not in bag["config"] and db3["config"]["format"] == "db3"
    assert bag["config_hash"] != db3["config_hash"]
    assert (proxies / "bag" / "proxy_00000.truth.json").read_bytes() == \
        (proxies / "db3" / "proxy_00000.truth.json").read_bytes()
    bag_labels, db3_labels = (yaml.safe_load((proxies / f / "proxy_00000.labels.yaml").read_text())
                              for f in ("bag", "db3"))
    assert db3_labels.pop("joint_states") == {"csv": "proxy_00000.joints.csv", "capture_row": 0}
    assert bag_labels.pop("joint_states") == {"topic": "/xarm/joint_states"}
    assert db3_labels == bag_labels


@pytest.mark.slow
def test_librealsense_plays_a_proxy_db3(proxies):
    # librealsense plays the sensors of the recording; every frame (rs.pipeline's syncer may drop the
    # first framesets of a two-frame recording, at random: seen in CI under load)
    with RealSenseFrames.recording(proxies / "db3" / "proxy_00000.db3", every_frame=True) as frames:
        played = list(frames)
        device = (frames.device_name, frames.device_serial)
    assert len(played) == 2 and device == ("Intel RealSense D435", "000000000000")
    episode = read_episode(proxies / "bag_rosbag" / "real_proxy_00000.mcap")
    for frame in played:
        assert frame.depth_units == pytest.approx(0.001) and frame.depth_mm.any()
        np.testing.assert_array_equal(frame.colour, pixels(episode.images[frame.frame_number]))


@pytest.mark.parametrize("reader", ["rosbag", "librealsense"])
@pytest.mark.slow
def test_db3_proxy_episodes_agree_with_the_bag_ones(proxies, reader):
    bag = read_episode(proxies / "bag_rosbag" / "real_proxy_00000.mcap")
    db3 = read_episode(proxies / f"db3_{reader}" / "real_proxy_00000.mcap")
    assert replace(db3.scene, camera=bag.scene.camera) == bag.scene and db3.scene.dataset_split == "real_test"
    same_camera(db3.scene.camera, bag.scene.camera)
    np.testing.assert_array_equal(db3.joints, bag.joints)
    np.testing.assert_array_equal(db3.object_collision, bag.object_collision)
    np.testing.assert_array_equal(db3.table_collision, bag.table_collision)
    assert db3.producer["joint_states"] == "joint_states.csv proxy_00000.joints.csv"
    assert db3.producer["bag"] == "proxy_00000.db3" and db3.producer["device_serial"] == "000000000000"
    assert len(db3.images) == len(bag.images) == 2
    for k, (a, b) in enumerate(zip(bag.images, db3.images, strict=True)):
        np.testing.assert_array_equal(pixels(b), pixels(a))  # PNG both ways: lossless
        same_camera(b.camera, a.camera)
        np.testing.assert_array_equal(b.capture_joints, a.capture_joints)
        assert b.capture_time_offset_ns == 0 and a.capture_time_offset_ns != 0
        both = (a.depth_mm > 0) & (b.depth_mm > 0)
        within = float((np.abs(a.depth_mm.astype(int) - b.depth_mm.astype(int))[both] <= WITHIN_MM).mean())
        masks = float(((a.depth_mm > 0) == (b.depth_mm > 0)).mean())
        exact = float((a.depth_mm == b.depth_mm).mean())
        print(f"{reader} frame {k}: depth equal on {exact:.2%} of the pixels, {within:.2%} of those valid in "
              f"both within {WITHIN_MM} mm, masks agree on {masks:.2%}")
        assert within >= WITHIN_SHARE and masks >= MASK_SHARE and both.mean() > 0.5
        if reader == "rosbag":
            assert exact == 1.0  # the same Z16 frames, reprojected by the same code


@pytest.mark.slow
def test_two_db3_runs_of_a_seed_are_the_same_bytes_and_the_same_episodes(proxies):
    made = {folder: {p.name: p.read_bytes() for p in (proxies / folder).iterdir() if not p.name.endswith(".run.json")}
            for folder in ("db3", "db3_again")}
    assert sorted(made["db3"]) == sorted(made["db3_again"])
    assert [name for name in made["db3"] if made["db3"][name] != made["db3_again"][name]] == []
    for reader in ("rosbag", "librealsense"):
        episode = "real_proxy_00000.mcap"
        assert (proxies / f"db3_{reader}" / episode).read_bytes() == \
            (proxies / f"db3_again_{reader}" / episode).read_bytes(), reader
    images = read_episode(proxies / "db3_rosbag" / "real_proxy_00000.mcap").images
    bag_images = read_episode(proxies / "bag_rosbag" / "real_proxy_00000.mcap").images
    bag_start = bag_images[0].timestamp_ns  # the bag's clock starts at its own epoch
    assert [image.timestamp_ns for image in images] == [image.timestamp_ns - bag_start for image in bag_images] == \
        [round(i * 1e9 / 30) for i in range(2)]
