"""The same commit, config and seed make the same hashed bytes, whatever the thread count or load.

``dvc.lock`` records a hash of every file a stage writes into its output folder, except what
``.dvcignore`` names (the run records ``*.run.json``: timings and what a run did). A byte that
depends on the machine would make ``make run`` on a fresh clone rewrite the committed lock (issue
25: ``sim_render.json`` carried each run's seconds). So each data stage runs here twice, in two
processes that differ in every knob a user's machine turns (worker processes, BLAS/OpenMP/torch
threads, hash seed), and every file DVC hashes must be identical.
"""

from __future__ import annotations

import json
from pathlib import Path

import pathspec
import pytest

from lapp_data.files import RUN_RECORD_SUFFIX
from tests.support.killing import ENV, run_stage, stage

REPO = Path(__file__).resolve().parents[2]
RIG = REPO / "configs" / "rigs" / "xarm7_d435_table.yaml"
MACHINES = {
    "one thread": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                   "PYTHONHASHSEED": "1"},
    "two threads": {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2",
                    "PYTHONHASHSEED": "2"},
}
WORKERS = {"one thread": "1", "two threads": "2"}


def hashed_files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` that DVC hashes: those the repository's ``.dvcignore`` does not
    name (matched as DVC matches it, gitignore-style; ``tests/repo/test_dvcignore.py`` checks the
    names with DVC itself)."""
    ignore = pathspec.PathSpec.from_lines("gitignore", (REPO / ".dvcignore").read_text().splitlines())
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not ignore.match_file(str(p.relative_to(folder)))}


def run_twice(module: str, args_for) -> dict[str, dict[str, bytes]]:
    made = {}
    for machine, env in MACHINES.items():
        proc = run_stage(stage(module, *args_for(machine)), env={**ENV, **env})
        assert proc.returncode == 0, proc.stderr
        made[machine] = args_for(machine)[-1]
    return {machine: hashed_files(Path(out)) for machine, out in made.items()}


def assert_same_bytes(made: dict[str, dict[str, bytes]]) -> None:
    one, two = made.values()
    assert sorted(one) == sorted(two)
    assert [name for name in one if one[name] != two[name]] == []


@pytest.mark.slow
def test_sim_render_makes_the_same_hashed_bytes_on_one_or_two_threads(tmp_path):
    made = run_twice("pipelines.sim_render", lambda machine: (
        "--scenes", "2", "--seed", "3", "--states-per-scene", "6", "--workers", WORKERS[machine],
        "--out", str(tmp_path / machine.replace(" ", "_"))))
    assert_same_bytes(made)
    names = set(next(iter(made.values())))
    assert "sim_render.json" in names and len([n for n in names if n.endswith(".mcap")]) == 2
    run_record = tmp_path / "one_thread" / f"sim_render{RUN_RECORD_SUFFIX}"
    assert "seconds" in json.loads(run_record.read_text())  # the timings are there, outside the hashed bytes


@pytest.mark.parametrize("fmt", ["db3", "bag"])  # db3: the pipeline's (params.yaml sim2real.proxy_format)
@pytest.mark.slow
def test_make_proxy_real_makes_the_same_hashed_bytes_on_one_or_two_threads(tmp_path, fmt):
    """``db3``: librealsense's recorder stamps the wall clock; ``lapp_data.realsense.canonical`` rewrites it."""
    made = run_twice("pipelines.make_proxy_real", lambda machine: (
        "--rig", str(RIG), "--scenes", "1", "--frames-per-scene", "2", "--states-per-scene", "3", "--format", fmt,
        "--workers", WORKERS[machine], "--out", str(tmp_path / machine.replace(" ", "_"))))
    assert_same_bytes(made)
    assert {"make_proxy_real.json", f"proxy_00000.{fmt}"} <= set(next(iter(made.values())))


@pytest.mark.slow
def test_plan_eval_makes_the_same_hashed_bytes_on_one_or_two_threads(tmp_path):
    """The plans, results, summaries and tables; the journal, the times and the Rerun recordings are
    run records. Each run is in its own folder with the same relative ``--out`` (rows name their
    recording by that path), as DVC runs the stage from the repository root. ``--workers`` is the
    same in both: ``config.json`` and ``run.json`` record the command line (the rows do not depend on
    it, which ``tests/planning/test_run_reliability.py`` checks)."""
    made = {}
    for machine, env in MACHINES.items():
        cwd = tmp_path / machine.replace(" ", "_")
        cwd.mkdir()
        proc = run_stage(stage("planning.plan_eval", "--tasks", "reach_1lang", "--planners", "trajopt,rrtconnect",
                               "--problems", "2", "--workers", "2", "--out", "out"),
                         cwd=cwd, env={**ENV, **env, "PYTHONPATH": str(REPO)})
        assert proc.returncode == 0, proc.stderr
        made[machine] = hashed_files(cwd / "out")
    assert_same_bytes(made)
    names = set(next(iter(made.values())))
    assert {"metrics.json", "success_table.md", "reach_1lang-trajopt-ground_truth/results.parquet"} <= names
    assert not [n for n in names if n.endswith((".rrd", ".run.json", ".run.jsonl"))]
    times = json.loads((tmp_path / "one_thread" / "out" / "metrics.run.json").read_text())
    assert times["wall_time_s"] > 0 and times["reach_1lang"]["trajopt-ground_truth"]["median_plan_time"] > 0
