"""A small but complete ``make run``: every output the notebooks read, made by the real stages on tiny data.

``make_small_outputs(root, sim2real_shards)`` lays out what ``dvc repro`` leaves in a checkout, under ``root``:

- ``datasets/sim_train``, ``datasets/sim_unseen_class``: rendered episodes (``sim_render``);
- ``datasets/shards``: their shards (``build_shards``, with large val / test fractions so a handful
  of scenes fills every split);
- ``outputs/train/tiny/dvclive``: two steps of the RGB-D profile with its DVCLive logger, a tiny
  network (``lapp_model fit``), and its export ``models/tiny``; ``models/tiny_baseline``, its
  best-validation checkpoint exported as a second model (the tables' baseline row);
- ``datasets/shards_s2r``: Table 5's dataset (``tests.support.sim2real``: twin and proxy-real test scenes),
  copied in from the session's build;
- ``outputs/eval``: ``lapp_model.evaluation.cli`` as the DVC stage ``evaluate`` runs it, with the
  point-cloud checker and Table 5 (``--sim2real-shards``; ``models/tiny_baseline`` stands in for the twin
  model, ``models/tiny`` for the fine-tuned one);
- ``outputs/plan_eval`` and ``outputs/plan_eval.json``: ``planning.plan_eval``, TrajOpt with the
  ground truth and with LACO, one problem per task, with recordings.

So a notebook run with its default parameters in ``root`` reads what it reads in a real checkout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from tests.support.paths import ROOT
from tests.support.trained_models import TINY_RGBD

TRAIN_RUN = "tiny"
PLAN_TASKS = "reach_nolang,reach_1lang"


def make_small_outputs(root: Path, sim2real_shards: Path) -> Path:
    """Lay out the small ``make run`` under ``root``; ``sim2real_shards`` is Table 5's dataset (copied in)."""
    from lapp_model.__main__ import main as lapp_model_cli
    from lapp_model.evaluation import cli as evaluate
    from lapp_model.training.checkpoint import export_checkpoint
    from pipelines import build_shards, sim_render
    from planning.plan_eval import main as plan_eval

    datasets, outputs, models = root / "datasets", root / "outputs", root / "models"
    for split, scenes, seed in (("train", 6, 3), ("unseen_class", 2, 4)):
        assert sim_render.main(["--split", split, "--scenes", str(scenes), "--seed", str(seed), "--states-per-scene",
                                "12", "--out", str(datasets / f"sim_{split}")]) == 0
    (root / "shards.yaml").write_text(yaml.safe_dump({"splits": {"val_fraction": 0.2, "test_fraction": 0.4}}))
    assert build_shards.main(["--episodes", str(datasets / "sim_train"), str(datasets / "sim_unseen_class"),
                              "--config", str(root / "shards.yaml"), "--out", str(datasets / "shards")]) == 0

    run = outputs / "train" / TRAIN_RUN
    run.mkdir(parents=True)
    config = yaml.safe_load((ROOT / "configs/laco_rgbd_quick.yaml").read_text())
    config["model"]["text_encoder"] = {"kind": "scratch", "width": 32, "layers": 1, "heads": 2, "context_length": 16}
    config["model"]["rgbd_network"] = {**TINY_RGBD, "grounding": "cross_attention"}
    config["model"]["category_weight"] = 0.0
    config["model"]["colour_weight"] = 0.0  # cross-attention grounding has no sentence space to align colours in
    (run / "tiny.yaml").write_text(yaml.safe_dump(config))
    lapp_model_cli(["fit", "-c", str(run / "tiny.yaml"), "--data.shards", str(datasets / "shards"),
                    "--data.feature_cache_dir", str(root / "cache"), "--data.contexts_per_batch", "4",
                    "--data.max_val_samples", "128", "--trainer.num_sanity_val_steps", "0",
                    "--trainer.max_steps", "2", "--trainer.val_check_interval", "1", "--trainer.log_every_n_steps", "1",
                    "--trainer.default_root_dir", str(run),
                    "--trainer.logger.init_args.dir", str(run / "dvclive"),
                    "--trainer.callbacks.init_args.dirpath", str(run / "checkpoints")])
    export_checkpoint(run / "checkpoints" / "last.ckpt", models / "tiny", datasets / "shards")
    export_checkpoint(run / "checkpoints" / "best.ckpt", models / "tiny_baseline", datasets / "shards")

    shutil.copytree(sim2real_shards, datasets / "shards_s2r")
    assert evaluate.main(["--model", str(models / "tiny"), "--baseline", str(models / "tiny_baseline"),
                          "--point-checker", "--shards", str(datasets / "shards"), "--out", str(outputs / "eval"),
                          "--sim2real-shards", str(datasets / "shards_s2r"),
                          "--twin-model", str(models / "tiny_baseline"), "--finetuned-model", str(models / "tiny")]) == 0
    assert plan_eval(["--tasks", PLAN_TASKS, "--planners", "trajopt", "--problems", "1",
                      "--model", str(models / "tiny"), "--scenes", str(datasets / "shards"),
                      "--out", str(outputs / "plan_eval"), "--metrics", str(outputs / "plan_eval.json")]) == 0
    return root
