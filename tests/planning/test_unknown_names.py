"""Names LACO never trained on: a push naming one is refused (``unknown_name``), a reach plans without it,
and the tables count refusals apart from failures (``planning.unknown_names``). A tiny random-weight RGB-D
LACO whose vocabulary is the duck, the laptop and the bottle, on rendered frames and fresh problems."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planning.plan import NO_PATH_EXIT, main
from planning.results import success_table, summarise
from planning.unknown_names import UNKNOWN_NAME, refuses_push, screen_prompt
from tests.support.trained_models import random_rgbd_laco

VOCABULARY = ("duck", "yellow duck", "laptop", "bottle", "yellow bottle")
"""The tiny model's anchor phrases: its trained names are the duck, the laptop and the bottle."""

FREE = "0.6"
"""Above every probability of the random-weight model: LACO calls every state free."""
NOTHING_FREE = "1e-6"
"""Below every probability of the random-weight model: LACO calls no state free."""
GOAL = ["--goal-joints", "0.3", "-0.3", "0.0", "0.6", "0.0", "0.9", "0.0"]


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> Path:
    from pipelines import sim_render

    out = tmp_path_factory.mktemp("unknown_episode")
    assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "1", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    return random_rgbd_laco(tmp_path_factory.mktemp("unknown_model"), VOCABULARY, phrase_template="a photo of a {}.")


def _plan(episode, model_dir, out, prompt, threshold, *extra):
    return main(["--episode", str(episode), "--frame", "0", "--model", str(model_dir), "--out", str(out),
                 "--prompt", prompt, *GOAL, "--threshold", threshold, "--no-rerun", *extra])


def test_a_plan_that_fails_without_the_unknown_name_is_refused_as_unknown_name(episode, model_dir, tmp_path, capsys):
    assert _plan(episode, model_dir, tmp_path / "known", "duck", NOTHING_FREE) == NO_PATH_EXIT
    known = json.loads((tmp_path / "known" / "plan.json").read_text())
    assert known["status"] == "goal_in_collision", "the control: a known name fails as it is"
    capsys.readouterr()

    assert _plan(episode, model_dir, tmp_path / "unknown", "lego brick", NOTHING_FREE) == NO_PATH_EXIT
    err = capsys.readouterr().err
    doc = json.loads((tmp_path / "unknown" / "plan.json").read_text())
    assert doc["status"] == UNKNOWN_NAME and doc["conditioned_prompt"] == ""
    assert "'lego brick' matches no trained name well (nearest" in doc["reason"]
    assert "and then goal_in_collision" in doc["reason"] and "--allow-unknown" in doc["reason"]
    assert err.strip().splitlines()[-1].startswith("no path: unknown_name: 'lego brick' matches no trained name well")


def test_allow_unknown_conditions_on_the_name_as_given(episode, model_dir, tmp_path):
    assert _plan(episode, model_dir, tmp_path / "p", "lego brick, duck", FREE, "--allow-unknown") == 0
    doc = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert doc["conditioned_prompt"] == "lego brick, duck"
    assert doc["unknown_names"]["flagged"] == ["lego brick"] and doc["unknown_names"]["dropped"] == []
    assert "planned with it all the same" in doc["unknown_names"]["note"]


def _fresh_problem(task: str, wanted_unknown: bool, model, limit: int = 12):
    """The first fresh problem of ``task`` (seed 0) whose prompt the model flags (or not), and its screen."""
    from lapp_sim.depth_noise import DepthNoiseConfig
    from planning.collision import GroundTruthCollision
    from planning.problems import ProblemGenerator
    from planning.run_config import RunConfig
    from planning.solve import scene_frame
    from planning.unknown_names import screen_frame_prompt

    gen = ProblemGenerator(task, seed=0)
    for index in range(limit):
        problem = gen.problem(index)
        with GroundTruthCollision(problem.scene, problem.prompt, RunConfig().ground_truth,
                                  allowed=problem.allowed) as gt:
            frame = scene_frame(problem.scene, gt.world, DepthNoiseConfig.preset("d435"))
        screen, _ = screen_frame_prompt(model, frame, problem.prompt)
        if bool(screen.flagged) == wanted_unknown:
            return problem, screen
    pytest.fail(f"no {task} problem with {'an unknown' if wanted_unknown else 'a known'} name in {limit}")


def _cfg(model_dir):
    from planning.run_config import RunConfig

    return RunConfig(model=str(model_dir), record=False, laco_threshold=0.6)


def test_plan_eval_refuses_a_push_naming_an_unknown_object_and_plans_the_ground_truth(model_dir, tmp_path):
    import lapp_model
    from planning.solve import solve_problem

    problem, screen = _fresh_problem("push_1lang", True, lapp_model.load(model_dir))
    assert refuses_push(screen)
    combos = [("trajopt", "ground_truth"), ("trajopt", "laco")]
    rows = solve_problem(problem, combos, _cfg(model_dir), {c: tmp_path for c in combos})
    gt_row, laco_row = rows
    assert gt_row["refused"] is False and gt_row["status"] != UNKNOWN_NAME and gt_row["n_waypoints"] > 0
    assert laco_row["refused"] is True and laco_row["status"] == UNKNOWN_NAME and not laco_row["success"]
    assert laco_row["n_waypoints"] == 0 and laco_row["unknown_names"] == list(screen.flagged)
    assert f"{screen.flagged[0]!r} matches no trained name well" in laco_row["reason"]

    allowed = solve_problem(problem, combos[1:], RunConfig_allow(model_dir), {combos[1]: tmp_path})[0]
    assert allowed["refused"] is False and allowed["n_waypoints"] > 0, "--allow-unknown plans it"


def RunConfig_allow(model_dir):
    from dataclasses import replace

    return replace(_cfg(model_dir), allow_unknown=True)


def test_plan_eval_plans_a_reach_without_the_unknown_name(model_dir, tmp_path):
    import lapp_model
    from planning.solve import solve_problem

    problem, screen = _fresh_problem("reach_1lang", True, lapp_model.load(model_dir))
    (row,) = solve_problem(problem, [("trajopt", "laco")], _cfg(model_dir), {("trajopt", "laco"): tmp_path})
    assert row["refused"] is False and row["n_waypoints"] > 0
    assert row["unknown_names"] == list(screen.flagged) and screen.prompt == ""


def _row(**kw):
    row = {"success": False, "n_waypoints": 5, "violation": False, "planner_solved": True, "through_target": False,
               "plan_time": 0.1, "condition_time": 0.0, "reason": "x", "render_split": "train", "refused": False}
    row.update(kw)
    return row


def test_the_tables_count_refusals_apart_from_failures():
    rows = [_row(success=True), _row(), _row(refused=True, n_waypoints=0, planner_solved=False, reason="unknown"),
            _row(refused=True, n_waypoints=0, planner_solved=False, reason="unknown")]
    s = summarise(rows, "push_1lang", "trajopt", "laco")
    assert (s["problems"], s["successes"], s["refusals"], s["failed"]) == (4, 1, 2, 1)
    assert s["failures"] == {"x": 1}, "a refusal is not a failure"
    assert "| push_1lang | trajopt | laco | 1/4 | 25% | 2 | 1 |" in success_table([s])


def test_screening_a_report_without_match_scores_flags_nothing():
    import lapp_model

    report = lapp_model.GroundingReport("red mug", "rgb", (lapp_model.PhraseGrounding("red mug"),))
    screen = screen_prompt(report)
    assert screen.prompt == "red mug" and screen.flagged == () and not refuses_push(screen) and screen.note() == ""
