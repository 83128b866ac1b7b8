"""ingest_real (issue 25): a rerun keeps --out exactly what --input makes, depth without a reading
is named, and one bad recording among good ones is that recording's one line only."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from lapp_data.episode import read_episode
from pipelines import ingest_real
from tests.support.bags import ROS_COLOR, ROS_DEPTH, Msgs, random_depth, realsense_ros_episode, viewer_episode
from tests.support.ingest import BAD_CASES
from tests.support.ingest import check_episode as _check_episode


def run(src: Path, out: Path, *extra: str) -> int:
    return ingest_real.main(["--input", str(src), "--out", str(out), *extra])


def messages_at(caplog, level: int) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == level]


# --- a recording deleted from --input takes its episode with it --------------------------------


def test_an_episode_whose_recording_is_gone_is_removed_on_the_rerun(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    good = realsense_ros_episode(src, "good")
    realsense_ros_episode(src, "gone")
    assert run(src, out) == 0
    assert sorted(p.name for p in out.iterdir()) == ["real_gone.mcap", "real_good.mcap"]

    (src / "gone.bag").unlink()
    (src / "gone.labels.yaml").unlink()
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0  # nothing bad in the input: the folder is only tidied
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    removals = [m for m in messages_at(caplog, logging.WARNING) if "removed" in m]
    assert removals == [(f"removed {out / 'real_gone.mcap'}: its recording gone is no longer in --input (derived "
                        "data this tool wrote; it is rebuilt if the recording comes back)")]
    assert "0 written, 1 already done, 0 skipped, 1 removed" in caplog.text


def test_a_file_ingest_real_did_not_write_is_never_removed_as_an_orphan(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    realsense_ros_episode(src, "good")
    out.mkdir()
    (out / "real_theirs.mcap").write_bytes(b"someone else's file")
    sim_like = out / "sim_00001.mcap"
    sim_like.write_bytes(b"not a real_ episode")
    with caplog.at_level(logging.WARNING):
        assert run(src, out) == 0
    assert (out / "real_theirs.mcap").read_bytes() == b"someone else's file"
    assert sim_like.read_bytes() == b"not a real_ episode"
    assert any("real_theirs.mcap: not written by ingest_real" in m and "left alone" in m
               for m in messages_at(caplog, logging.WARNING))


# --- depth frames without a reading ------------------------------------------------------------


def _nan_depth_messages(invalid_frames: set[int], n_frames: int = 3) -> list:
    """32FC1 aligned depth in metres, every pixel NaN in ``invalid_frames``."""
    m = Msgs(ros2=False)
    messages = []
    for i, d in enumerate(random_depth(n_frames, seed=7)):
        metres = (d / 1000.0).astype(np.float32)
        if i in invalid_frames:
            metres[:] = np.nan
        messages.append(m.depth_image(metres, "32FC1", i=i))
    return messages


def test_a_recording_whose_every_depth_frame_is_nan_is_refused_and_the_others_ingested(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    good = realsense_ros_episode(src, "good")
    realsense_ros_episode(src, "blind", depth_messages=_nan_depth_messages({0, 1, 2}))
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    errors = [m for m in messages_at(caplog, logging.ERROR) if m.startswith("skipping")]
    assert errors == [(f"skipping blind.bag: blind.bag: {ROS_DEPTH}: no valid depth reading in any of the 3 depth "
                      f"frame(s) matched to {ROS_COLOR} (every pixel NaN, zero or out of range); fix the depth "
                      "stream, or record without it for an RGB-only episode")]
    assert "1 written, 0 already done, 1 skipped" in caplog.text


def test_a_depth_frame_without_a_reading_is_a_warning_naming_recording_and_frame(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    realsense_ros_episode(src, "patchy", depth_messages=_nan_depth_messages({1}))
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 0
    episode = read_episode(out / "real_patchy.mcap")
    assert [bool(image.depth_mm.any()) for image in episode.images] == [True, False, True]
    assert [m for m in messages_at(caplog, logging.WARNING) if "no valid reading" in m] == [
        (f"patchy.bag: {ROS_DEPTH}: the depth of {ROS_COLOR} frame 1 has no valid reading (every pixel NaN, zero "
        "or out of range); it is stored without depth readings")]


# --- per-input isolation: good and bad recordings in one run -----------------------------------

MIXED_BAD = ("garbage bag", "unknown category", "missing label file")


def test_bad_recordings_among_good_ones_are_one_line_each_and_the_good_are_written(tmp_path, caplog):
    """Three kinds of bad recording (an unreadable bag, a bad label file, an unpaired bag) between
    two good ones: each bad one is exactly one skip line naming it, both good ones are written."""
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    goods = {name: realsense_ros_episode(src, name) for name in ("a_good", "z_good")}
    staging = tmp_path / "staging"
    for index, case in enumerate(MIXED_BAD):
        staging.mkdir()
        viewer_episode(staging, "bad", n_frames=3, n_states=4)
        BAD_CASES[case][0](staging)
        for path in staging.iterdir():  # bad.bag -> m1_bad.bag, bad.labels.yaml -> m1_bad.labels.yaml, ...
            path.rename(src / path.name.replace("bad", f"m{index}_bad", 1))
        shutil.rmtree(staging)
    # the viewer label file names its CSV: point the renamed label files at their renamed CSVs
    for labels in src.glob("m*_bad.labels.yaml"):
        labels.write_text(labels.read_text().replace("bad.joints.csv", labels.name.replace(".labels.yaml",
                                                                                              ".joints.csv")))
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    assert sorted(p.name for p in out.iterdir()) == ["real_a_good.mcap", "real_z_good.mcap"]
    for name, expected in goods.items():
        _check_episode(out / f"real_{name}.mcap", expected, ROS_COLOR)
    skips = [m for m in messages_at(caplog, logging.ERROR) if m.startswith("skipping")]
    assert len(skips) == len(MIXED_BAD) and not any("\n" in skip for skip in skips), skips
    for index in range(len(MIXED_BAD)):
        assert len([skip for skip in skips if f"m{index}_bad" in skip]) == 1, skips
    assert "2 written, 0 already done, 3 skipped" in caplog.text
