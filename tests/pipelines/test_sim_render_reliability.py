"""sim_render under bad input, kills, concurrent runs and stale folders (issue 10, defects 4, 6, 10, 15).

The promise tested here: a rerun after a kill gives the uninterrupted run's bytes and leaves
nothing behind; two runs into one folder both succeed; a live run's partial files are never
removed; an episode of another config, or a corrupt one, is rendered again; the run summary
describes every episode of the config in the folder; a bad argument or ``--out`` is one line
and writes nothing.

Every hashed file, ``sim_render.json`` included, is compared byte for byte; only the run record
``sim_render.run.json`` (timings and what this run did) may differ, and DVC does not hash it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lapp_data.episode import read_episode
from lapp_data.files import run_record_path
from pipelines import sim_render
from tests.support.killing import ENV, kill_at_random_point, leftovers, run_stage, stage, tree_digest

SEED = 5
STATES = 8
SCENES = 3
SMALL = ("--seed", SEED, "--states-per-scene", STATES)
"""A tiny render: three scenes of eight states take about two seconds."""
SUMMARY = sim_render.SUMMARY_NAME
RUN_RECORD = run_record_path(Path(SUMMARY)).name
KILL_SEEDS = (0, 1, 2)
FIRST_KILL_DELAY_S = 0.4
"""Upper bound of the seeded kill delay after the first partial episode appears (a tiny run
lives about that long after it)."""
KILL_TRIES = 4
"""Each try halves the delay bound, so a run that finished first is killed earlier next time."""


def _args(out: Path, *extra: object, scenes: int = SCENES) -> list[str]:
    return [str(a) for a in ("--scenes", scenes, *SMALL, "--out", out, *extra)]


def _render(out: Path, *extra: object, scenes: int = SCENES) -> int:
    return sim_render.main(_args(out, *extra, scenes=scenes))


def _summary(folder: Path) -> dict:
    return json.loads((folder / SUMMARY).read_text())


def _run_record(folder: Path) -> dict:
    return json.loads((folder / RUN_RECORD).read_text())


def _episodes(folder: Path) -> dict[str, str]:
    return tree_digest(folder, ignore=(SUMMARY, RUN_RECORD))


def assert_same_folder(folder: Path, reference: Path) -> None:
    """Byte-identical episodes, the same deterministic summary, nothing left behind."""
    assert _episodes(folder) == _episodes(reference)
    assert (folder / SUMMARY).read_bytes() == (reference / SUMMARY).read_bytes()
    assert leftovers(folder) == []


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run of the tiny render."""
    out = tmp_path_factory.mktemp("reference") / "out"
    assert _render(out) == 0
    assert len(list(out.glob("*.mcap"))) == SCENES
    return out


def _env() -> dict[str, str]:
    """The stage's environment, with this session's cache folder (conftest sets it after
    ``tests.support.killing`` captured ``ENV``), so subprocesses never write ~/.cache."""
    return {**ENV, "LAPP_CACHE_DIR": os.environ["LAPP_CACHE_DIR"]}


def _has_written(folder: Path):
    """A partial episode, or a finished one (a partial existed just before; a tiny episode's
    partial lives for a few ms, so polling can miss every one)."""
    return lambda: folder.is_dir() and any(".partial-" in p.name or p.suffix == ".mcap" for p in folder.iterdir())


def _dead_pid() -> int:
    """The id of a process that has exited (so no live process owns it)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# --- kills ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("seed", KILL_SEEDS)
def test_a_killed_run_resumes_to_the_uninterrupted_bytes(tmp_path, reference, workers, seed):
    delay = FIRST_KILL_DELAY_S
    for attempt in range(KILL_TRIES):
        out = tmp_path / f"try{attempt}"
        cmd = stage("pipelines.sim_render", *_args(out, "--workers", workers))
        if kill_at_random_point(cmd, _has_written(out), seed, delay, env=_env()):
            break
        delay /= 2
    else:
        pytest.fail(f"the run finished before every kill ({KILL_TRIES} tries)")
    done = run_stage(cmd, env=_env())
    assert done.returncode == 0, done.stderr
    assert_same_folder(out, reference)


# --- concurrent runs --------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("staggered", [False, True], ids=["together", "second-starts-mid-write"])
def test_two_runs_into_one_folder_both_succeed(tmp_path, reference, staggered):
    out = tmp_path / "out"
    cmd = stage("pipelines.sim_render", *_args(out))
    first = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if staggered:  # the second run starts while the first has a live partial episode
        while not _has_written(out)() and first.poll() is None:
            time.sleep(0.01)
    second = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for proc in (first, second):
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    assert_same_folder(out, reference)


@pytest.mark.slow
def test_a_run_of_another_config_into_a_folder_being_written_refuses(tmp_path, capsys):
    """The later run used to replace the earlier one's episodes under it, both exiting 0 (issue 25)."""
    out, scenes = tmp_path / "out", 8
    first = subprocess.Popen(stage("pipelines.sim_render", *_args(out, scenes=scenes)), env=_env(),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while not _has_written(out)() and first.poll() is None:
        time.sleep(0.01)
    assert first.poll() is None, "the first run ended before the second could start"
    assert _render(out, "--states-per-scene", STATES + 4, scenes=scenes) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another sim_render run of another config" in err[0] and str(out) in err[0], err
    _, first_err = first.communicate(timeout=300)
    assert first.returncode == 0, first_err
    episodes = sorted(out.glob("*.mcap"))
    assert len(episodes) == scenes and all(read_episode(p).num_states == STATES for p in episodes)
    assert leftovers(out) == [] and not list(out.glob(".*lock"))


@pytest.mark.slow
def test_only_dead_runs_leftovers_are_removed(tmp_path, reference):
    """A live writer's partial episode survives a run into its folder; a dead one's does not."""
    out = tmp_path / "out"
    out.mkdir()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        dead = _dead_pid()
        live_partial = out / f"sim-train-s{SEED}-000000.mcap.partial-{sleeper.pid}"
        live_partial.write_bytes(b"a concurrent run is writing this")
        dead_partial = out / f"sim-train-s{SEED}-000001.mcap.partial-{dead}"
        dead_summary = out / f".{SUMMARY}.tmp-{dead}"
        not_ours = out / f"notes.txt.partial-{dead}"
        for path in (dead_partial, dead_summary, not_ours):
            path.write_bytes(b"left by a killed process")
        assert _render(out) == 0
        assert live_partial.read_bytes() == b"a concurrent run is writing this"
        assert not dead_partial.exists() and not dead_summary.exists()
        assert not_ours.exists()  # not a name sim_render writes: not its to delete
    finally:
        sleeper.kill()
        sleeper.wait()
    live_partial.unlink()
    not_ours.unlink()
    assert_same_folder(out, reference)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="zombie state is read from Linux /proc")
def test_an_unreaped_writers_leftover_is_removed(tmp_path, reference):
    """A killed run's workers are orphans until init reaps them (a second or more in a
    container): exited, so their partial episodes are leftovers, though ``kill(pid, 0)`` succeeds."""
    out = tmp_path / "out"
    out.mkdir()
    exited = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        while Path(f"/proc/{exited.pid}/stat").is_file() and \
                Path(f"/proc/{exited.pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z":
            time.sleep(0.01)  # not yet exited (on Linux /proc shows the zombie state)
        leftover = out / f"sim-train-s{SEED}-000001.mcap.partial-{exited.pid}"
        leftover.write_bytes(b"left by a killed worker")
        assert _render(out) == 0
        assert not leftover.exists()
    finally:
        exited.wait()
    assert_same_folder(out, reference)


# --- resume: what is kept, what is redone, what the summary says ------------------------------


@pytest.mark.slow
def test_the_summary_after_a_resume_describes_the_whole_folder(tmp_path, reference):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    (out / f"sim-train-s{SEED}-000001.mcap").unlink()
    assert _render(out) == 0
    summary, run = _summary(out), _run_record(out)
    assert run["scenes_rendered"] == 1 and run["scenes_kept"] == SCENES - 1
    assert summary["episodes"] == SCENES and summary["states"] == SCENES * STATES
    assert_same_folder(out, reference)


@pytest.mark.slow
def test_extending_a_folder_with_start_counts_every_episode(tmp_path, reference):
    out = tmp_path / "out"
    assert _render(out, scenes=SCENES - 1) == 0
    assert _render(out, "--start", SCENES - 1, scenes=1) == 0
    summary, full = _summary(out), _summary(reference)
    assert _episodes(out) == _episodes(reference)
    for key in ("episodes", "states", "fraction_states_touching_an_object", "config_hash"):
        assert summary[key] == full[key], key


@pytest.mark.slow
def test_episodes_of_another_config_are_rendered_again(tmp_path, reference):
    """--states-per-scene 12 over a folder of 8-state episodes: the requested ones become
    12-state episodes (each named in the summary); one outside the range is left, and not counted."""
    out, fresh = tmp_path / "out", tmp_path / "fresh"
    shutil.copytree(reference, out)
    more_states = 12
    assert _render(out, "--states-per-scene", more_states, scenes=SCENES - 1) == 0
    assert _render(fresh, "--states-per-scene", more_states, scenes=SCENES - 1) == 0
    outside = f"sim-train-s{SEED}-{SCENES - 1:06d}.mcap"
    assert {k: v for k, v in _episodes(out).items() if k != outside} == _episodes(fresh)
    assert (out / outside).read_bytes() == (reference / outside).read_bytes()  # not requested: not touched
    summary, replaced = _summary(out), _run_record(out)["scenes_replaced"]
    assert summary["episodes"] == SCENES - 1 and summary["states"] == (SCENES - 1) * more_states
    assert {k: v for k, v in summary.items() if k != "episodes_not_counted"} == \
        {k: v for k, v in _summary(fresh).items() if k != "episodes_not_counted"}
    assert list(summary["episodes_not_counted"]) == [outside]
    assert len(replaced) == SCENES - 1
    assert all("another config" in why for why in replaced.values())
    for path in sorted(out.glob("*.mcap"))[:SCENES - 1]:
        assert read_episode(path).num_states == more_states


@pytest.mark.slow
def test_a_corrupt_episode_is_rendered_again(tmp_path, reference):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    victim = out / f"sim-train-s{SEED}-000001.mcap"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the data section: its ends stay intact, the CRC does not
    victim.write_bytes(bytes(data))
    assert _render(out) == 0
    assert_same_folder(out, reference)
    replaced = _run_record(out)["scenes_replaced"]
    assert list(replaced) == [victim.name]
    assert "corrupt" in replaced[victim.name]


# --- bad input --------------------------------------------------------------------------------

BAD_ARGUMENTS = {
    "scenes negative": (["--scenes", "-3"], "--scenes"),
    "scenes zero": (["--scenes", "0"], "--scenes"),
    "states per scene zero": (["--scenes", "2", "--states-per-scene", "0"], "--states-per-scene"),
    "states per scene negative": (["--scenes", "2", "--states-per-scene", "-4"], "--states-per-scene"),
    "frames per scene zero": (["--scenes", "2", "--frames-per-scene", "0"], "--frames-per-scene"),
    "start negative": (["--scenes", "2", "--start", "-1"], "--start"),
    "workers zero": (["--scenes", "2", "--workers", "0"], "--workers"),
    "scenes not a number": (["--scenes", "two"], "--scenes"),
}


def _one_error_line(err: str, *needles: str) -> None:
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err
    assert all(n in errors[0] for n in needles), err


@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_a_bad_argument_is_one_error_and_writes_nothing(tmp_path, capsys, case):
    argv, option = BAD_ARGUMENTS[case]
    existing, absent = tmp_path / "existing", tmp_path / "absent"
    existing.mkdir()
    (existing / SUMMARY).write_text('{"from": "an earlier run"}\n')
    before = tree_digest(existing)
    for out in (existing, absent):
        with pytest.raises(SystemExit) as exit_info:
            sim_render.main([*argv, "--out", str(out)])
        assert exit_info.value.code != 0
        _one_error_line(capsys.readouterr().err, option)
    assert tree_digest(existing) == before
    assert not absent.exists()


@pytest.mark.parametrize("field", ["frames_per_scene: 0", "configurations: {n_states: 0}"])
def test_a_bad_config_file_is_one_error_naming_the_field(tmp_path, capsys, field):
    config = tmp_path / "episode.yaml"
    config.write_text(field + "\n")
    out = tmp_path / "out"
    assert sim_render.main(["--scenes", "2", "--config", str(config), "--out", str(out)]) == 1
    _one_error_line(capsys.readouterr().err, field.split(":")[-2].strip(" {"))
    assert not out.exists()


def _unwritable_folder(tmp_path: Path) -> Path:
    if os.geteuid() == 0:
        pytest.skip("root can write any folder")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    return folder


def _touch(path: Path) -> Path:
    path.write_text("not a folder\n")
    return path


def _read_only_system_folder(tmp_path: Path) -> Path:
    """/sys refuses new files even to root (os.access says yes; the kernel says no)."""
    probe = Path("/sys/.lapp-probe")
    try:
        probe.write_bytes(b"")
    except OSError:
        return Path("/sys")
    probe.unlink()
    pytest.skip("/sys is writable here")


BAD_OUT = {
    "an existing file": lambda tmp: _touch(tmp / "a-file"),
    "inside a file": lambda tmp: _touch(tmp / "a-file") / "sub",
    "an unwritable folder": _unwritable_folder,
    "a read-only system folder": _read_only_system_folder,
}


@pytest.mark.parametrize("case", list(BAD_OUT))
def test_a_bad_out_is_one_line_before_any_scene(tmp_path, capsys, caplog, case):
    out = BAD_OUT[case](tmp_path)
    before = out.read_bytes() if out.is_file() else None
    assert _render(out, scenes=2) == 1
    _one_error_line(capsys.readouterr().err, f"--out {out}")
    assert "failed" not in caplog.text  # refused before any scene was rendered
    if before is not None:
        assert out.read_bytes() == before
