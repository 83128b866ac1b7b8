"""build_shards under bad input, kills and concurrent runs (issue 10, defects 1-3, 14, 15).

The promise tested here: ``--out`` is replaced only when it is absent, empty or a dataset
build_shards wrote; an existing dataset is never lost (not by a kill, not by a build with
nothing to build); a rerun after a kill gives the uninterrupted run's bytes and leaves
nothing behind; two builds into one ``--out`` both succeed; a user error is one line.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines import build_shards
from tests.support.killing import ENV, kill_at_random_point, leftovers, run_stage, stage, tree_digest
from tests.support.shards import write_test_episodes

KILL_SEEDS = (0, 1, 2)
FIRST_KILL_DELAY_S = 0.3
"""Upper bound of the seeded kill delay after staging appears (a tiny build lasts about that long)."""
KILL_TRIES = 6
"""Each try halves the delay bound, so a build that finished first is killed earlier next time."""
N_EPISODES = 4


def snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root`` (hidden ones too): relpath -> sha256, or 'dir' / 'link'."""
    entries = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.is_symlink():
            entries[rel] = f"link:{path.readlink()}"
        elif path.is_dir():
            entries[rel] = "dir"
    return {**entries, **tree_digest(root)}


def _exited_pid() -> int:
    """The id of a process that has exited: a leftover's writer that is gone."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Tiny episode folders: the new build's input, an older build's input, and a corrupt one."""
    root = tmp_path_factory.mktemp("bs_sources")
    write_test_episodes(root / "new" / "sim_train", N_EPISODES)
    (root / "old" / "sim_train").mkdir(parents=True)
    for path in sorted((root / "new" / "sim_train").glob("*.mcap"))[:2]:
        shutil.copy(path, root / "old" / "sim_train" / path.name)
    (root / "bad" / "sim_train").mkdir(parents=True)
    for path in sorted((root / "new" / "sim_train").glob("*.mcap"))[:2]:
        (root / "bad" / "sim_train" / path.name).write_bytes(path.read_bytes()[:200])
    config = root / "shards.yaml"
    config.write_text("scenes_per_shard: 1\n")  # one shard per scene: more files, more kill points
    return root


def build_args(episodes: Path, out: Path, config: Path) -> list[str]:
    return ["--episodes", str(episodes), "--out", str(out), "--config", str(config)]


@pytest.fixture(scope="module")
def reference(sources, tmp_path_factory):
    """Digests of the uninterrupted builds: the new dataset and the older one."""
    digests = {}
    for name in ("new", "old"):
        out = tmp_path_factory.mktemp(f"bs_ref_{name}") / "shards"
        assert build_shards.main(build_args(sources / name / "sim_train", out, sources / "shards.yaml")) == 0
        digests[name] = tree_digest(out)
    assert digests["new"] != digests["old"]
    return digests


def place_dataset(sources: Path, out: Path, which: str) -> None:
    assert build_shards.main(build_args(sources / which / "sim_train", out, sources / "shards.yaml")) == 0


def error_lines(capsys) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("error:")]


# --- defect 1: --out must be absent, empty, or a dataset build_shards wrote ---------------------


def _out_is_the_episodes(root: Path, episodes: Path) -> Path:
    return episodes


def _out_holds_the_episodes(root: Path, episodes: Path) -> Path:
    (root / "data" / "README.md").write_text("the dataset card\n")
    return root / "data"


def _out_inside_the_episodes(root: Path, episodes: Path) -> Path:
    return episodes / "shards"


def _out_is_a_file(root: Path, episodes: Path) -> Path:
    (root / "notes.txt").write_text("mine\n")
    return root / "notes.txt"


def _out_is_someone_elses_folder(root: Path, episodes: Path) -> Path:
    (root / "mine").mkdir()
    (root / "mine" / "thesis.tex").write_text("\\begin{document}\n")
    return root / "mine"


def _out_has_another_stages_manifest(root: Path, episodes: Path) -> Path:
    (root / "renders").mkdir()
    (root / "renders" / "manifest.json").write_text(json.dumps({"producer": {"stage": "sim_render"}, "shards": []}))
    return root / "renders"


def _out_is_a_dataset_with_a_foreign_file(root: Path, episodes: Path) -> Path:
    out = root / "shards"
    assert build_shards.main(["--episodes", str(episodes), "--out", str(out)]) == 0
    (out / "my_notes.md").write_text("results of last week\n")
    return out


def _out_links_to_the_episodes(root: Path, episodes: Path) -> Path:
    (root / "link").symlink_to(episodes, target_is_directory=True)
    return root / "link"


REFUSED_OUTS = [_out_is_the_episodes, _out_holds_the_episodes, _out_inside_the_episodes, _out_is_a_file,
                _out_is_someone_elses_folder, _out_has_another_stages_manifest,
                _out_is_a_dataset_with_a_foreign_file, _out_links_to_the_episodes]


@pytest.mark.parametrize("make_out", REFUSED_OUTS, ids=lambda f: f.__name__.lstrip("_"))
def test_an_out_that_is_not_a_build_shards_dataset_is_refused_untouched(make_out, sources, tmp_path, capsys):
    episodes = tmp_path / "data" / "sim_train"
    shutil.copytree(sources / "new" / "sim_train", episodes)
    out = make_out(tmp_path, episodes)
    capsys.readouterr()
    before = snapshot(tmp_path)
    assert build_shards.main(["--episodes", str(episodes), "--out", str(out)]) == 1
    lines = error_lines(capsys)
    assert len(lines) == 1 and f"--out {out}" in lines[0], lines
    assert snapshot(tmp_path) == before  # nothing deleted, renamed or created


def test_an_empty_folder_or_an_earlier_dataset_is_replaced(sources, reference, tmp_path):
    out = tmp_path / "shards"
    out.mkdir()
    assert build_shards.main(build_args(sources / "new" / "sim_train", out, sources / "shards.yaml")) == 0
    assert tree_digest(out) == reference["new"]
    place_dataset(sources, out, "old")
    assert tree_digest(out) == reference["old"]
    assert leftovers(out) == []


# --- defect 2: nothing to build keeps what is there ---------------------------------------------


def test_a_build_where_every_episode_is_skipped_keeps_the_existing_dataset(sources, reference, tmp_path, capsys):
    out = tmp_path / "shards"
    place_dataset(sources, out, "new")
    capsys.readouterr()
    assert build_shards.main(build_args(sources / "bad" / "sim_train", out, sources / "shards.yaml")) == 1
    lines = error_lines(capsys)
    assert len(lines) == 1 and "skipped" in lines[0] and "sim_train/" in lines[0], lines
    assert tree_digest(out) == reference["new"]
    assert leftovers(out) == []


# --- defect 14: skip reasons name episodes relative to their folder -----------------------------


def test_skip_reasons_in_the_manifest_carry_no_absolute_path(sources, tmp_path):
    mixed = tmp_path / "mixed"
    shutil.copytree(sources / "new" / "sim_train", mixed)
    victim = sorted(mixed.glob("*.mcap"))[1]
    victim.write_bytes(victim.read_bytes()[:150])
    out = tmp_path / "shards"
    assert build_shards.main(["--episodes", str(mixed.resolve()), "--out", str(out)]) == 1
    card = json.loads((out / "manifest.json").read_text())
    (skip,) = card["skipped_episodes"]
    assert skip["episode"] == f"mixed/{victim.name}"
    assert skip["reason"].startswith(f"mixed/{victim.name}: "), skip
    assert str(tmp_path.resolve()) not in (out / "manifest.json").read_text()


# --- defect 15: user errors are one line, a traceback only with -v -----------------------------


def test_bad_episodes_arguments_are_one_line_errors(tmp_path, capsys):
    out = tmp_path / "shards"
    assert build_shards.main(["--episodes", str(tmp_path / "missing"), "--out", str(out)]) == 1
    lines = error_lines(capsys)
    assert len(lines) == 1 and "--episodes" in lines[0] and str(tmp_path / "missing") in lines[0], lines
    (tmp_path / "empty").mkdir()
    assert build_shards.main(["--episodes", str(tmp_path / "empty"), "--out", str(out)]) == 1
    lines = error_lines(capsys)
    assert len(lines) == 1 and "no *.mcap episodes" in lines[0], lines
    assert not out.exists() and leftovers(out) == []
    assert build_shards.main(["--episodes", str(tmp_path / "missing"), "--out", str(out), "-v"]) == 1
    assert "Traceback" in capsys.readouterr().err


# --- defect 3: a swap cut short is recovered, dead builds' leftovers removed -------------------


def test_a_kill_between_the_two_renames_is_restored_by_the_rerun(sources, reference, tmp_path):
    # The state a kill between `--out -> .NAME.old-PID` and `staging -> --out` leaves: no --out,
    # the older dataset hidden, the finished staging folder beside it.
    out, pid = tmp_path / "shards", _exited_pid()
    place_dataset(sources, out, "old")
    out.rename(tmp_path / f".shards.old-{pid}")
    place_dataset(sources, tmp_path / "staged", "new")
    (tmp_path / "staged").rename(tmp_path / f".shards.partial-{pid}")
    # a rerun with nothing to build must still give the older dataset back
    assert build_shards.main(build_args(sources / "bad" / "sim_train", out, sources / "shards.yaml")) == 1
    assert tree_digest(out) == reference["old"]
    assert leftovers(out) == []


def test_a_rerun_after_a_kill_between_the_renames_finishes_the_build(sources, reference, tmp_path):
    out, pid = tmp_path / "shards", _exited_pid()
    place_dataset(sources, out, "old")
    out.rename(tmp_path / f".shards.old-{pid}")
    assert build_shards.main(build_args(sources / "new" / "sim_train", out, sources / "shards.yaml")) == 0
    assert tree_digest(out) == reference["new"]
    assert leftovers(out) == []


def test_a_kill_after_the_swap_leaves_an_old_copy_the_rerun_drops(sources, reference, tmp_path):
    out, pid = tmp_path / "shards", _exited_pid()
    place_dataset(sources, tmp_path / "previous", "old")
    (tmp_path / "previous").rename(tmp_path / f".shards.old-{pid}")
    place_dataset(sources, out, "new")
    assert tree_digest(out) == reference["new"]
    assert leftovers(out) == []


@pytest.mark.slow
def test_a_live_builds_staging_is_never_touched(sources, reference, tmp_path):
    out = tmp_path / "shards"
    dead = tmp_path / f".shards.partial-{_exited_pid()}"
    dead.mkdir()
    (dead / "samples-00000.parquet").write_bytes(b"half")
    live_writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = tmp_path / f".shards.partial-{live_writer.pid}"
        live.mkdir()
        (live / "samples-00000.parquet").write_bytes(b"in progress")
        place_dataset(sources, out, "new")
        assert tree_digest(out) == reference["new"]
        assert not dead.exists()
        assert (live / "samples-00000.parquet").read_bytes() == b"in progress"
    finally:
        live_writer.kill()
        live_writer.wait()


# --- kill tests and a concurrent build ----------------------------------------------------------


def _check_state_after_kill(out: Path, reference: dict, with_older: bool) -> None:
    """A kill leaves the new dataset or the older one at --out, or the older one in its hidden old folder."""
    expected = [reference["new"]] + ([reference["old"]] if with_older else [])
    if out.exists():
        assert tree_digest(out) in expected, "--out holds a mixed or half dataset"
        return
    hidden = sorted(out.parent.glob(f".{out.name}.old-*"))
    if with_older:
        assert len(hidden) == 1 and tree_digest(hidden[0]) == reference["old"], "the older dataset was lost"
    else:
        assert hidden == []


@pytest.mark.slow
@pytest.mark.parametrize("seed", KILL_SEEDS)
def test_killed_build_then_rerun_is_byte_identical(seed, sources, reference, tmp_path):
    out = tmp_path / "shards"
    with_older = seed == KILL_SEEDS[-1]  # the last seed kills a build that replaces an older dataset
    cmd = stage("pipelines.build_shards", *build_args(sources / "new" / "sim_train", out, sources / "shards.yaml"))

    def started() -> bool:
        return any(tmp_path.glob(".shards.partial-*")) or any(tmp_path.glob(".shards.old-*"))

    killed, delay = False, FIRST_KILL_DELAY_S
    for attempt in range(KILL_TRIES):
        shutil.rmtree(out, ignore_errors=True)
        if with_older:
            place_dataset(sources, out, "old")
        killed = kill_at_random_point(cmd, started, seed * KILL_TRIES + attempt, delay)
        if killed:
            break
        delay /= 2  # it finished first: kill earlier
    assert killed, "the build always finished before the kill"
    _check_state_after_kill(out, reference, with_older)
    result = run_stage(cmd)
    assert result.returncode == 0, result.stderr
    assert tree_digest(out) == reference["new"]
    assert leftovers(out) == []


@pytest.mark.slow
def test_two_concurrent_builds_into_one_out_both_succeed(sources, reference, tmp_path):
    out = tmp_path / "shards"
    place_dataset(sources, out, "old")
    cmd = stage("pipelines.build_shards", *build_args(sources / "new" / "sim_train", out, sources / "shards.yaml"))
    procs = [subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    errors = [proc.communicate(timeout=300)[1] for proc in procs]
    assert [proc.returncode for proc in procs] == [0, 0], errors
    assert tree_digest(out) == reference["new"]
    assert leftovers(out) == []


def test_a_failed_worker_job_names_its_episode(tmp_path, monkeypatch):
    """A job that fails in a worker (a bug or a lost worker, not a bad episode) stops the run with
    a message naming the episode (the message once sat inside a comment and named nothing)."""
    from pipelines import build_shards
    from pipelines.executor import TaskFailure

    episodes = tmp_path / "episodes"
    episodes.mkdir()
    monkeypatch.setattr(build_shards, "find_episodes", lambda dirs: [("/x/a.mcap", "a", "episodes/a.mcap")])

    def failing_jobs(fn, jobs, *args, **kwargs):
        yield TaskFailure(job=jobs[0], worker=7, error="boom", traceback="Traceback ...")

    monkeypatch.setattr(build_shards, "map_jobs", failing_jobs)
    with pytest.raises(RuntimeError, match=r"build_shards: reading episodes/a\.mcap failed in worker 7: boom"):
        build_shards.build([episodes], tmp_path / "shards", build_shards.ShardConfig())


@pytest.mark.parametrize("text", ["[" * 100_000 + "]" * 100_000, '{"producer": ' + "1" * 5000 + "}"],
                         ids=["nested 100000 deep", "an integer of 5000 digits"])
def test_an_out_whose_manifest_json_cannot_parse_is_refused_untouched(tmp_path, text):
    """The manifest is read bounded (lapp_data.specs.read_json): json.loads raised RecursionError and
    ValueError past its JSONDecodeError for these (issue 25); such an --out is no dataset of this stage."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text(text)
    with pytest.raises(build_shards.BuildError, match=r"exists and is not a dataset written by build_shards"):
        build_shards.check_out_replaceable(out)
    assert (out / "manifest.json").read_text() == text
