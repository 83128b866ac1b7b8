"""planning.run / plan_eval under bad input, kills, reruns and a concurrent run (issue 10).

Small runs only: reach_1lang with TrajOpt on the ground truth plans a problem in well under a
second once the process is warm, so most runs here are in-process ``main`` calls; only the run
that is killed (and the concurrent one) is a subprocess.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from planning.journal import JOURNAL_NAME
from tests.support.killing import ENV, kill_at_random_point, leftovers, stage

TASK = ("--task", "reach_1lang", "--planner", "trajopt", "--collision", "ground_truth")
NONDETERMINISTIC_COLUMNS = ("plan_time", "judge_time", "condition_time", "recording")
"""Wall-clock times, and the recording's path (it names the output folder)."""
KILL_SEEDS = (1, 3, 0)
"""Their kill delays are 13%, 24% and 84% of ``KILL_MAX_DELAY_S``: early, mid-run and about when the
results are written."""
KILL_PROBLEMS = 4
KILL_MAX_DELAY_S = 1.0
"""The kill falls within this long after the first row (the other problems take about as long)."""


def _env() -> dict[str, str]:
    """``ENV`` with this session's cache folder (conftest sets it after ``tests.support.killing`` was imported)."""
    return {**ENV, "LAPP_CACHE_DIR": os.environ["LAPP_CACHE_DIR"]}


def _run(out: Path, *extra: object) -> int:
    from planning.run import main

    return main([*TASK, "--out", str(out), *map(str, extra)])


def _journal_lines(out: Path) -> list[bytes]:
    """The journal's complete lines (a line torn by a kill has no newline yet)."""
    path = out / JOURNAL_NAME
    if not path.exists():
        return []
    return [line + b"\n" for line in path.read_bytes().split(b"\n")[:-1]]


def _deterministic(rows: list[dict]) -> list[dict]:
    """Rows without wall-clock columns; TrajOpt's iteration log without its ``*_time`` entries; NaN as
    None (``results.json`` writes NaN as null, and NaN != NaN)."""
    out = []
    for row in rows:
        kept = {k: None if isinstance(v, float) and np.isnan(v) else v for k, v in row.items()
                if k not in NONDETERMINISTIC_COLUMNS}
        kept["iterations"] = [{k: v for k, v in it.items() if not k.endswith("_time")}
                              for it in json.loads(row["iterations"])]
        out.append(kept)
    return out


def _results(out: Path) -> tuple[list[dict], list[dict]]:
    return json.loads((out / "results.json").read_text()), pq.read_table(out / "results.parquet").to_pylist()


# -- settings: --config file and flags --------------------------------------------------------


def _parse(argv: list[str]):
    from planning.run import add_common_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    return config_from_args(parser.parse_args(argv))


def test_config_file_fields_survive_unless_a_flag_is_given(tmp_path):
    config = tmp_path / "run.json"
    config.write_text(json.dumps({"laco_constraint": "logit", "problems": 2, "seed": 7, "workers": 2,
                                  "record": False, "torch_threads": 3, "model": "m", "ground_truth": {"d_safe": 0.02},
                                  "trajopt": {"substeps": 6}}))
    cfg = _parse(["--out", str(tmp_path), "--config", str(config)])
    assert (cfg.laco_constraint, cfg.problems, cfg.seed, cfg.workers, cfg.record, cfg.torch_threads, cfg.model) == \
        ("logit", 2, 7, 2, False, 3, "m")
    assert cfg.ground_truth.d_safe == 0.02 and cfg.trajopt.substeps == 6
    assert cfg.trajopt.mu0 == 2.0  # a partial nested mapping keeps the other defaults

    flags = _parse(["--out", str(tmp_path), "--config", str(config), "--problems", "3", "--laco-constraint", "prob",
                    "--seed", "0", "--threads", "0", "--d-safe", "0.04", "--laco-substeps", "2"])
    assert (flags.problems, flags.laco_constraint, flags.seed, flags.torch_threads) == (3, "prob", 0, None)
    assert flags.ground_truth.d_safe == 0.04 and flags.workers == 2 and flags.record is False
    assert flags.laco_trajopt.substeps == 2 and flags.trajopt.substeps == 6 and flags.laco_trajopt.mu0 == 2.0
    assert _parse(["--out", str(tmp_path)]).problems == 10  # the built-in default without file or flag


def test_nested_fields_from_the_file_and_a_flag_merge_in_one_place(tmp_path):
    config = tmp_path / "run.json"
    config.write_text(json.dumps({"laco_constraint": "logit", "problems": 2, "sampling": {"max_iterations": 3},
                                  "trajopt": {"penalty_iterations": 3}}))
    cfg = _parse(["--out", str(tmp_path), "--config", str(config), "--substeps", "2"])
    assert (cfg.laco_constraint, cfg.problems) == ("logit", 2)
    assert cfg.sampling.max_iterations == 3 and cfg.sampling.planner_range == 0.6  # the file's, other defaults kept
    assert (cfg.trajopt.penalty_iterations, cfg.trajopt.substeps, cfg.trajopt.mu0) == (3, 2, 2.0)  # file + flag
    assert cfg.laco_trajopt is None  # LACO's TrajOpt is still "the same as trajopt"


def test_laco_trajopt_starts_from_trajopt_in_the_file_as_with_the_flag(tmp_path):
    config = tmp_path / "run.json"
    config.write_text(json.dumps({"trajopt": {"mu0": 3.0, "substeps": 6}, "laco_trajopt": {"substeps": 2}}))
    from_file = _parse(["--out", str(tmp_path), "--config", str(config)])
    assert (from_file.laco_trajopt.substeps, from_file.laco_trajopt.mu0, from_file.trajopt.substeps) == (2, 3.0, 6)
    config.write_text(json.dumps({"trajopt": {"mu0": 3.0, "substeps": 6}}))
    from_flag = _parse(["--out", str(tmp_path), "--config", str(config), "--laco-substeps", "2"])
    assert from_flag.laco_trajopt == from_file.laco_trajopt


BAD_SETTINGS = [
    (["--problems", "0"], "--problems", None),
    (["--problems", "-3"], "--problems", None),
    (["--d-safe", "nan"], "--d-safe", None),
    (["--d-safe", "inf"], "--d-safe", None),
    (["--d-safe", "-1"], "--d-safe", None),
    (["--workers", "0"], "--workers", None),
    (["--threads", "-1"], "--threads", None),
    (["--substeps", "0"], "--substeps", None),
    (["--seed", "-1"], "--seed", None),
    ([], "--config", {"ground_truth": {"d_safe": -1}}),
    ([], "--config", {"problems": 0}),
    ([], "--config", {"laco_constraint": "logits"}),
    ([], "--config", {"sampling": {"max_iterations": 0}}),
    (["--substeps", "2"], "--config", {"trajopt": 5}),  # not masked by the flag's nested field
    (["--substeps", "2"], "--config", {"trajopt": None}),
    ([], "--config", {"no_such_field": 1}),
    ([], "--config", ["not", "a", "mapping"]),
    ([], "--config", "{not json"),
]


@pytest.mark.parametrize("flags, names, file_content", BAD_SETTINGS)
def test_bad_settings_are_one_line_errors_before_anything_is_written(flags, names, file_content, tmp_path, capsys):
    out = tmp_path / "out"
    argv = list(flags)
    if file_content is not None:
        config = tmp_path / "bad.json"
        config.write_text(file_content if isinstance(file_content, str) else json.dumps(file_content))
        argv += ["--config", str(config)]
    assert _run(out, *argv) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("error: ") and names in err, err
    if file_content is not None:
        assert str(tmp_path / "bad.json") in err
    assert not out.exists()


def test_out_that_is_a_file_is_a_one_line_error_and_the_file_is_kept(tmp_path, capsys):
    out = tmp_path / "results.txt"
    out.write_text("a user's file")
    assert _run(out, "--problems", "1", "--no-rerun") == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(out) in err, err
    assert out.read_text() == "a user's file"


def test_a_model_that_cannot_load_is_one_line_in_run_and_plan_eval(tmp_path, capsys):
    from planning.plan_eval import main as plan_eval

    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text('{"format": "lapp-laco"}')  # no weights, no version
    runs = (lambda: _run(tmp_path / "run", "--collision", "laco", "--model", model, "--problems", "1"),
            lambda: plan_eval(["--tasks", "reach_1lang", "--model", str(model), "--problems", "1",
                               "--out", str(tmp_path / "eval")]))
    for run in runs:
        assert run() == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "config.json" in err, err
    assert not (tmp_path / "run").exists() and not (tmp_path / "eval").exists()


# -- determinism ------------------------------------------------------------------------------


@pytest.mark.slow
def test_rrtconnect_paths_repeat_for_the_same_seed(tmp_path):
    """Issue 11: two runs of the same problems in one process give the same RRTConnect paths."""
    from planning.run import main

    runs = []
    for name in ("first", "second"):
        out = tmp_path / name
        assert main(["--task", "reach_nolang", "--planner", "rrtconnect", "--problems", "2", "--seed", "0",
                     "--no-rerun", "--out", str(out)]) == 0
        runs.append(json.loads((out / "results.json").read_text()))
    first, second = runs
    assert [r["path"] for r in first] == [r["path"] for r in second]
    assert [r["motion_checks"] for r in first] == [r["motion_checks"] for r in second]


# -- resume and stale files --------------------------------------------------------------------


@pytest.mark.slow
def test_rerun_keeps_finished_rows_and_removes_only_its_own_stale_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    users = {"notes.rrd": b"a user's recording", "mine.txt": b"keep me",
             "reach_1lang-s0-0009.rrd": b"named like ours, but no row of ours names it"}
    for name, data in users.items():
        (out / name).write_bytes(data)

    assert _run(out, "--problems", "2") == 0
    first = _journal_lines(out)
    assert len(first) == 2 and sorted(p.name for p in out.glob("reach_1lang-s0-000[0-8].rrd")) == \
        ["reach_1lang-s0-0000.rrd", "reach_1lang-s0-0001.rrd"]

    assert _run(out, "--problems", "3") == 0  # more problems: the first two are not planned again
    assert _journal_lines(out)[:2] == first and len(_journal_lines(out)) == 3
    assert [r["problem_id"][-1] for r in _results(out)[1]] == ["0", "1", "2"]

    assert _run(out, "--problems", "1") == 0  # fewer: problem 0 kept byte for byte, the others' files gone
    assert _journal_lines(out) == first[:1]
    rows, table = _results(out)
    assert len(rows) == len(table) == 1
    assert sorted(p.name for p in out.glob("reach_1lang-s0-000[0-8].rrd")) == ["reach_1lang-s0-0000.rrd"]

    assert _run(out, "--problems", "1", "--no-rerun") == 0  # another config: replanned, its old .rrd removed
    assert _journal_lines(out) != first[:1] and len(_journal_lines(out)) == 1
    rows, _ = _results(out)
    assert rows[0]["recording"] is None
    assert not list(out.glob("reach_1lang-s0-000[0-8].rrd"))
    assert {name: (out / name).read_bytes() for name in users} == users
    assert not leftovers(out)


@pytest.mark.slow
def test_a_torn_journal_line_and_a_lost_recording_are_planned_again(tmp_path):
    out = tmp_path / "out"
    assert _run(out, "--problems", "2") == 0
    first = _journal_lines(out)
    with open(out / JOURNAL_NAME, "ab") as journal:
        journal.write(first[1][: len(first[1]) // 2])  # what a kill in the middle of an append leaves
    (out / "reach_1lang-s0-0001.rrd").unlink()
    assert _run(out, "--problems", "2") == 0
    again = _journal_lines(out)
    assert again[0] == first[0] and len(again) == 2 and again[1] != first[1], "only problem 1 is planned again"
    assert (out / JOURNAL_NAME).read_bytes().endswith(b"\n") and (out / "reach_1lang-s0-0001.rrd").is_file()
    assert len(_results(out)[1]) == 2 and not leftovers(out)


@pytest.mark.slow
def test_plan_eval_resumes_and_retires_combinations_it_no_longer_plans(tmp_path):
    from planning.plan_eval import main as plan_eval

    out = tmp_path / "eval"
    args = ["--tasks", "reach_1lang", "--problems", "1", "--no-rerun", "--out", str(out)]
    assert plan_eval([*args, "--planners", "trajopt,rrtconnect"]) == 0
    trajopt, rrt = out / "reach_1lang-trajopt-ground_truth", out / "reach_1lang-rrtconnect-ground_truth"
    kept = _journal_lines(trajopt)
    (rrt / "mine.txt").write_text("a user's file")
    assert plan_eval([*args, "--planners", "trajopt"]) == 0
    assert _journal_lines(trajopt) == kept, "the finished row is kept, not planned again"
    assert sorted(p.name for p in rrt.iterdir()) == ["mine.txt"], "only this tool's files are removed"
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["reach_1lang"]) == {"trajopt-ground_truth"}
    assert not leftovers(out)


def _shards_with_one_bad_image(folder: Path) -> None:
    """Three test scenes; scene ``b``'s camera image is not an image (a damaged images shard)."""
    from PIL import Image

    from planning.scenes import ProblemScenes
    from tests.support.shards import write_dataset

    sampled = [ProblemScenes().get(seed)[1] for seed in (11, 12, 13)]
    png = io.BytesIO()
    Image.new("RGB", (8, 8)).save(png, format="PNG")
    write_dataset(folder, list(zip(["a", "b", "c"], ["test"] * 3, sampled)),
                  images={"a": png.getvalue(), "b": b"not an image", "c": png.getvalue()})


@pytest.mark.slow
def test_one_bad_problem_is_a_failed_row_not_a_crash(tmp_path):
    shards = tmp_path / "shards"
    _shards_with_one_bad_image(shards)
    out = tmp_path / "out"
    assert _run(out, "--problems", "2", "--scenes", shards) == 0  # recorded: the run reads the scene's image
    rows, table = _results(out)
    assert len(rows) == len(table) == 2
    bad = [r for r in rows if r["scene_id"] == "b"]
    good = [r for r in rows if r["scene_id"] != "b"]
    assert bad and good, "seed 0's two problems use scene b and another one"
    assert all(not r["success"] and r["status"] == "error" and r["reason"].startswith("ImageCodecError: ") and "scene b image" in r["reason"]
               for r in bad), bad
    assert all(r["success"] for r in good)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["problems"] == 2 and summary["successes"] == len(good)
    assert list(summary["failures"]) == [bad[0]["reason"]]


# -- kill and concurrency ----------------------------------------------------------------------


def _has_a_row(out: Path, problem_prefix: str) -> bool:
    return any(problem_prefix.encode() in line for line in _journal_lines(out))


@pytest.mark.slow
def test_kill_at_a_random_point_then_rerun_keeps_rows_and_matches_an_uninterrupted_run(tmp_path):
    reference = tmp_path / "reference"
    assert _run(reference, "--problems", KILL_PROBLEMS, "--no-rerun") == 0
    want_rows, want_table = _results(reference)
    killed_any = False
    for seed in KILL_SEEDS:
        out = tmp_path / f"killed-{seed}"
        if seed == KILL_SEEDS[0]:  # a finished run of another configuration is there first
            assert _run(out, "--problems", 1, "--seed", 1) == 0
        cmd = stage("planning.run", *TASK, "--problems", KILL_PROBLEMS, "--no-rerun", "--out", out)
        killed = kill_at_random_point(cmd, lambda out=out: _has_a_row(out, "reach_1lang-s0-"), seed, KILL_MAX_DELAY_S,
                                      env=_env())
        killed_any |= killed
        before = _journal_lines(out)
        if killed:  # nothing of the other configuration (seed 1, recorded) is left beside the new rows
            assert all(b"reach_1lang-s0-" in line for line in before)
            results = out / "results.json", out / "results.parquet"
            rows = [*(json.loads(results[0].read_text()) if results[0].exists() else []),
                    *(pq.read_table(results[1]).to_pylist() if results[1].exists() else [])]
            assert all(r["problem_id"].startswith("reach_1lang-s0-") for r in rows)
            assert not list(out.glob("*.rrd")), "the other configuration's recordings are gone"
        assert _run(out, "--problems", KILL_PROBLEMS, "--no-rerun") == 0
        after = _journal_lines(out)
        assert after[:len(before)] == before, "rows finished before the kill are kept, not planned again"
        rows, table = _results(out)
        assert _deterministic(rows) == _deterministic(want_rows)
        assert _deterministic(table) == _deterministic(want_table)
        for name in ("problems.json", "config.json"):
            assert (out / name).read_bytes() == (reference / name).read_bytes(), name
        assert leftovers(out) == [], leftovers(out)
    assert killed_any, "every kill fell after the run had finished"


@pytest.mark.slow
def test_a_second_run_into_the_same_folder_refuses_while_the_first_finishes(tmp_path, capsys):
    out = tmp_path / "out"
    problems = 6
    first = subprocess.Popen(stage("planning.run", *TASK, "--problems", problems, "--no-rerun", "--out", out),
                             env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        while not _has_a_row(out, "reach_1lang-s0-"):
            assert first.poll() is None, first.stderr.read()
            time.sleep(0.02)
        assert _run(out, "--problems", problems, "--no-rerun") == 1
        err = capsys.readouterr().err
        assert "another planning run" in err and len(err.strip().splitlines()) == 1, err
    finally:
        _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    rows, table = _results(out)
    assert [r["problem_id"] for r in rows] == [f"reach_1lang-s0-{i:04d}" for i in range(problems)]
    assert len(table) == problems and len(_journal_lines(out)) == problems
    assert np.all([r["success"] for r in rows])
    assert leftovers(out) == []
