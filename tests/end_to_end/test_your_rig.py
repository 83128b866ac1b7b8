"""``docs/YOUR_RIG.md`` end to end on small data: a user's rig with one object of their own given as a
mesh file, their recordings (proxy-real ones, ``make_proxy_real``, stand in for a D435's), ingest, the
twin render with their mesh, a tiny fine-tune, and ``planning.plan`` on one held-out frame.

Each stage runs through its real command line in-process, as the doc gives it. The registry of a rig's
own objects is per process, so it is cleared between stages, as a fresh command would start; every
stage that needs the object's words is given ``--rig`` as the doc says."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from lapp_data.shards import SplitConfig, assign_split
from lapp_sim.catalog import clear_user_categories
from pipelines import build_shards, ingest_real, make_proxy_real, sim_render, validate
from tests.support.paths import DEFAULT_RIG, ROOT
from tests.support.trained_models import TINY_RGBD

pytestmark = pytest.mark.slow

OBJECT = "widget tin"
GOAL = [0.5, -0.4, 0.0, 0.4, 0.0, 0.8, 0.0]
"""A goal in the joint limits, clear of the table (rad)."""
HOME = [0.000625, -0.591169, -0.001118, 0.176431, -0.003432, 0.767861, 0.002054]
"""The proxy recordings' capture configuration (the arm at home while the frames are taken)."""


@pytest.fixture(autouse=True)
def _fresh_registry():
    clear_user_categories()
    yield
    clear_user_categories()


def _user_rig(folder: Path) -> Path:
    """``my_rig/rig.yaml``: the default rig's table and calibrated D435, two YCB objects and a tin of the
    user's own, exported from CAD in millimetres (so ``scale: 0.001``)."""
    (folder / "meshes").mkdir(parents=True)
    trimesh.creation.cylinder(radius=35.0, height=110.0, sections=32).export(folder / "meshes" / "widget.obj")
    data = yaml.safe_load(DEFAULT_RIG.read_text())
    data["objects"] = ["mustard", "spam", {"name": OBJECT, "mesh": "meshes/widget.obj", "scale": 0.001,
                                           "colour": "blue", "synonyms": ["widget"]}]
    path = folder / "rig.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _twin_train_start(seed: int) -> int:
    """A twin scene index the split hash puts in twin_train (two scenes must train the twin model)."""
    return next(i for i in range(1000)
                if all(assign_split(f"sim-twin-s{seed}-{j:06d}", "twin", "twin", SplitConfig()) == "twin_train"
                       for j in (i, i + 1)))


def _fit(config: str, shards: Path, out: Path, *extra: str) -> Path:
    """``python -m lapp_model fit -c CONFIG`` with the tiny RGB-D network and a few steps, then ``export``."""
    from lapp_model.__main__ import main  # heavy (torch, Lightning): only when the test trains

    out.mkdir(parents=True)
    profile = yaml.safe_load((ROOT / config).read_text())
    profile["model"]["rgbd_network"] = {**profile["model"]["rgbd_network"], **TINY_RGBD}
    (out / "tiny.yaml").write_text(yaml.safe_dump(profile))
    main(["fit", "-c", str(out / "tiny.yaml"), "--data.shards", str(shards), "--data.val_splits", "[real_train]",
          "--data.test_splits", "[real_test]", "--data.feature_cache_dir", str(out / "cache"),
          "--data.contexts_per_batch", "4", "--trainer.max_steps", "3", "--trainer.val_check_interval", "3",
          "--trainer.default_root_dir", str(out), "--trainer.logger", "false", "--trainer.callbacks", "null",
          "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
          f"--trainer.callbacks.dirpath={out / 'ck'}", "--trainer.callbacks.save_last=true", *extra])
    assert main(["export", "--ckpt", str(out / "ck" / "last.ckpt"), "--out", str(out / "model"),
                 "--shards", str(shards)]) in (0, None)
    return out / "model"


def test_your_rig_from_recordings_to_a_trajectory(tmp_path, capsys):
    from planning import plan as plan_cli  # heavy (torch, cvxpy): imported by the one test that plans

    rig = _user_rig(tmp_path / "my_rig")

    # 1. recordings of the user's table, labelled (proxy-real bags + label files stand in for a D435's)
    recordings = tmp_path / "recordings"
    assert make_proxy_real.main(["--rig", str(rig), "--scenes", "2", "--test-scenes", "1", "--frames-per-scene", "1",
                                 "--states-per-scene", "12", "--out", str(recordings)]) == 0
    labels = [yaml.safe_load(p.read_text()) for p in sorted(recordings.glob("*.labels.yaml"))]
    assert all(OBJECT in [o["category"] for o in label["objects"]] for label in labels)
    clear_user_categories()

    # 2. ingest: the label files name the user's object, which the rig defines
    real = tmp_path / "datasets" / "real"
    assert ingest_real.main(["--input", str(recordings), "--out", str(real), "--rig", str(rig)]) == 0
    assert len(list(real.glob("real_*.mcap"))) == 2
    clear_user_categories()

    # 3. the twin render with the user's mesh
    twin = tmp_path / "datasets" / "sim_twin"
    assert sim_render.main(["--split", "twin", "--rig", str(rig), "--scenes", "2", "--start", str(_twin_train_start(0)),
                            "--states-per-scene", "12", "--out", str(twin)]) == 0
    clear_user_categories()

    # 4. one dataset, its vocabulary holding the user's words, and checked
    shards = tmp_path / "datasets" / "shards_mine"
    assert build_shards.main(["--episodes", str(twin), str(real), "--rig", str(rig), "--out", str(shards)]) == 0
    card = json.loads((shards / "manifest.json").read_text())
    assert card["vocabulary"][OBJECT]["synonyms"] == ["widget"]
    assert {"twin_train", "real_train", "real_test"} <= set(card["counts"]["scenes"])
    clear_user_categories()
    assert validate.main([str(shards), "--rig", str(rig)]) == 0
    clear_user_categories()

    # 5. a twin-trained model, fine-tuned on the recordings (configs/laco_finetune.yaml), both tiny
    base = _fit("configs/laco_rgbd_quick.yaml", shards, tmp_path / "train" / "base", "--data.train_splits",
                "[twin_train]")
    model = _fit("configs/laco_finetune.yaml", shards, tmp_path / "train" / "finetune", "--model.init_from", str(base))
    config = json.loads((model / "config.json").read_text())
    assert OBJECT in config["rgbd_network"]["anchor_phrases"]  # the model learned the user's name

    # 6. plan on the held-out recording's frame, the prompt in the user's own word for their object
    out = tmp_path / "my_plan"
    capsys.readouterr()
    # a three-step model is no collision function: the threshold lets its guesses pass, so the test follows
    # the path through the commands (what a trained model decides is plan_eval_proxy's to measure)
    code = plan_cli.main(["--recording", str(recordings / "proxy_00000.bag"), "--rig", str(rig),
                          "--prompt", "you may push the widget", "--model", str(model),
                          "--goal-joints", *map(str, GOAL), "--threshold", "0.99", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert f"snaps to {OBJECT}" in printed
    result = json.loads((out / "plan.json").read_text())
    assert result["status"] == "ok"
    rows = list(csv.reader((out / "trajectory.csv").open()))
    assert rows[0] == ["t", *(f"q{i}" for i in range(1, 8))]
    table = np.array(rows[1:], dtype=float)
    assert table[0, 0] == 0.0 and np.all(np.diff(table[:, 0]) > 0)
    np.testing.assert_allclose(table[0, 1:], HOME, atol=1e-6)
    np.testing.assert_allclose(table[-1, 1:], GOAL, atol=1e-6)
    assert (out / "plan.mcap").is_file() and (out / "plan.rrd").is_file()
