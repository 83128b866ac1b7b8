"""ingest_real reads librealsense ``.db3`` recordings (issue 26): written by librealsense itself
(``rs.software_device`` + ``rs.recorder``), beside legacy bags, and each bad one is one line."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not import (pip install pyrealsense2; it needs "
                                           "Debian's libusb-1.0-0, which `make venv` installs)")

from lapp_data.episode import read_episode
from pipelines import ingest_real
from tests.support.bags import VIEWER_COLOR, viewer_episode
from tests.support.ingest import pixels
from tests.support.realsense import (
    COLOUR_TF_TOPIC,
    COLOUR_TOPIC,
    DEPTH_TOPIC,
    DEPTH_UNITS_TOPIC,
    DEVICE_NAME,
    RAW_COLOUR_TOPIC,
    SERIAL,
    Geometry,
    copy_topic,
    drop_topic,
    edit_messages,
    write_recording,
)

SMALL = Geometry(depth_size=(64, 48), depth_k=(52.0, 52.5, 31.6, 23.2), colour_size=(80, 60),
                 colour_k=(68.0, 68.5, 40.3, 29.8), wall=(1.0, 0.05, -0.02))


def run(src: Path, out: Path, *extra: str) -> int:
    return ingest_real.main(["--input", str(src), "--out", str(out), *extra])


def labels(src: Path, name: str, **fields) -> None:
    (src / f"{name}.joints.csv").write_text("0.1,0.2,0.3,0.4,0.5,0.6,0.7\n0,0,0,0,0,0,0\n")
    extra = "".join(f"{key}: {value}\n" for key, value in fields.items())
    (src / f"{name}.labels.yaml").write_text(
        "robot: xarm7\nobjects: [{category: pringles, colour: red}]\n"
        f"joint_states: {{csv: {name}.joints.csv}}\ncontacts: [[false], [true]]\n{extra}")


def recording(src: Path, name: str, **options):
    written = write_recording(src / f"{name}.db3", SMALL, **options)
    labels(src, name)
    return written


@pytest.mark.parametrize("compress", [True, False], ids=["compressed", "raw"])
def test_a_db3_recording_becomes_an_rgbd_episode(tmp_path, compress):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    written = recording(src, "scene", compress=compress)
    assert run(src, out) == 0
    episode = read_episode(out / "real_scene.mcap")
    producer = episode.producer
    assert producer["bag"] == "scene.db3"
    assert producer["color_topic"] == (COLOUR_TOPIC if compress else RAW_COLOUR_TOPIC)
    assert producer["depth"] == "viewer_aligned"
    assert producer["depth_topic"] == (DEPTH_TOPIC if compress else DEPTH_TOPIC.rsplit("/", 1)[0])
    assert (producer["device_name"], producer["device_serial"]) == (DEVICE_NAME, SERIAL)
    assert len(episode.images) == 3
    fx, fy, cx, cy = SMALL.colour_k
    for image, colour in zip(episode.images, written.colour, strict=True):
        assert image.format == "png"
        np.testing.assert_array_equal(pixels(image), colour)  # RGB as recorded, not BGR
        cam = image.camera
        assert (cam.width, cam.height) == SMALL.colour_size
        np.testing.assert_allclose((cam.fx, cam.fy, cam.cx, cam.cy), (fx, fy, cx + 0.5, cy + 0.5), atol=1e-5)
        assert image.depth_mm.shape == (60, 80) and 0.9 < (image.depth_mm > 0).mean() < 1.0  # the holes stay
    board = episode.images[0].depth_mm[25:35, 35:44].astype(float)  # the board, seen by the colour camera
    assert np.abs(board[board > 0] - 1000 * SMALL.board[0]).max() < 15


def test_a_folder_of_db3_recordings_beside_a_legacy_bag(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    recording(src, "a")
    recording(src, "b", seed=5)
    viewer_episode(src, "legacy")
    assert run(src, out) == 0
    assert sorted(p.name for p in out.iterdir()) == ["real_a.mcap", "real_b.mcap", "real_legacy.mcap"]
    legacy = read_episode(out / "real_legacy.mcap").producer
    assert legacy["color_topic"] == VIEWER_COLOR and "device_name" not in legacy  # legacy bags: as before


def test_a_db3_without_depth_is_rgb_only_said_once(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    recording(src, "rgb", depth=False)
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    episode = read_episode(out / "real_rgb.mcap")
    assert episode.producer["depth"] == "none" and all(image.depth_mm is None for image in episode.images)
    said = [r.getMessage() for r in caplog.records if "RGB only" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith("rgb.db3: no depth stream")


def test_the_extrinsic_falls_back_to_tf_static(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    recording(src, "ref")
    shutil.copy(src / "ref.db3", src / "static.db3")
    labels(src, "static")
    for topic in (COLOUR_TF_TOPIC, "/device_0/sensor_0/Depth_0/tf/ref_1"):
        drop_topic(src / "static.db3", topic)
    assert run(src, tmp_path / "out") == 0
    ref, static = (read_episode(tmp_path / "out" / f"real_{n}.mcap") for n in ("ref", "static"))
    for a, b in zip(ref.images, static.images, strict=True):
        different = a.depth_mm.astype(int) - b.depth_mm.astype(int)
        assert (different == 0).mean() > 0.99  # the same extrinsic, printed to 6 decimals or as a quaternion


# --- bad recordings: one line each, the good one beside them still written ----------------------

def _units(value: str):
    def edit(message):
        message.data = value
        return message
    return edit


def _not_png(message):
    message.data = np.frombuffer(bytes(12) + b"RVL\x00 not a png at all", dtype=np.uint8)
    return message


def _not_a_rotation(message):
    message.data = "rotation=1.1,0,0,0,1,0,0,0,1;translation=0.01,0,0"
    return message


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


BAD = {
    "truncated": (_truncate, ["bad.db3: cannot open recording: truncated or corrupt?"]),
    "not sqlite": (lambda p: p.write_bytes(b"ROSBAG V2.0\n" + bytes(4000)),
                   ["bad.db3: cannot open recording", "not an sqlite3 database"]),
    "no colour": (None, ["bad.db3: no colour stream"]),
    "depth units 0": (lambda p: edit_messages(p, DEPTH_UNITS_TOPIC, _units("0.000000")),
                      [f"bad.db3: {DEPTH_UNITS_TOPIC}: depth units: must be positive metres per unit, got 0.0"]),
    "depth units nan": (lambda p: edit_messages(p, DEPTH_UNITS_TOPIC, _units("nan")),
                        [f"bad.db3: {DEPTH_UNITS_TOPIC}: depth units: must be positive metres per unit, got nan"]),
    "depth not png": (lambda p: edit_messages(p, DEPTH_TOPIC, _not_png),
                      [f"bad.db3: {DEPTH_TOPIC} frame 0: data: the compressedDepth payload is not a PNG"]),
    "not a rotation": (lambda p: edit_messages(p, COLOUR_TF_TOPIC, _not_a_rotation),
                       [f"bad.db3: {COLOUR_TF_TOPIC} message 0: rotation: not a rotation"]),
    "two colour streams": (lambda p: copy_topic(p, COLOUR_TOPIC, "/device_0/sensor_2/Color_0/image/data/compressed"),
                           ["bad.db3: several colour image topics", COLOUR_TOPIC]),
    "frames out of range": ("frames: [0, 7]", ["bad.labels.yaml: frames[1]: frame 7 out of range", COLOUR_TOPIC,
                                               "bad.db3 has 3 frames"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_db3_is_one_line_and_the_good_one_is_still_written(tmp_path, caplog, case):
    spoil, words = BAD[case]
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    recording(src, "good")
    recording(src, "bad", colour=case != "no colour")
    if isinstance(spoil, str):
        labels(src, "bad", **dict([spoil.split(": ", 1)]))
    elif spoil is not None:
        spoil(src / "bad.db3")
    with caplog.at_level(logging.ERROR):
        assert run(src, out) == 1
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]  # nothing of the bad one kept
    assert read_episode(out / "real_good.mcap").producer["bag"] == "good.db3"
    skipped = [r.getMessage() for r in caplog.records if r.getMessage().startswith("skipping bad.db3: ")]
    assert len(skipped) == 1
    reason = skipped[0][len("skipping bad.db3: "):]
    assert "\n" not in reason
    for word in words:
        assert word in reason
