"""The RGB LACO end to end on a tiny dataset the tests make: fit (CLI), export, load, evaluate.

The dataset (``colour_shards``) and the rgb_checkpoint checkpoint (``rgb_checkpoint``) are built once per run
(``tests/lapp_model/conftest.py``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tests.support.trained_models import tiny_config


@pytest.mark.slow
def test_fast_dev_run_offline(colour_shards, tmp_path, monkeypatch):
    import socket

    from lapp_model.__main__ import main

    def no_network(*a, **k):
        raise AssertionError("LACO training tried to reach the network")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    # The quick profile as shipped (pretrained MiniLM text, scratch image tower), one batch.
    main(["fit", "-c", "configs/laco_rgb_quick.yaml", "--data.shards", str(colour_shards), "--data.val_splits", "[train]",
          "--data.num_workers", "0", "--trainer.fast_dev_run=true", "--trainer.logger", "false",
          "--trainer.callbacks", "null", "--trainer.default_root_dir", str(tmp_path),
          "--data.feature_cache_dir", str(tmp_path / "features")])
    assert list((tmp_path / "features").rglob("prompts-*.pt")), "frozen text features were not cached"


@pytest.mark.slow
def test_export_load_round_trip_matches_the_trained_module(rgb_checkpoint, colour_shards, tmp_path):
    from lapp_data.image_codec import decode_colour
    from lapp_model.export import load
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.checkpoint import export_checkpoint
    from lapp_model.training.module import LacoTrainingModule

    out = export_checkpoint(rgb_checkpoint, tmp_path / "model", colour_shards)
    config = json.loads((out / "config.json").read_text())
    assert config["dataset_manifest_sha256"] and config["image_encoder_fingerprint"]
    assert config["network"]["d_model"] == 32
    assert config["network"]["kinematics"]["subdivisions"] >= 1  # nested config survives the round trip
    loaded = load(out)
    module = LacoTrainingModule.load_from_checkpoint(str(rgb_checkpoint), map_location="cpu", weights_only=False)
    offset = float(module.y_l_logit_offset)
    assert offset == pytest.approx(-np.log(3.0))  # the quick profile draws collisions 3x as often
    module = module.model.eval()
    module.shift_collision_logit(offset)
    index = load_shard_index(colour_shards, splits=["train"])
    image = decode_colour(index.image_bytes[0])
    q = index.joints[:16]
    a = loaded.condition(image, "airplane").prob(q)
    b = module.condition(image, "airplane").prob(q)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    p, g = loaded.condition(image, "").prob_and_grad(q)
    assert p.shape == (16,) and g.shape == (16, 7) and torch.isfinite(g).all()


@pytest.mark.slow
def test_checkpoints_name_no_class_so_renaming_the_training_module_keeps_them_exportable(rgb_checkpoint):
    """``export`` builds the module from the class it imports and the checkpoint's
    hyper-parameters; a class path in the checkpoint would tie old checkpoints to old names
    (the module was ``LacoModule`` before it was ``LacoTrainingModule``)."""
    import zipfile

    checkpoint = torch.load(str(rgb_checkpoint), map_location="cpu", weights_only=True)
    assert "_class_path" not in checkpoint["hyper_parameters"]
    with zipfile.ZipFile(rgb_checkpoint) as archive:
        pickled = b"".join(archive.read(name) for name in archive.namelist() if name.endswith(".pkl"))
    assert b"TrainingModule" not in pickled and b"lapp_model.training.module" not in pickled


@pytest.mark.slow
def test_corrupt_or_mismatched_exports_fail_clearly(rgb_checkpoint, colour_shards, tmp_path):
    from lapp_model.export import ModelLoadError, load
    from lapp_model.training.checkpoint import export_checkpoint

    out = export_checkpoint(rgb_checkpoint, tmp_path / "model", colour_shards)
    weights = out / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-10] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(ModelLoadError, match="sha256 differs"):
        load(out)
    out = export_checkpoint(rgb_checkpoint, tmp_path / "model2", colour_shards)
    config = json.loads((out / "config.json").read_text())
    config["network"]["d_model"] = 64
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(ModelLoadError, match="do not fit the network"):
        load(out)
    with pytest.raises(ModelLoadError, match="no config.json"):
        load(tmp_path)


@pytest.mark.slow
def test_evaluate_writes_the_paper_tables(rgb_checkpoint, colour_shards, tmp_path):
    from lapp_model.evaluation.cli import main as evaluate
    from lapp_model.training.checkpoint import export_checkpoint

    model = export_checkpoint(rgb_checkpoint, tmp_path / "model", colour_shards)
    assert evaluate(["--model", str(model), "--shards", str(colour_shards), "--out", str(tmp_path / "eval"),
                     "--baseline", str(model)]) == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    gt = metrics["ground_truth"]["by_n_conditioned"]
    assert gt and all(m["accuracy"] == 1.0 for m in gt.values())
    laco = metrics["models"]["LACO"]
    assert 0.0 <= laco["overall"]["accuracy"] <= 1.0
    assert "test_unseen_class" in laco["by_split"]
    tables = (tmp_path / "eval" / "tables.md").read_text()
    for heading in ("Accuracy per number of conditioned objects", "Language generalisation", "Unseen objects",
                    "Backbones", "not run here: needs the pretrained CLIP"):
        assert heading in tables


def test_feature_cache_is_keyed_by_encoder_fingerprint(colour_shards, tmp_path):
    from lapp_model.backbones import TextEncoderSpec, build_text_encoder
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.feature_bank import FeatureBank

    index = load_shard_index(colour_shards, splits=["train"])

    class Model:  # the parts of LacoModel the bank reads
        def __init__(self, seed):
            from lapp_model.backbones import ImageEncoderSpec, build_image_encoder

            self.image_encoder = build_image_encoder(ImageEncoderSpec(kind="scratch", image_size=32, patch_size=16,
                                                                      width=32, layers=1, heads=2))
            self.text_encoder = build_text_encoder(TextEncoderSpec(kind="scratch", width=32, layers=1, heads=2,
                                                                   context_length=16, seed=seed))
            self.text_encoder.trainable = False

    first = FeatureBank.build(index, Model(0), tmp_path)
    again = FeatureBank.build(index, Model(0), tmp_path)
    torch.testing.assert_close(first.text_tokens, again.text_tokens)
    other = FeatureBank.build(index, Model(1), tmp_path)
    assert not torch.equal(first.text_tokens, other.text_tokens)
    assert len(list(tmp_path.rglob("prompts-*.pt"))) == 2


def test_context_batches_hold_every_state_of_each_context(colour_shards):
    """Grouped training sees exactly the per-sample dataset, regrouped by (image, prompt)."""
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.datamodule import ContextDataset, collate_contexts

    index = load_shard_index(colour_shards, splits=["train"])
    rows = index.select(["train"])
    contexts = ContextDataset(index, rows, with_pixels=True)
    seen = []
    for i in range(len(contexts)):
        item = contexts[i]
        members = rows[(index.sample_image[rows] == int(item["image"])) & (index.sample_prompt[rows] == int(item["prompt"]))]
        assert len(item["q"]) == len(members)
        np.testing.assert_array_equal(item["q"].numpy(), index.joints[index.sample_state[members]])
        np.testing.assert_array_equal(item["y_l"].numpy(), index.y_l[members])
        seen.extend(members.tolist())
    assert sorted(seen) == sorted(rows.tolist())
    batch = collate_contexts([contexts[0], contexts[1]])
    k = max(len(contexts[0]["q"]), len(contexts[1]["q"]))
    assert batch["q"].shape == (2, k, 7) and batch["pixels"].shape[0] == 2
    assert batch["valid"].sum() == len(contexts[0]["q"]) + len(contexts[1]["q"])
    assert not batch["y_l"][~batch["valid"]].any()


def test_context_state_subsets_are_drawn_from_the_context(colour_shards):
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.datamodule import ContextDataset

    index = load_shard_index(colour_shards, splits=["train"])
    rows = index.select(["train"])
    full = ContextDataset(index, rows, with_pixels=False)
    sub = ContextDataset(index, rows, with_pixels=False, max_states=3)
    item, whole = sub[0], full[0]
    assert len(item["q"]) == min(3, len(whole["q"]))
    whole_q = {tuple(q) for q in whole["q"].numpy().tolist()}
    assert all(tuple(q) in whole_q for q in item["q"].numpy().tolist())


@pytest.mark.slow
def test_objectness_loss_trains_the_image_tower(colour_shards, tmp_path):
    """The training-only objectness head: fit runs with it, logs it, and it is not exported."""
    from lapp_model.__main__ import main
    from lapp_model.export import load
    from lapp_model.training.checkpoint import export_checkpoint

    main(["fit", "-c", str(tiny_config(tmp_path / "tiny.yaml")), "--data.shards", str(colour_shards),
          "--data.val_splits", "[train]", "--data.num_workers", "0", "--trainer.max_steps", "2",
          "--trainer.val_check_interval", "2", "--trainer.default_root_dir", str(tmp_path),
          "--trainer.logger", "false", "--trainer.callbacks", "null",
          "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
          f"--trainer.callbacks.dirpath={tmp_path / 'ck'}", "--trainer.callbacks.save_last=true",
          "--model.image_objectness_weight", "1.0", "--model.image_encoder.trainable", "true"])
    ckpt = torch.load(tmp_path / "ck" / "last.ckpt", weights_only=False)
    assert any(k.startswith("objective.objectness.") for k in ckpt["state_dict"])
    out = export_checkpoint(tmp_path / "ck" / "last.ckpt", tmp_path / "model", shards=colour_shards)
    model = load(out)
    assert not any("objectness" in k for k in model.state_dict())


@pytest.mark.slow
def test_grouped_validation_scores_the_same_samples_as_per_sample_validation(colour_shards, tmp_path):
    """With ``contexts_per_batch`` validation runs whole contexts through forward_grouped: the
    same predictions, labels and loss as one sample per row, and the same capped samples."""
    import yaml

    from lapp_data.specs import from_dict
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.rgb.network import LacoNetworkConfig
    from lapp_model.training.datamodule import LacoDataModule
    from lapp_model.training.module import LacoTrainingModule

    model_cfg = yaml.safe_load(tiny_config(tmp_path / "tiny.yaml").read_text())["model"]
    torch.manual_seed(0)
    module = LacoTrainingModule(image_encoder=from_dict(ImageEncoderSpec, model_cfg["image_encoder"], "image_encoder"),
                        text_encoder=from_dict(TextEncoderSpec, model_cfg["text_encoder"], "text_encoder"),
                        network=from_dict(LacoNetworkConfig, model_cfg["network"], "network")).eval()
    outputs = {}
    for grouped in (False, True):
        dm = LacoDataModule(shards=str(colour_shards), val_splits=("train",), max_val_samples=None,
                            contexts_per_batch=3 if grouped else None, batch_size=7)
        dm.setup()
        module.attach_data(dm.index, None, 3.0)
        module.y_l_logit_offset.fill_(-np.log(3.0))
        with torch.no_grad():
            for batch in dm.val_dataloader():
                module._eval_step(batch)
        out = module._eval_outputs
        outputs[grouped] = {k: np.concatenate([o[k] for o in out]) for k in ("p", "y_l", "n")}
        outputs[grouped]["loss"] = sum(o["loss"] for o in out)
        module._eval_outputs = []
    flat, grouped = outputs[False], outputs[True]
    assert len(flat["p"]) == len(grouped["p"]) == len(dm.index.select(["train"]))
    for key in ("y_l", "n"):
        np.testing.assert_array_equal(np.sort(flat[key]), np.sort(grouped[key]))
    order_f = np.lexsort((flat["p"], flat["y_l"], flat["n"]))
    order_g = np.lexsort((grouped["p"], grouped["y_l"], grouped["n"]))
    np.testing.assert_allclose(flat["p"][order_f], grouped["p"][order_g], atol=1e-5)
    assert flat["loss"] == pytest.approx(grouped["loss"], rel=1e-5)
    flat_dm = LacoDataModule(shards=str(colour_shards), val_splits=("train",), max_val_samples=50)
    capped = LacoDataModule(shards=str(colour_shards), val_splits=("train",), max_val_samples=50, contexts_per_batch=3)
    flat_dm.setup()
    capped.setup()
    flat_q = np.concatenate([b["q"].numpy() for b in flat_dm.val_dataloader()])
    grouped_q = np.concatenate([b["q"][b["valid"]].numpy() for b in capped.val_dataloader()])
    assert len(flat_q) == len(grouped_q) == 50  # the same capped samples, regrouped
    np.testing.assert_array_equal(np.unique(flat_q, axis=0), np.unique(grouped_q, axis=0))


def test_image_grouped_batches_hold_several_prompts_of_each_image(colour_shards):
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.datamodule import ContextDataset
    from lapp_model.training.samplers import ImageGroupedBatches

    index = load_shard_index(colour_shards)
    contexts = ContextDataset(index, index.select(["train"]), with_pixels=False)
    image_of = contexts.image_of_context()
    sampler = ImageGroupedBatches(image_of, 4, 2, seed=0)
    epoch = list(sampler)
    assert len(epoch) == len(sampler) and all(len(b) == 4 for b in epoch)
    for batch in epoch:
        images = image_of[batch]
        assert len(set(images.tolist())) == 2 and all((images == i).sum() == 2 for i in set(images.tolist()))
    seen = [i for b in epoch for i in set(image_of[b].tolist())]
    assert len(seen) == len(set(seen)), "an epoch visits each image at most once"
    assert epoch != list(sampler), "each epoch draws a new order"
    assert list(ImageGroupedBatches(image_of, 4, 2, seed=0)) == epoch, "and it is seeded"
    with pytest.raises(ValueError, match="multiple"):
        ImageGroupedBatches(image_of, 5, 2, seed=0)
