"""ingest_real under bad input, kills and concurrent runs (issue 10: defects 9, 13, 15).

- A recording skipped for bad input keeps no stale episode that ``build_shards`` would use.
- ``joint_states.csv`` is confined to the label file's folder (no absolute path, no ``..``,
  no symlink out).
- A bad ``--out`` is one line and exit 1 before any recording is read.
- SIGKILL at a random point, then a rerun: byte-identical to an uninterrupted run, nothing left;
  two runs into one ``--out`` at once both succeed with the same result.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rosbags")

from lapp_sim.real_episodes import RealEpisodeConfig
from pipelines import ingest_real
from pipelines.build_shards import find_episodes
from tests.support.killing import ENV, kill_at_random_point, leftovers, run_stage, stage, tree_digest
from tests.support.bags import ROS_COLOR, realsense_ros_episode, ros2_episode, viewer_episode
from tests.support.ingest import BAD_CASES, check_episode as _check_episode

KILL_SEEDS = (0, 1, 2, 3)
KILL_FRAMES = 60
"""Frames per recording in the kill tests: enough that an episode's ``.partial-`` file lives
long enough to be seen and killed, few enough that a run takes about a second."""
KILL_MAX_DELAY_S = 0.15


def run(src: Path, out: Path, *extra: str) -> int:
    return ingest_real.main(["--input", str(src), "--out", str(out), *extra])


def episodes_build_shards_would_read(out: Path) -> list[str]:
    return [scene_id for _, scene_id, _ in find_episodes([out])]


def bad_and_good(src: Path) -> dict:
    """``bad`` (a viewer recording, joints from a CSV) to break later, and ``good`` beside it."""
    src.mkdir()
    viewer_episode(src, "bad", n_frames=3, n_states=4)
    return realsense_ros_episode(src, "good")


# --- defect 9: no stale episode for a skipped recording ---------------------------------------

STALE_CASES = ["unknown category", "too few contact rows", "typo field", "not yaml", "nan joint in csv",
               "missing csv", "nan joint in bag", "missing label file"]
"""BAD_CASES that change the recording's label file or joint CSV after it was ingested (a bag
edited in place is not hashed: recordings are never edited, see ``episode_config_hash``)."""


@pytest.mark.parametrize("case", STALE_CASES)
def test_skipped_recording_leaves_no_stale_episode(tmp_path, caplog, case):
    src, out = tmp_path / "in", tmp_path / "out"
    good = bad_and_good(src)
    assert run(src, out) == 0
    assert episodes_build_shards_would_read(out) == ["real_bad", "real_good"]

    edit, messages = BAD_CASES[case]
    edit(src)
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    assert episodes_build_shards_would_read(out) == ["real_good"]
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    assert "removed" in caplog.text and "derived data this tool wrote" in caplog.text
    summary = caplog.text.split("skipped 1 input(s) for bad input")[-1]
    assert "its stale earlier episode real_bad.mcap was removed" in summary
    assert all(message in summary for message in messages)


def test_failed_forced_redo_keeps_an_episode_of_the_same_labels(tmp_path, caplog):
    """Made from these labels and options, the episode is current (a plain rerun calls it done):
    a ``--force`` redo that fails on the (unhashed) bag keeps it."""
    src, out = tmp_path / "in", tmp_path / "out"
    bad_and_good(src)
    assert run(src, out) == 0
    before = tree_digest(out)
    (src / "bad.bag").write_bytes(os.urandom(3000))
    with caplog.at_level(logging.INFO):
        assert run(src, out, "--force") == 1
    assert tree_digest(out) == before
    assert "the earlier real_bad.mcap, made from these same labels and options, is kept" in caplog.text


def test_a_file_this_stage_did_not_write_is_left_alone(tmp_path, caplog):
    src, out = tmp_path / "in", tmp_path / "out"
    bad_and_good(src)
    BAD_CASES["unknown category"][0](src)
    out.mkdir()
    foreign = out / "real_bad.mcap"
    foreign.write_bytes(b"someone else's file")
    with caplog.at_level(logging.WARNING):
        assert run(src, out) == 1
    assert foreign.read_bytes() == b"someone else's file"
    assert "real_bad.mcap was not written by ingest_real" in caplog.text


# --- defect 13: joint_states.csv stays beside its label file ----------------------------------


def _outside_csv(tmp_path: Path, src: Path) -> Path:
    """A valid joint CSV outside the input folder (a copy of the one the label file names)."""
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    return Path(shutil.copy(src / "bad.joints.csv", outside / "joints.csv"))


def _absolute(tmp_path, src):
    return str(_outside_csv(tmp_path, src))


def _dot_dot(tmp_path, src):
    _outside_csv(tmp_path, src)
    return "../elsewhere/joints.csv"


def _dot_dot_back_inside(tmp_path, src):
    return "../in/bad.joints.csv"


def _symlinked_file(tmp_path, src):
    (src / "link.csv").symlink_to(_outside_csv(tmp_path, src))
    return "link.csv"


def _symlinked_folder(tmp_path, src):
    (src / "linked").symlink_to(_outside_csv(tmp_path, src).parent, target_is_directory=True)
    return "linked/joints.csv"


ESCAPES = {
    "absolute path": (_absolute, "absolute path"),
    "../ outside": (_dot_dot, "a path with '..'"),
    "../ back inside": (_dot_dot_back_inside, "a path with '..'"),
    "symlinked file outside": (_symlinked_file, "outside the label file's folder"),
    "symlinked folder outside": (_symlinked_folder, "outside the label file's folder"),
}


def _point_csv_at(src: Path, name: str) -> None:
    path = src / "bad.labels.yaml"
    data = yaml.safe_load(path.read_text())
    data["joint_states"] = {"csv": name}
    path.write_text(yaml.safe_dump(data))


@pytest.mark.parametrize("case", list(ESCAPES))
def test_joint_csv_outside_the_label_folder_is_refused(tmp_path, caplog, case):
    src, out = tmp_path / "in", tmp_path / "out"
    good = bad_and_good(src)
    make, why = ESCAPES[case]
    name = make(tmp_path, src)
    _point_csv_at(src, name)
    with caplog.at_level(logging.INFO):
        assert run(src, out) == 1
    assert sorted(p.name for p in out.iterdir()) == ["real_good.mcap"]
    _check_episode(out / "real_good.mcap", good, ROS_COLOR)
    summary = caplog.text.split("skipped 1 input(s) for bad input")[-1]
    assert "bad.labels.yaml: joint_states.csv: " in summary and why in summary, summary


def test_the_config_hash_never_reads_a_csv_outside(tmp_path):
    src = tmp_path / "in"
    bad_and_good(src)
    outside = _outside_csv(tmp_path, src)
    _point_csv_at(src, str(outside))
    (recording,) = [r for r in ingest_real.discover(src)[0] if r.name == "bad"]
    before = ingest_real.episode_config_hash(recording, RealEpisodeConfig())
    outside.write_text("changed\n")
    assert ingest_real.episode_config_hash(recording, RealEpisodeConfig()) == before


@pytest.mark.parametrize("layout", ["subfolder", "symlink inside"])
def test_joint_csv_in_a_subfolder_or_linked_inside_is_accepted(tmp_path, layout):
    src, out = tmp_path / "in", tmp_path / "out"
    bad_and_good(src)
    if layout == "subfolder":
        (src / "joints").mkdir()
        (src / "bad.joints.csv").rename(src / "joints" / "bad.joints.csv")
        _point_csv_at(src, "joints/bad.joints.csv")
    else:
        (src / "alias.csv").symlink_to("bad.joints.csv")
        _point_csv_at(src, "alias.csv")
    assert run(src, out) == 0
    assert episodes_build_shards_would_read(out) == ["real_bad", "real_good"]


# --- defect 15: a bad --out is one line, before any recording is read -------------------------


def _out_is_a_file(tmp_path: Path) -> Path:
    path = tmp_path / "taken"
    path.write_text("not a folder\n")
    return path


def _out_below_a_file(tmp_path: Path) -> Path:
    return _out_is_a_file(tmp_path) / "episodes"


def _out_unwritable(tmp_path: Path) -> Path:
    path = tmp_path / "locked"
    path.mkdir()
    path.chmod(0o555)
    return path


BAD_OUTS = {
    "an existing file": (_out_is_a_file, "exists and is not a folder"),
    "below a file": (_out_below_a_file, "cannot create the folder"),
    "unwritable folder": (_out_unwritable, "the folder is not writable"),
}


@pytest.mark.parametrize("case", list(BAD_OUTS))
def test_bad_out_is_one_line_before_any_recording_is_read(tmp_path, case):
    if case == "unwritable folder" and os.geteuid() == 0:
        pytest.skip("root writes into a 0555 folder")
    src = tmp_path / "in"
    bad_and_good(src)
    make, why = BAD_OUTS[case]
    out = make(tmp_path)
    before = tree_digest(tmp_path)
    result = run_stage(stage("pipelines.ingest_real", "--input", src, "--out", out))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr  # no "skipping ..." per recording, no traceback
    assert lines[0].startswith(f"error: --out {out}: {why}")
    assert tree_digest(tmp_path) == before


# --- kills and concurrent runs ----------------------------------------------------------------


@pytest.fixture(scope="module")
def kill_inputs(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """Three recordings (ROS 1 viewer + CSV, ROS 1 realsense-ros, ROS 2 sqlite3) and the digest
    of their uninterrupted ingest."""
    root = tmp_path_factory.mktemp("ingest_kill")
    src = root / "in"
    src.mkdir()
    viewer_episode(src, n_frames=KILL_FRAMES)
    realsense_ros_episode(src, n_frames=KILL_FRAMES)
    ros2_episode(src, "ros2", "sqlite3", compressed=False, n_frames=KILL_FRAMES)
    reference = root / "reference"
    result = run_stage(ingest_cmd(src, reference))
    assert result.returncode == 0, result.stderr
    digest = tree_digest(reference)
    assert len(digest) == 3
    return src, digest


def ingest_cmd(src: Path, out: Path) -> list[str]:
    return stage("pipelines.ingest_real", "--input", src, "--out", out)


def partial_written(out: Path):
    return lambda: out.is_dir() and any(".partial-" in p.name for p in out.iterdir())


@pytest.mark.slow
def test_kill_at_a_random_point_then_rerun_is_byte_identical(tmp_path, kill_inputs):
    src, reference = kill_inputs
    killed = 0
    for seed in KILL_SEEDS:
        out = tmp_path / f"out{seed}"
        killed += kill_at_random_point(ingest_cmd(src, out), partial_written(out), seed, KILL_MAX_DELAY_S)
        result = run_stage(ingest_cmd(src, out))
        assert result.returncode == 0, result.stderr
        assert tree_digest(out) == reference, f"seed {seed}"
        assert leftovers(out) == [], f"seed {seed}"
    assert killed, "every run finished before its kill point: the test killed nothing"


@pytest.mark.slow
def test_two_concurrent_runs_into_one_out_both_succeed(tmp_path, kill_inputs):
    src, reference = kill_inputs
    out = tmp_path / "out"
    runs = [subprocess.Popen(ingest_cmd(src, out), env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True) for _ in range(2)]
    errors = [proc.communicate(timeout=300)[1] for proc in runs]
    assert [proc.returncode for proc in runs] == [0, 0], errors
    assert tree_digest(out) == reference
    assert leftovers(out) == []


@pytest.mark.slow
def test_a_live_runs_partial_file_is_never_removed(tmp_path):
    """A ``.partial-<pid>`` of a running process (a concurrent ingest) survives; a dead one's does not."""
    src, out = tmp_path / "in", tmp_path / "out"
    bad_and_good(src)
    out.mkdir()
    live = subprocess.Popen(["sleep", "60"])
    try:
        live_partial = out / f"real_good.mcap.partial-{live.pid}"
        live_partial.write_bytes(b"being written")
        dead_partial = out / "real_other.mcap.partial-999999999"
        dead_partial.write_bytes(b"left by a killed run")
        assert run(src, out) == 0
        assert live_partial.read_bytes() == b"being written"
        assert not dead_partial.exists()
    finally:
        live.kill()
        live.wait()
