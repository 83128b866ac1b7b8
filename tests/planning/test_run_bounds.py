"""planning.run and plan_eval with counts and settings files past their bounds (issue 25): one line,
exit 1, nothing written. ``--problems 1000000000`` built its job list up front (``MemoryError``; more
hung), and a settings file nested 100,000 deep broke the JSON reader with ``RecursionError``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from lapp_data.bounds import (
    MAX_COLLISION_ROWS,
    MAX_PHYSICS_STEPS,
    MAX_PLAN_ITERATIONS,
    MAX_PROBLEM_ATTEMPTS,
    MAX_PROBLEMS,
    MAX_SOLVER_ITERATIONS,
    MAX_SQP_ITERATIONS,
    MAX_SUBSTEPS,
    MAX_WAYPOINTS,
    MAX_WORKERS,
    Bound,
)
from lapp_data.specs import SpecError
from planning import plan_eval, run
from planning.judge import JudgeConfig
from planning.ompl_planner import OmplPlannerConfig
from planning.physics import PhysicsConfig
from planning.run import config_from_args
from planning.run_config import RunConfig
from planning.trajopt import TrajOptConfig
from tests.support.paths import ROOT

TASK = ("--task", "reach_1lang", "--planner", "trajopt", "--collision", "ground_truth")


def _one_error_line(capsys) -> str:
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, errors
    return errors[0]


@pytest.mark.parametrize("command", ["run", "plan_eval"])
def test_problems_over_the_bound_are_one_line_and_nothing_is_planned(command, tmp_path, capsys):
    main, args = (run.main, list(TASK)) if command == "run" else (plan_eval.main, [])
    out = tmp_path / "out"
    assert main([*args, "--problems", "1000000000", "--out", str(out)]) == 1
    assert _one_error_line(capsys) == (f"error: --problems: problems: 1000000000 problems is over the bound of "
                                       f"{MAX_PROBLEMS.limit} (lapp_data.bounds.MAX_PROBLEMS) "
                                       f"(-v shows the traceback)")
    assert not out.exists()


def test_the_bound_holds_for_settings_built_in_code():
    RunConfig(problems=MAX_PROBLEMS.limit)
    with pytest.raises(SpecError, match="problems: .* is over the bound"):
        RunConfig(problems=MAX_PROBLEMS.limit + 1)


def test_a_settings_file_nested_100000_deep_is_one_line(tmp_path, capsys):
    config = tmp_path / "settings.json"
    config.write_text('{"trajopt": ' + "[" * 100_000 + "]" * 100_000 + "}")
    out = tmp_path / "out"
    assert run.main([*TASK, "--config", str(config), "--out", str(out)]) == 1
    assert _one_error_line(capsys).startswith(f"error: --config {config}: nesting: ")
    assert not out.exists()


COUNT_FIELDS = [
    # (the field's path in a settings file, its bound)
    ("workers", MAX_WORKERS),
    ("torch_threads", MAX_WORKERS),
    ("trajopt.n_waypoints", MAX_WAYPOINTS),
    ("trajopt.substeps", MAX_SUBSTEPS),
    ("trajopt.penalty_iterations", MAX_SQP_ITERATIONS),
    ("trajopt.convexify_iterations", MAX_SQP_ITERATIONS),
    ("trajopt.trust_iterations", MAX_SQP_ITERATIONS),
    ("trajopt.solver_max_iters", MAX_SOLVER_ITERATIONS),
    ("laco_trajopt.n_waypoints", MAX_WAYPOINTS),
    ("sampling.max_iterations", MAX_PLAN_ITERATIONS),
    ("sampling.rrtstar_iterations", MAX_PLAN_ITERATIONS),
    ("sampling.rrtstar_improve_iterations", MAX_PLAN_ITERATIONS),
    ("ground_truth.max_pairs", MAX_COLLISION_ROWS),
    ("problem.n_waypoints", MAX_WAYPOINTS),
    ("problem.attempts_per_scene", MAX_PROBLEM_ATTEMPTS),
    ("problem.max_scenes_per_problem", MAX_PROBLEM_ATTEMPTS),
]


def _settings(path: str, value) -> dict:
    *parents, name = path.split(".")
    settings = {name: value}
    for parent in reversed(parents):
        settings = {parent: settings}
    return settings


def _from_file(path: Path, settings: dict) -> RunConfig:
    path.write_text(json.dumps(settings))
    return config_from_args(argparse.Namespace(config=path))


@pytest.mark.parametrize(("path", "bound"), COUNT_FIELDS, ids=[path for path, _ in COUNT_FIELDS])
def test_a_count_over_its_bound_is_one_line_naming_the_file_and_field(path, bound, tmp_path):
    config = tmp_path / "settings.json"
    _from_file(config, _settings(path, bound.limit))  # the bound itself is allowed
    with pytest.raises(SpecError) as raised:
        _from_file(config, _settings(path, bound.limit + 1))
    assert str(raised.value) == f"--config {config}: {path}: {bound.describe(bound.limit + 1)}"


@pytest.mark.parametrize("name", ["settle_time", "hold_time"])
def test_physics_steps_over_their_bound_name_the_file_and_field(name, tmp_path):
    config = tmp_path / "settings.json"
    hz = PhysicsConfig().hz
    _from_file(config, {"judge": {"physics": {name: MAX_PHYSICS_STEPS.limit / hz}}})
    with pytest.raises(SpecError) as raised:
        _from_file(config, {"judge": {"physics": {name: 1e6}}})
    assert str(raised.value) == f"--config {config}: judge.physics.{name}: {MAX_PHYSICS_STEPS.describe(int(1e6 * hz))}"


def test_the_counts_are_refused_in_code_as_well():
    with pytest.raises(SpecError, match=r"^n_waypoints: 1001 waypoints is over the bound of 1000 "):
        TrajOptConfig(n_waypoints=1001)
    with pytest.raises(SpecError, match=r"^max_iterations: 100001 iterations is over the bound"):
        OmplPlannerConfig(max_iterations=100_001)
    with pytest.raises(SpecError, match=r"^hold_time: 240000000 steps is over the bound"):
        PhysicsConfig(hold_time=1e6)
    with pytest.raises(SpecError, match=r"^workers: 257 workers is over the bound"):
        RunConfig(workers=257)


@pytest.mark.parametrize("params", ["params.yaml", "params_paper.yaml"])
def test_the_shipped_parameters_and_defaults_are_within_the_bounds(params):
    """What a stage's plan_eval section and the defaults set (no shipped settings file exists)."""
    import yaml  # only this test reads the params files

    document = yaml.safe_load((ROOT / params).read_text())
    for section in ("plan_eval", "plan_eval_proxy"):
        RunConfig(problems=document.get(section, {}).get("problems", 10), workers=document.get("workers", 1))
    RunConfig(laco_trajopt=TrajOptConfig(), judge=JudgeConfig())


def test_a_true_scene_over_the_document_bound_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """``--truth``'s NAME.truth.json is read through the bounded reader: over ``MAX_DOCUMENT_BYTES``
    it is that recording's one-line reason (an ``UnusableScene``), unread and unparsed."""
    from lapp_data import specs  # the reader's bound, made small for the test
    from planning.scenes import _true_scene  # the one read of a true scene

    monkeypatch.setattr(specs, "MAX_DOCUMENT_BYTES", Bound("MAX_DOCUMENT_BYTES", 100, "bytes"))
    (tmp_path / "proxy_00000.truth.json").write_text("[" + " " * 200 + "]")
    with pytest.raises(ValueError) as raised:
        _true_scene("real_proxy_00000", None, tmp_path)
    assert str(raised.value) == (f"{tmp_path / 'proxy_00000.truth.json'}: size: too large to read, over the bound "
                                 f"of 100 bytes (lapp_data.bounds.MAX_DOCUMENT_BYTES)")
