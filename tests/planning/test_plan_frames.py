"""``python -m planning.plan_frames``: held-out proxy-real recordings (librealsense ``.db3``, as ``make run`` makes
them) planned through ``planning.plan`` from the recording's own frame, to position and joint goals, and judged
by each recording's true scene; outputs the same bytes on a rerun, timings in the run record only."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lapp_sim.world import World
from planning.frame_problems import TASK, judge_plan, position_goal
from planning.frame_sources import RecordingFrame
from planning.plan_frames import GOAL_KINDS, PlanFramesConfig, held_out_recordings, main, true_scene
from planning.problems import ProblemGenerator
from planning.robot import JOINT_ACCELERATION_LIMIT, JOINT_VELOCITY_LIMIT
from planning.scene_plan import PlanSettings, plan
from planning.scenes import ProblemScenes
from tests.support.paths import DEFAULT_RIG
from tests.support.trained_models import random_rgbd_laco

FREE = "0.6"
"""Above every probability of the random-weight model: LACO calls every state free (test_plan_command's)."""
HASHED = ("plans.json", "metrics.json")


def _ours(err: str) -> list[str]:
    return [line for line in err.strip().splitlines() if line.strip() and "Loading weights" not in line]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> Path:
    """Three proxy-real .db3 recordings of the default rig, the first two held out (split: test), one frame each."""
    from pipelines import make_proxy_real

    out = tmp_path_factory.mktemp("plan_frames") / "proxy_real"
    assert make_proxy_real.main(["--rig", str(DEFAULT_RIG), "--scenes", "3", "--test-scenes", "2",
                                 "--frames-per-scene", "1", "--states-per-scene", "8", "--format", "db3",
                                 "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A random-weight RGB-D LACO with the MiniLM phrase encoder, exported (test_plan_command's)."""
    return random_rgbd_laco(tmp_path_factory.mktemp("plan_frames_model"))


def _args(recordings, model_dir, out, *extra) -> list[str]:
    return ["--recordings", str(recordings), "--rig", str(DEFAULT_RIG), "--model", str(model_dir), "--problems",
            "2", "--out", str(out), *extra]


@pytest.fixture(scope="module")
def free_run(recordings, model_dir, tmp_path_factory):
    """The held-out recordings planned with LACO calling every state free (the straight path through the one
    allowed object is then the plan): (the output folder, the metrics file)."""
    out = tmp_path_factory.mktemp("plan_frames_out")
    assert main(_args(recordings, model_dir, out / "plans", "--threshold", FREE, "--metrics",
                      str(out / "plan_frames.json"))) == 0
    return out / "plans", out / "plan_frames.json"


def test_the_held_out_recordings_are_planned_to_both_goals_and_judged_by_their_true_scenes(free_run, recordings):
    out, metrics_file = free_run
    rows = json.loads((out / "plans.json").read_text())["rows"]
    held = [h.name for h in held_out_recordings(recordings, 10)]
    assert held == ["proxy_00000", "proxy_00001"], "only the split: test recordings"
    assert [(r["recording"], r["goal_kind"]) for r in rows] == [(h, k) for h in held for _ in range(2)
                                                                for k in GOAL_KINDS]
    for r in rows:
        assert r["status"] == "ok" and r["success"] and r["reason"] == "ok", r
        assert r["prompt"] == f"you may touch the {r['conditioned_prompt']}" and r["within_dynamics"]
        assert not r["violation"] and r["samples"] > 3
        if r["goal_kind"] == "position":
            assert r["tip_error_m"] <= 0.005
        csv = np.loadtxt(out / "trajectories" / f"{r['plan_id']}.csv", delimiter=",", skiprows=1)
        assert csv.shape == (r["samples"], 8)
        qd = np.diff(csv[:, 1:], axis=0) / np.diff(csv[:, :1], axis=0)
        assert (np.abs(qd) <= 0.5 * JOINT_VELOCITY_LIMIT * 1.05).all()
    metrics = json.loads((out / "metrics.json").read_text())
    for kind in GOAL_KINDS:
        assert metrics[kind] == {**metrics[kind], "problems": 4, "successes": 4, "plans_with_path": 4,
                                 "violations": 0, "generation_errors": 0}
    assert json.loads(metrics_file.read_text()) == {"position": {"problems": 4, "successes": 4},
                                                    "joints": {"problems": 4, "successes": 4},
                                                    "recordings": 2, "seed": 0}
    timings = json.loads((out / "plans.run.json").read_text())
    assert set(timings["recordings"]) == set(held) and timings["wall_time_s"] > 0
    assert "condition_s" not in (out / "plans.json").read_text() + (out / "metrics.json").read_text()


def test_a_rerun_writes_the_same_bytes(free_run, recordings, model_dir, tmp_path):
    out, _ = free_run
    again = tmp_path / "again"
    (again / "trajectories").mkdir(parents=True)
    (again / "trajectories" / "stale.csv").write_text("an older run's\n")
    assert main(_args(recordings, model_dir, again, "--threshold", FREE)) == 0
    for name in HASHED:
        assert (again / name).read_bytes() == (out / name).read_bytes(), name
    assert sorted(p.name for p in (again / "trajectories").iterdir()) == \
        sorted(p.name for p in (out / "trajectories").iterdir())
    for p in (out / "trajectories").iterdir():
        assert (again / "trajectories" / p.name).read_bytes() == p.read_bytes()


def test_plans_whose_goal_laco_calls_forbidden_fail_with_their_status(recordings, model_dir, tmp_path):
    """At plan_eval's threshold the random model (0.5-0.55 everywhere) calls every goal forbidden: no success."""
    assert main(_args(recordings, model_dir, tmp_path, "--problems", "1")) == 0
    rows = json.loads((tmp_path / "plans.json").read_text())["rows"]
    assert rows and all(r["status"] == "goal_in_collision" and not r["success"] for r in rows)
    assert "P(forbidden collision)" in rows[0]["reason"]
    assert not list((tmp_path / "trajectories").glob("*.csv"))


def test_the_judge_fails_a_plan_through_an_object_the_prompt_forbids(recordings, model_dir):
    from lapp_model import load

    held = held_out_recordings(recordings, 1)[0]
    spec = true_scene(held)
    problem = ProblemGenerator(TASK, 0, ProblemScenes([(held.name, spec)]), PlanFramesConfig().problem).problem(0)
    frame = RecordingFrame(held.recording, 0, DEFAULT_RIG, joints=spec.robot.home).read().frame
    goal = position_goal(problem)
    result = plan(frame, "nothing", goal, load(model_dir), start=problem.start,
                  settings=PlanSettings(laco_threshold=float(FREE)))
    assert result.ok, result.reason  # LACO calls it free: the straight path through the target
    with World(spec) as world:
        allowed = judge_plan(problem, result, world, goal, 0.005)
        forbidden = judge_plan(replace(problem, allowed=()), result, world, goal, 0.005)
        far = judge_plan(problem, result, world, replace(goal, position=tuple(np.add(goal.position, 0.02))), 0.005)
    assert allowed["success"] and not allowed["violation"]
    assert not forbidden["success"] and forbidden["violation"] and forbidden["through_target"]
    assert not far["success"] and "from the goal position" in far["reason"]
    traj = result.trajectory
    assert (np.abs(traj.qd) <= 0.5 * JOINT_VELOCITY_LIMIT + 1e-9).all()
    assert (np.abs(traj.qdd) <= 0.5 * JOINT_ACCELERATION_LIMIT + 1e-9).all()


def test_a_recording_without_its_truth_is_its_rows_not_the_run(recordings, model_dir, tmp_path):
    copy = tmp_path / "proxy_real"
    copy.mkdir()
    for p in recordings.iterdir():
        if p.name != "proxy_00001.truth.json":
            shutil.copyfile(p, copy / p.name)
    assert main(_args(copy, model_dir, tmp_path / "out", "--threshold", FREE, "--problems", "1")) == 0
    rows = json.loads((tmp_path / "out" / "plans.json").read_text())["rows"]
    by = {(r["recording"], r["goal_kind"]): r for r in rows}
    assert all(by[("proxy_00000", k)]["success"] for k in GOAL_KINDS)
    assert all("proxy_00001.truth.json" in by[("proxy_00001", k)]["reason"] for k in GOAL_KINDS)


def test_a_folder_without_held_out_recordings_is_one_line(recordings, model_dir, tmp_path, capsys):
    copy = tmp_path / "train_only"
    copy.mkdir()
    for p in recordings.glob("proxy_00002*"):
        shutil.copyfile(p, copy / p.name)
    assert main(_args(copy, model_dir, tmp_path / "out")) == 1
    err = _ours(capsys.readouterr().err)
    assert len(err) == 1 and "split: test" in err[0] and str(copy) in err[0], err
    assert not (tmp_path / "out").exists()
