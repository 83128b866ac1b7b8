"""The example that ships with the package (``planning.example``) and ``python -m planning.plan --example``:
made by the same code as the DVC stage from a small model and rendered held-out episodes, it loads, still
scores what it recorded, is refused when the model does not score, and ``--example`` plans it (status ok)."""

from __future__ import annotations

import fnmatch
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml

from lapp_data.episode import read_episode
from lapp_data.files import sha256_file
from planning import example as example_module
from planning.example import (
    EXAMPLE_DIR,
    EXAMPLE_FILE,
    FRAME_FILE,
    MODEL_FOLDER,
    ExampleConfig,
    ExampleError,
    build_example,
    load_example,
    score_example,
)
from planning.plan import main as plan_main
from planning.robot import RobotModel
from tests.support.paths import ROOT
from tests.support.trained_models import random_rgbd_laco

FREE = 0.6
"""Above every probability of the random-weight model: LACO calls every state free (test_plan_command's)."""


def _ours(err: str) -> list[str]:
    """stderr without the text encoder's weight-loading progress bar (sentence-transformers' own)."""
    return [line for line in err.strip().splitlines() if line.strip() and "Loading weights" not in line]


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> Path:
    """Two rendered held-out-instance scenes (seed 11), one RGB-D frame each, 24 labelled states."""
    from pipelines import sim_render

    out = tmp_path_factory.mktemp("example_episodes")
    assert sim_render.main(["--split", "unseen_instance", "--scenes", "2", "--seed", "11", "--states-per-scene",
                            "24", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A random-weight RGB-D LACO with the MiniLM phrase encoder, exported (test_plan_command's)."""
    return random_rgbd_laco(tmp_path_factory.mktemp("example_model"))


@pytest.fixture(scope="module")
def made(episodes, model_dir, tmp_path_factory):
    """(the example folder, its record), made with no score bar (a random model scores what it scores)."""
    out = tmp_path_factory.mktemp("example") / "example_data"
    record = build_example(model_dir, episodes, out, ExampleConfig(min_agreement=0.0, min_balanced_accuracy=0.0,
                                                                   laco_threshold=FREE))
    return out, record


def test_the_example_loads_and_still_scores_what_it_recorded(made, episodes, model_dir):
    out, record = made
    example = load_example(out)
    assert example.record == json.loads((out / EXAMPLE_FILE).read_text()) == json.loads(json.dumps(record))
    assert example.prompt == f"you may touch the {record['conditioned_prompt']}"
    assert example.laco_threshold == FREE and len(example.start) == 7 and len(example.goal.position) == 3
    rescored = score_example(example)
    for key in ("states", "agreement", "balanced_accuracy", "collision_rate"):
        assert rescored[key] == record["score"][key], key
    assert rescored["states"] == 24 and 0 < rescored["collision_rate"] < 1
    assert sha256_file(out / MODEL_FOLDER / "model.safetensors") == sha256_file(model_dir / "model.safetensors")
    assert record["check"] == {**record["check"], "status": "ok", "judged": "ok", "success": True}
    assert record["check"]["tip_error_mm"] <= 5.0

    cut, source = read_episode(out / FRAME_FILE), read_episode(episodes / record["frame"]["episode"])
    assert len(cut.images) == 1 and cut.scene == source.scene and cut.num_states == source.num_states
    np.testing.assert_array_equal(cut.images[0].depth_mm, source.images[0].depth_mm)
    np.testing.assert_array_equal(cut.images[0].capture_joints, source.images[0].capture_joints)
    assert cut.images[0].data == source.images[0].data and cut.images[0].camera == source.images[0].camera
    np.testing.assert_array_equal(cut.joints, source.joints)
    np.testing.assert_array_equal(cut.object_collision, source.object_collision)
    np.testing.assert_array_equal(cut.table_collision, source.table_collision)
    assert record["frame"]["episode_sha256"] == source.sha256


def test_the_example_is_small_and_every_file_is_package_data(made):
    out, _ = made
    files = [p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()]
    assert sum((out / f).stat().st_size for f in files) <= ExampleConfig().max_bytes
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["planning"]
    folder = EXAMPLE_DIR.relative_to(ROOT / "planning").as_posix()
    unshipped = [f for f in files if not any(fnmatch.fnmatchcase(f"{folder}/{f}", g) for g in globs)]
    assert not unshipped, f"pyproject.toml's package data leaves out {unshipped}"
    assert sorted(files) == sorted([EXAMPLE_FILE, FRAME_FILE, f"{MODEL_FOLDER}/config.json",
                                    f"{MODEL_FOLDER}/model.safetensors"])


def test_a_model_that_does_not_score_is_refused_and_nothing_is_written(made, episodes, model_dir, tmp_path, capsys):
    _, record = made
    out = tmp_path / "example_data"
    out.mkdir()
    (out / "kept.txt").write_text("an older example")
    bar = round(min(1.0, record["score"]["agreement"] + 0.01), 6)
    with pytest.raises(ExampleError, match="none of the 2 episode"):
        build_example(model_dir, episodes, out, ExampleConfig(min_agreement=bar, laco_threshold=FREE))
    assert [p.name for p in out.iterdir()] == ["kept.txt"]
    assert not list(tmp_path.glob("*.partial-*"))
    code = example_module.main(["--model", str(model_dir), "--episodes", str(episodes), "--out", str(out),
                                "--min-agreement", str(bar), "--threshold", str(FREE)])
    err = _ours(capsys.readouterr().err)
    assert code == 1 and len(err) == 1 and "agreement" in err[0] and "nothing written" in err[0], err


def test_example_plans_the_shipped_frame_with_its_prompt_and_goal(made, tmp_path, monkeypatch, capsys):
    folder, record = made
    monkeypatch.setattr(example_module, "EXAMPLE_DIR", folder)
    out = tmp_path / "plan"
    assert plan_main(["--example", "--out", str(out), "--no-rerun", "--no-mcap"]) == 0, capsys.readouterr().err
    doc = json.loads((out / "plan.json").read_text())
    assert doc["status"] == "ok" and doc["prompt"] == record["prompt"]
    assert doc["settings"]["laco_threshold"] == FREE and doc["frame"]["path"] == str(folder / FRAME_FILE)
    np.testing.assert_allclose(doc["start"], record["start"], atol=1e-12)
    q = np.asarray(doc["trajectory"]["q"])
    np.testing.assert_allclose(q[0], record["start"], atol=1e-12)
    tip = RobotModel.in_base_frame().tool_tip(q[-1])[0]
    np.testing.assert_allclose(tip, record["goal"]["position"], atol=5e-3)
    assert (out / "trajectory.csv").is_file()

    other = tmp_path / "other"  # a flag beside --example overrides the example's
    assert plan_main(["--example", "--out", str(other), "--no-rerun", "--no-mcap", "--goal-joints",
                      *[f"{v:g}" for v in q[len(q) // 2]]]) == 0
    assert json.loads((other / "plan.json").read_text())["goal_request"]["kind"] == "joints"


def test_example_without_the_folder_says_how_to_make_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(example_module, "EXAMPLE_DIR", tmp_path / "absent")
    assert plan_main(["--example", "--out", str(tmp_path / "plan")]) == 1
    err = _ours(capsys.readouterr().err)
    assert len(err) == 1 and "dvc repro example" in err[0] and str(tmp_path / "absent") in err[0], err
    assert not (tmp_path / "plan").exists()


def test_example_refuses_a_frame_flag_in_one_line(made, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(example_module, "EXAMPLE_DIR", made[0])
    assert plan_main(["--example", "--rig", "rig.yaml", "--out", str(tmp_path / "plan")]) == 1
    err = _ours(capsys.readouterr().err)
    assert len(err) == 1 and "--rig" in err[0] and "--example" in err[0], err


def test_without_example_the_plan_flags_are_required(capsys):
    with pytest.raises(SystemExit) as exc:
        plan_main(["--episode", "x.mcap"])
    assert exc.value.code == 2
    assert "--prompt, --model, --out, one of --goal-joints --goal-position" in capsys.readouterr().err


def test_the_stage_lists_every_planning_module_it_runs_and_its_output_is_gitignored():
    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["example"]
    assert stage["outs"] == [EXAMPLE_DIR.relative_to(ROOT).as_posix()]
    code = ("import sys, planning.example; print('\\n'.join(sorted(m.__file__ for n, m in sys.modules.items() "
            "if n.split('.')[0] == 'planning')))")
    loaded = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    modules = {Path(f).resolve().relative_to(ROOT).as_posix() for f in loaded.stdout.split()}
    missing = sorted(modules - set(stage["deps"]))
    assert not missing, f"dvc.yaml's example stage does not depend on {missing}, which it imports"
    ignored = subprocess.run(["git", "check-ignore", "-q", f"{EXAMPLE_DIR.relative_to(ROOT).as_posix()}/x.json"],
                             cwd=ROOT, check=False)
    assert ignored.returncode == 0, "planning/example_data is not gitignored"
