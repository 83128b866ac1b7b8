"""``python -m planning.plan`` and ``planning.plan``: one frame of a real (tiny) episode, a prompt and a goal in;
plan.json, trajectory.csv and plan.rrd out, the trajectory within the scaled limits and at the rate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planning.plan import NO_PATH_EXIT, main
from planning.robot import JOINT_ACCELERATION_LIMIT, JOINT_VELOCITY_LIMIT, RobotModel
from planning.run_config import RunConfig
from planning.scene_plan import PLAN_SCHEMA, JointGoal, PlanSettings
from tests.support.trained_models import random_rgbd_laco

FREE = "0.6"
"""A threshold above every probability of the random-weight model (0.50-0.55 on this frame): LACO calls
every state free, so what stops a plan is the support plane, the arm itself or the limits."""
GOAL = ("0.4", "0.1", "0.2")


def _ours(err: str) -> list[str]:
    """stderr without the text encoder's weight-loading progress bar (sentence-transformers' own)."""
    return [line for line in err.strip().splitlines() if "Loading weights" not in line]


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> Path:
    """One rendered scene (seed 11: a laptop, a yellow bottle, a duck), one RGB-D frame with capture joints."""
    from pipelines import sim_render

    out = tmp_path_factory.mktemp("plan_episode")
    assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "2", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A random-weight RGB-D LACO (it measures the table plane from the frame's depth), exported."""
    return random_rgbd_laco(tmp_path_factory.mktemp("plan_model"))


def _args(episode, model_dir, out, *extra) -> list[str]:
    return ["--episode", str(episode), "--frame", "0", "--model", str(model_dir), "--out", str(out), *extra]


def test_a_position_goal_gives_a_timed_trajectory_within_the_scaled_limits(episode, model_dir, tmp_path, capsys):
    out = tmp_path / "plan"
    code = main(_args(episode, model_dir, out, "--prompt", "you may push the yellow bottle", "--goal-position",
                      *GOAL, "--threshold", FREE, "--speed-scale", "0.3", "--rate", "50"))
    assert code == 0, capsys.readouterr().err
    assert str(out / "plan.json") in capsys.readouterr().out
    doc = json.loads((out / "plan.json").read_text())
    assert doc["schema"] == PLAN_SCHEMA and doc["status"] == "ok" and doc["reason"] == ""
    assert doc["prompt"] == "you may push the yellow bottle" and doc["conditioned_prompt"] == "yellow bottle"
    assert doc["allowed"] == [{"category": "bottle", "colour": "yellow", "phrase": "yellow bottle"}]
    assert doc["model"]["kind"] == "rgbd" and len(doc["model"]["weights_sha256"]["model.safetensors"]) == 64
    assert doc["settings"]["speed_scale"] == 0.3 and doc["settings"]["rate"] == 50
    assert doc["settings"]["laco_threshold"] == 0.6 and doc["frame"]["frame"] == 0
    assert set(doc["timings"]) >= {"condition_s", "goal_s", "plan_s", "timing_s", "total_s"}

    from lapp_data.episode import read_episode

    capture = np.asarray(read_episode(episode).images[0].capture_joints, dtype=np.float64)
    traj = doc["trajectory"]
    t, q, qd, qdd = (np.asarray(traj[k]) for k in ("t", "q", "qd", "qdd"))
    assert q.shape == qd.shape == qdd.shape == (len(t), 7) and len(t) == traj["samples"] > 3
    np.testing.assert_allclose(np.diff(t), 1 / 50, atol=1e-12)
    np.testing.assert_allclose(q[0], capture, atol=1e-12)
    np.testing.assert_allclose(q[0], doc["start"], atol=1e-12)
    np.testing.assert_allclose(q[-1], doc["goal"], atol=1e-12)
    assert np.abs(qd[[0, -1]]).max() < 1e-9, "starts and ends at rest"
    assert (np.abs(qd) <= 0.3 * JOINT_VELOCITY_LIMIT + 1e-9).all()
    assert (np.abs(qdd) <= 0.3 * JOINT_ACCELERATION_LIMIT + 1e-9).all()
    assert np.abs(qd).max() > 0.1 * 0.3 * JOINT_VELOCITY_LIMIT[0], "uses the limits, not a crawl"
    tip = RobotModel.in_base_frame().tool_tip(q[-1])[0]
    np.testing.assert_allclose(tip, [float(v) for v in GOAL], atol=2e-3)
    assert np.asarray(doc["waypoints"]).shape[1] == 7

    rows = (out / "trajectory.csv").read_text().splitlines()
    assert rows[0] == "t,q1,q2,q3,q4,q5,q6,q7" and len(rows) == len(t) + 1
    np.testing.assert_allclose(np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)[:, 1:], q, atol=1e-8)
    assert (out / "plan.rrd").stat().st_size > 0 and doc["recording"] == str(out / "plan.rrd")


def test_a_faster_speed_scale_gives_a_shorter_trajectory_and_rrtconnect_plans_too(episode, model_dir, tmp_path):
    goal = ["--goal-joints", "0.3", "-0.3", "0", "0.6", "0", "0.9", "0"]
    durations = {}
    for scale, planner in (("0.2", "trajopt"), ("0.8", "rrtconnect")):
        out = tmp_path / scale
        assert main(_args(episode, model_dir, out, "--prompt", "mug", *goal, "--threshold", FREE, "--no-rerun",
                          "--speed-scale", scale, "--planner", planner)) == 0
        doc = json.loads((out / "plan.json").read_text())
        assert doc["planner"]["name"] == planner and not (out / "plan.rrd").exists()
        durations[scale] = doc["trajectory"]["duration"]
    assert durations["0.2"] > durations["0.8"]


def test_a_goal_under_the_table_plane_is_no_path_exit_2_with_one_line(episode, model_dir, tmp_path, capsys):
    out = tmp_path / "below"
    code = main(_args(episode, model_dir, out, "--prompt", "the laptop and the duck", "--goal-position",
                      "0.4", "0.0", "-0.02", "--threshold", FREE))
    lines = _ours(capsys.readouterr().err)
    assert code == NO_PATH_EXIT
    assert len(lines) == 1 and lines[0].startswith("no path: goal_in_collision: "), lines
    err = lines[0]
    assert "table plane" in err
    doc = json.loads((out / "plan.json").read_text())
    assert doc["status"] == "goal_in_collision" and doc["trajectory"] is None
    assert doc["goal_request"]["ik_solutions"] > 0
    assert not (out / "trajectory.csv").exists()


def test_a_goal_laco_calls_forbidden_is_no_path_and_the_start_is_never_refused_by_laco(episode, model_dir, tmp_path,
                                                                                       capsys):
    """At plan_eval's threshold the random model (P ~0.5) calls every state forbidden: the goal is refused at the
    accepted 0.1; the start, where the arm is, only has its P recorded."""
    out = tmp_path / "o"
    code = main(_args(episode, model_dir, out, "--prompt", "mug", "--goal-joints", "0.3", "-0.3", "0",
                      "0.6", "0", "0.9", "0"))
    err = capsys.readouterr().err
    assert code == NO_PATH_EXIT and "no path: goal_in_collision: " in err and ">= the accepted 0.1" in err
    doc = json.loads((out / "plan.json").read_text())
    assert doc["start_laco_prob"] > 0.1 and doc["settings"]["accept_threshold"] is None


@pytest.mark.parametrize("extra, says", [
    (["--prompt", "you may push the unicorn", "--goal-position", *GOAL], "unknown object phrase 'unicorn'"),
    (["--prompt", "mug", "--goal-joints", "0", "0", "0", "9", "0", "0", "0"], "goal joints: joint(s) [4] outside"),
    (["--prompt", "mug", "--goal-position", *GOAL, "--speed-scale", "1.5"], "speed_scale: must lie in (0, 1]"),
    (["--prompt", "mug", "--goal-position", *GOAL, "--goal-axis", "0", "0", "0"], "goal axis"),
])
def test_bad_input_is_one_line_exit_1(episode, model_dir, tmp_path, capsys, extra, says):
    assert main(_args(episode, model_dir, tmp_path / "o", *extra)) == 1
    lines = _ours(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], lines


def test_a_frame_the_episode_lacks_is_one_line(episode, model_dir, tmp_path, capsys):
    args = _args(episode, model_dir, tmp_path / "o", "--prompt", "mug", "--goal-position", *GOAL)
    args[args.index("--frame") + 1] = "5"
    assert main(args) == 1
    assert "--frame 5: the episode has 1 frame(s)" in capsys.readouterr().err


def test_the_api_defaults_are_plan_evals_and_it_plans_a_frame(episode, model_dir):
    import planning
    from lapp_model import load
    from planning.frame_sources import EpisodeFrame

    pipeline = RunConfig()
    settings = PlanSettings()
    assert settings.laco_threshold == pipeline.laco_threshold == 0.03
    assert settings.support_plane_margin == pipeline.support_plane_margin and settings.trajopt == pipeline.trajopt
    frame = EpisodeFrame(episode, 0).read().frame
    goal = JointGoal((0.3, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0))
    result = planning.plan(frame, "pringles, cheezit", goal, load(model_dir),
                           settings=PlanSettings(laco_threshold=0.6, rate=20.0))
    assert result.ok and result.to_json()["schema"] == PLAN_SCHEMA
    assert result.conditioned_prompt == "pringles, cheezit"
    np.testing.assert_allclose(np.diff(result.trajectory.t), 0.05)
    np.testing.assert_allclose(result.trajectory.q[-1], goal.joints)
    json.dumps(result.to_json(), allow_nan=False)
