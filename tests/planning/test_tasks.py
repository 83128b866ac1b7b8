"""planning end to end: seeded problems of every task, ground-truth success, physics, the CLIs, Rerun files."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from lapp_data.dataset import DatasetError
from planning.collision import GroundTruthCollision, allowed_for_prompt
from planning.journal import TIMINGS_NAME
from planning.judge import judge
from planning.physics import execute_path
from planning.problems import (
    PUSH_TASKS,
    TARGET_CLASSES,
    TASKS,
    ProblemGenerationError,
    ProblemGenerator,
    is_held_out_class,
)
from planning.recording import ENTITY_PATHS
from planning.results import PAPER_SUCCESS, success_table, summarise
from planning.robot import RobotModel
from planning.scenes import ProblemScenes, scenes_from_shards
from tests.support.shards import write_dataset

RERUN = Path(sys.executable).with_name("rerun")


def _entity_paths(rrd: Path) -> set[str]:
    out = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, check=True,
                         env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})
    return set(re.findall(r" - (/[^ ]+) - data columns", out.stdout))


def _sampled_split(task: str) -> str:
    """The render split of a task's fresh scenes: held-out classes, but training classes for push_seen_class."""
    return "train" if task == "push_seen_class" else "unseen_class"


@pytest.mark.parametrize("task", TASKS)
def test_problems_are_seeded_blocked_and_valid(task):
    gen = ProblemGenerator(task, seed=5)
    p = gen.problem(1)
    again = ProblemGenerator(task, seed=5).problem(1)
    np.testing.assert_array_equal(p.start, again.start)
    np.testing.assert_array_equal(p.goal, again.goal)
    assert p.scene.to_json() == again.scene.to_json() and p.prompt == again.prompt
    assert p.scene.render_split == _sampled_split(task)
    if task in TARGET_CLASSES:
        assert is_held_out_class(p.scene.objects[p.target].category) == TARGET_CLASSES[task]
    with GroundTruthCollision(p.scene, "", allowed=()) as everything:
        ends = everything.distances(np.stack([p.start, p.goal]))
        straight = everything.world.query(np.linspace(p.start, p.goal, 60))
    assert straight.object_collision[:, p.target].any(), "the direct path is blocked by the target"
    if task in PUSH_TASKS:
        assert p.allowed == (p.target,) and p.push_direction is not None
        assert np.delete(ends[0], p.target).min() >= 0.02  # the start touches nothing
    else:
        assert ends.min() >= 0.02, "start and goal keep clear of every object and the table"
    if task == "reach_1lang":
        assert p.allowed == (p.target,)
        others = np.delete(straight.object_collision, p.target, axis=1)
        assert not others.any(), "exactly one object blocks the direct path"
    if task == "reach_nolang":
        assert p.prompt == "" and p.allowed == ()
    if task == "reach_1lang_wrong":
        named = p.info["named"]
        assert named != p.target and p.allowed == (named,), "the prompt names another object, alone"
        assert p.target not in allowed_for_prompt(p.scene, p.prompt), "the blocking object is forbidden"
        others = np.delete(straight.object_collision, p.target, axis=1)
        assert not others.any(), "exactly one object, the forbidden one, blocks the direct path"
        paired = ProblemGenerator("reach_1lang", seed=5).problem(1)
        assert paired.scene_id == p.scene_id and paired.target == p.target and paired.prompt != p.prompt
        np.testing.assert_array_equal(paired.start, p.start)
        np.testing.assert_array_equal(paired.goal, p.goal)


def _row(**fields) -> dict:
    """A result row with every column (``failed_row``'s), the given ones set."""
    from planning.solve import failed_row

    return {**failed_row("reach_1lang_wrong", "trajopt", "laco", "p", 0, "ok", "converged"), **fields}


def test_violation_counts_a_path_through_a_forbidden_object_and_never_succeeds():
    from planning.trajopt import TrajOpt

    p = ProblemGenerator("reach_nolang", seed=0).problem(0)
    with GroundTruthCollision(p.scene, p.prompt, allowed=p.allowed) as gt:
        through = judge(p, np.stack([p.start, p.goal]), gt.world)  # the straight path crosses the target
        around = judge(p, TrajOpt(gt, RobotModel(p.scene)).plan(p.start, p.goal, p.init).path, gt.world)
    assert through.violation and through.through_target and not through.success
    assert p.target in through.forbidden_hits
    assert not around.violation and not around.through_target and around.success, around.reason


def test_summary_reports_violations_and_plans_accepted_through_the_target():
    rows = [_row(n_waypoints=10, success=True, planner_solved=True),
            _row(n_waypoints=10, violation=True, through_target=True, planner_solved=True),
            _row(n_waypoints=10, violation=True, through_target=True, planner_solved=False),  # reported failure
            _row()]  # raised: no plan
    s = summarise(rows, "reach_1lang_wrong", "trajopt", "laco")
    assert (s["problems"], s["successes"], s["plans"], s["violations"]) == (4, 1, 3, 2)
    assert s["violation_rate"] == pytest.approx(2 / 3)
    assert s["accepted_through_target"] == 1 and s["accepted_through_target_rate"] == pytest.approx(1 / 3)
    # of the two plans the planner accepted, one violates; the reported failure is not among them
    assert (s["accepted_plans"], s["accepted_violations"]) == (2, 1)
    assert s["accepted_violation_rate"] == pytest.approx(1 / 2)
    table = success_table([s])
    assert "| 2/3 (67%) | 1/2 (50%) | 1/3 (33%) |" in table and table.rstrip().endswith("| - |")


def test_summary_splits_success_by_the_render_split_of_the_scenes():
    rows = [_row(render_split="unseen_class", n_waypoints=10), _row(render_split="train", success=True),
            _row(render_split="unseen_class", success=True), _row(render_split="train", success=True),
            _row(render_split="")]  # a generation error: no scene
    s = summarise(rows, "push_1lang", "trajopt", "laco")
    assert s["success_by_render_split"] == {"train": {"successes": 2, "problems": 2},
                                            "unseen_class": {"successes": 1, "problems": 2}}
    assert list(s["success_by_render_split"]) == ["train", "unseen_class"], "in RENDER_SPLITS order"
    assert (s["successes"], s["problems"]) == (3, 5)
    assert "| train 2/2, unseen_class 1/2 |" in success_table([s])


def test_push_success_needs_the_physics_push():
    p = ProblemGenerator("push_1lang", seed=0).problem(0)
    with GroundTruthCollision(p.scene, p.prompt, allowed=p.allowed) as gt:
        through = judge(p, p.init, gt.world)
        assert through.success, through.reason
        assert through.push["displacement"] >= 0.05
        # touching the object without pushing it far enough fails
        short = np.linspace(p.init[0], p.init[len(p.init) // 2], 5)
        outcome = execute_path(p.scene, short, p.target, p.push_direction)
        assert outcome.displacement < 0.05


def test_scenes_from_a_shard_directory(tmp_path):
    sampled = [ProblemScenes().get(seed)[1] for seed in (11, 12, 13)]
    write_dataset(tmp_path, list(zip(["a", "b", "c"], ["train", "test_unseen_class", "test"], sampled)))
    scenes = scenes_from_shards(tmp_path)
    assert [sid for sid, _ in scenes] == ["b", "c"]
    source = ProblemScenes(scenes, shard_dir=tmp_path)
    p = ProblemGenerator("reach_nolang", seed=0, scenes=source).problem(0)
    assert p.scene_id in {"b", "c"}
    assert source.frame(p.scene_id) is None  # no images table here: the planner renders the scene
    with pytest.raises(DatasetError, match="manifest.json: missing, so .* is not a dataset folder .*scenes-"):
        scenes_from_shards(tmp_path / "missing")


@pytest.mark.slow
@pytest.mark.parametrize("task", [t for t in TASKS if t != "push_held_out_class"])  # on fresh (held-out-class)
def test_run_cli_ground_truth_succeeds_and_writes_verified_recordings(task, tmp_path):  # scenes: push_1lang's run
    from planning.run import main

    out = tmp_path / task
    assert main(["--task", task, "--planner", "trajopt", "--collision", "ground_truth", "--problems", "2",
                 "--seed", "0", "--out", str(out)]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 2 and all(r["success"] for r in rows), [r["reason"] for r in rows]
    assert pq.read_table(out / "results.parquet").num_rows == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success_rate"] == 1.0 and summary["paper_laco_trajopt"] == PAPER_SUCCESS.get(task)
    assert summary["violation_rate"] == 0.0 and all(not r["violation"] for r in rows)
    # sampled scenes are drawn from the held-out classes (the training classes for push_seen_class): every row says so
    assert all(r["render_split"] == _sampled_split(task) for r in rows)
    assert summary["success_by_render_split"] == {_sampled_split(task): {"successes": 2, "problems": 2}}
    assert "| " + task in (out / "success_table.md").read_text()
    assert json.loads((out / "config.json").read_text())["run"]["trajopt"]["mu0"] == 2.0
    rrds = sorted(out.glob("*.rrd"))
    assert [f.stem for f in rrds] == sorted(r["problem_id"] for r in rows)
    verify = subprocess.run([str(RERUN), "rrd", "verify", *map(str, rrds)], capture_output=True, text=True, check=False,
                            env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})
    assert verify.returncode == 0, verify.stderr + verify.stdout
    paths = _entity_paths(rrds[0])
    expected = {"/" + e for e in ENTITY_PATHS if e not in ("collision/laco_prob", "world/objects")}
    assert expected <= paths, expected - paths
    assert any(p.startswith("/world/objects/") for p in paths)


@pytest.mark.slow
def test_run_cli_with_laco_and_plan_eval_metrics(tmp_path):
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgb.model import LacoConfig, LacoModel
    from lapp_model.rgb.network import LacoNetworkConfig
    from planning.plan_eval import main as plan_eval
    from planning.run import main

    model = tmp_path / "model"
    cfg = LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=32, patch_size=8, width=32, layers=1, heads=2),
        text_encoder=TextEncoderSpec(kind="scratch", context_length=8, width=32, layers=1, heads=2),
        network=LacoNetworkConfig(d_model=32, n_layers=1, n_heads=2, state_hidden=(64,), head_hidden=(32,)))
    export_model(LacoModel(cfg), model)
    out = tmp_path / "laco"
    assert main(["--task", "reach_1lang", "--planner", "trajopt", "--collision", "laco", "--model", str(model),
                 "--problems", "1", "--out", str(out)]) == 0
    row = json.loads((out / "results.json").read_text())[0]
    assert row["collision"] == "laco" and np.isfinite(row["laco_prob_max"])
    assert "condition_time" not in row  # wall-clock seconds are in the run record, apart from the hashed results
    times = json.loads((out / TIMINGS_NAME).read_text())["problems"][row["problem_id"]]
    assert times["condition_time"] > 0 and times["plan_time"] > 0
    rrd = out / f"{row['problem_id']}.rrd"
    assert "/collision/laco_prob" in _entity_paths(rrd)

    metrics_out = tmp_path / "eval"
    assert plan_eval(["--tasks", "reach_1lang,push_1lang", "--planners", "trajopt,rrtconnect", "--problems", "1",
                      "--no-rerun", "--model", str(model), "--out", str(metrics_out)]) == 0
    metrics = json.loads((metrics_out / "metrics.json").read_text())
    run_record = json.loads((metrics_out / "metrics.run.json").read_text())
    assert run_record["wall_time_s"] > 0
    for task in ("reach_1lang", "push_1lang"):
        assert set(metrics[task]) == {"trajopt-ground_truth", "rrtconnect-ground_truth", "trajopt-laco"}
        assert metrics[task]["trajopt-ground_truth"]["success_rate"] == 1.0
        assert metrics[task]["trajopt-ground_truth"]["violation_rate"] == 0.0
        assert "median_plan_time" not in metrics[task]["rrtconnect-ground_truth"]
        assert run_record[task]["rrtconnect-ground_truth"]["median_plan_time"] >= 0
    assert (metrics_out / "reach_1lang-trajopt-laco" / "results.parquet").exists()
    assert not list(metrics_out.rglob("*.rrd"))


def test_run_cli_rejects_bad_input(tmp_path, capsys):
    from planning.run import main

    for argv, message in (
            (["--task", "reach_1lang", "--collision", "laco", "--out", str(tmp_path), "--problems", "1"], "--model"),
            (["--task", "reach_1lang", "--collision", "laco", "--model", str(tmp_path), "--out", str(tmp_path)],
             "no config.json"),
            (["--task", "reach_1lang", "--scenes", str(tmp_path), "--out", str(tmp_path)], "scenes-")):
        assert main(argv) == 1  # one line on stderr, no traceback (lapp_data.cli.user_errors)
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_rerun_cli_is_available():
    assert RERUN.exists(), f"{RERUN}: the rerun CLI ships with rerun-sdk (pip install rerun-sdk)"


def test_a_class_group_push_finds_its_scenes_in_a_long_list_of_others():
    """A dataset's scene list ordered by render split: the held-out-class scenes come after 45 others, further
    than one problem's window of scenes from most places; the push of a held-out class is drawn among them."""
    from lapp_sim.scene_sampler import SamplerConfig, SceneSampler

    seen = SceneSampler(SamplerConfig(category_split="train", split_name="train"))
    held_out = SceneSampler(SamplerConfig(category_split="held_out", split_name="unseen_class"))
    scenes = [(f"train-{i}", seen.sample(i)) for i in range(45)] + \
             [(f"held-{i}", held_out.sample(100 + i)) for i in range(3)]
    gen = ProblemGenerator("push_held_out_class", seed=0, scenes=ProblemScenes(scenes))
    p = gen.problem(0)
    assert p.scene_id.startswith("held-") and is_held_out_class(p.scene.objects[p.target].category)
    assert "no object of the task's classes" not in gen.stats["rejected"], "only scenes of its classes are tried"
    with pytest.raises(ProblemGenerationError, match="none of the 45 scenes has an object of a held-out class"):
        ProblemGenerator("push_held_out_class", seed=0, scenes=ProblemScenes(scenes[:45])).problem(0)
