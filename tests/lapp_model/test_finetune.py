"""Fine-tuning from an export (issue 14 item 3): ``fit -c configs/laco_finetune.yaml --model.init_from``.

One tiny dataset holds sim, twin (the default rig's YCB objects) and real (``ingest_real``) scenes;
a tiny RGB-D model trained on its sim scenes is exported, then fine-tuned on twin + real."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("rosbags")

from lapp_data.scene import CameraSpec
from pipelines import build_shards, ingest_real, sim_render
from tests.support.bags import realsense_ros_episode
from tests.support.trained_models import TINY_RGBD, fit_rgbd as _fit

RIG = "configs/rigs/xarm7_d435_table.yaml"
REAL_RECORDINGS = ("desk_a", "desk_b", "desk_c", "desk_d")
FINE_TUNE_SPLITS = ["real_train", "twin_train"]


@pytest.fixture(scope="module")
def mixed_shards(tmp_path_factory):
    """Sim, twin and real episodes built into one dataset (build_shards takes several --episodes)."""
    root = tmp_path_factory.mktemp("finetune")
    assert sim_render.main(["--scenes", "6", "--seed", "11", "--states-per-scene", "12",
                            "--out", str(root / "sim_train")]) == 0
    assert sim_render.main(["--split", "twin", "--rig", RIG, "--scenes", "3", "--frames-per-scene", "2",
                            "--seed", "5", "--states-per-scene", "12", "--out", str(root / "sim_twin")]) == 0
    recordings = root / "recordings"
    recordings.mkdir()
    camera = CameraSpec.look_at((1.0, 0.0, 0.8), (0.4, 0.0, 0.0), 60.0, 8, 6).pose  # over the table
    for name in REAL_RECORDINGS:
        realsense_ros_episode(recordings, name=name, n_frames=2, n_states=6,
                              objects=[{"category": "mustard", "colour": "yellow"},
                                       {"category": "spam", "colour": "blue"}],
                              camera_pose={"position": list(camera.position), "orientation": list(camera.orientation)})
    assert ingest_real.main(["--input", str(recordings), "--out", str(root / "real")]) == 0
    assert build_shards.main(["--episodes", str(root / "sim_train"), str(root / "sim_twin"), str(root / "real"),
                              "--out", str(root / "shards")]) == 0
    return root / "shards"


@pytest.fixture(scope="module")
def exported(mixed_shards, tmp_path_factory):
    """A tiny RGB-D model trained on the dataset's sim scenes only, exported."""
    from lapp_model.training.checkpoint import export_checkpoint

    out = tmp_path_factory.mktemp("export")
    ckpt = _fit(mixed_shards, out / "run", category_weight=0.5)
    return export_checkpoint(ckpt, out / "model", mixed_shards)


def _fine_tune(shards: Path, model: Path, out: Path, *extra: str) -> Path:
    """``configs/laco_finetune.yaml`` with the tiny network, a few steps, from ``model``."""
    from lapp_model.__main__ import main

    out.mkdir(parents=True, exist_ok=True)
    config = yaml.safe_load(Path("configs/laco_finetune.yaml").read_text())
    config["model"]["rgbd_network"] = dict(TINY_RGBD)
    (out / "tiny.yaml").write_text(yaml.safe_dump(config))
    main(["fit", "-c", str(out / "tiny.yaml"), "--model.init_from", str(model), "--data.shards", str(shards),
          "--data.val_splits", "[real_train]", "--data.test_splits", "[real_train]",
          "--data.feature_cache_dir", str(out / "cache"), "--data.contexts_per_batch", "4",
          "--trainer.max_steps", "4", "--trainer.val_check_interval", "4", "--trainer.default_root_dir", str(out),
          "--trainer.logger", "false", "--trainer.callbacks", "null",
          "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
          f"--trainer.callbacks.dirpath={out / 'ck'}", "--trainer.callbacks.save_last=true", *extra])
    return out / "ck" / "last.ckpt"


def _module(**kwargs):
    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.rgbd.network import RgbdNetworkConfig
    from lapp_model.training.module import LacoTrainingModule

    network = {**TINY_RGBD, **kwargs.pop("network", {})}
    text = yaml.safe_load(Path("configs/laco_rgbd_quick.yaml").read_text())["model"]["text_encoder"]  # as _fit's
    return LacoTrainingModule(text_encoder=TextEncoderSpec(**text), rgbd_network=RgbdNetworkConfig(**network),
                              **kwargs)


def _network_tensors(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.network.state_dict().items()}


@pytest.mark.slow
def test_the_dataset_holds_sim_twin_and_real_splits(mixed_shards):
    from lapp_data.dataset import LappDataset

    splits = LappDataset.open(mixed_shards).manifest.splits
    assert {"train", *FINE_TUNE_SPLITS} <= set(splits), splits


@pytest.mark.slow
def test_fine_tuning_starts_from_exactly_the_exports_weights(exported, mixed_shards):
    from lapp_model import load
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.vocabulary import training_vocabulary

    reference = load(exported)
    module = _module(init_from=str(exported))
    theirs, ours = _network_tensors(reference), _network_tensors(module.model)
    assert theirs.keys() == ours.keys()
    assert all(torch.equal(theirs[k], ours[k]) for k in theirs)
    assert module.model.config.network.anchor_phrases == reference.config.network.anchor_phrases
    assert torch.equal(module.model.network.anchors, reference.network.anchors)
    # attaching the data takes the export's folded-in sampling prior out of the y_l bias, nothing else
    index = load_shard_index(mixed_shards)
    module.attach_data(index, None, collision_weight=3.0, train_splits=("train",))
    assert module.model.config.network.anchor_phrases == training_vocabulary(index, ["train"])
    changed = [k for k in theirs if not torch.equal(theirs[k], module.model.network.state_dict()[k])]
    last_bias = [k for k in theirs if k.startswith("head.") and k.endswith(".bias")][-1]
    assert changed == [last_bias]
    shift = module.model.network.state_dict()[last_bias] - theirs[last_bias]
    assert torch.allclose(shift, torch.tensor([math.log(3.0), 0.0]))


@pytest.mark.slow
def test_the_anchors_are_the_exports_then_the_new_datas(exported, mixed_shards):
    from lapp_model import load
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.vocabulary import training_vocabulary

    inherited = load(exported).config.network.anchor_phrases
    index = load_shard_index(mixed_shards)
    new = training_vocabulary(index, FINE_TUNE_SPLITS)
    assert set(new) - set(inherited), "the twin and real scenes bring names the sim model never saw"
    module = _module(init_from=str(exported))
    module.attach_data(index, None, collision_weight=3.0, train_splits=tuple(FINE_TUNE_SPLITS))
    anchors = module.model.config.network.anchor_phrases
    assert anchors[:len(inherited)] == inherited
    assert anchors[len(inherited):] == tuple(p for p in new if p not in inherited)
    tokens, _ = module.model.text_encoder(list(anchors))  # worded as prompts are: the keys
    assert torch.allclose(module.model.network.anchor_keys, tokens[:, 0], atol=1e-6)
    bare = module.model.point_space_embeddings(anchors)
    assert torch.allclose(module.model.network.anchors, bare, atol=1e-6)
    # without an export the anchors are the training data's vocabulary, as before
    fresh = _module()
    fresh.attach_data(index, None, collision_weight=3.0, train_splits=tuple(FINE_TUNE_SPLITS))
    assert fresh.model.config.network.anchor_phrases == new


@pytest.mark.slow
def test_fine_tuning_keeps_frozen_parts_and_trains_the_rest(exported, mixed_shards, tmp_path):
    from lapp_model import load
    from lapp_model.training.checkpoint import export_checkpoint

    ckpt = _fine_tune(mixed_shards, exported, tmp_path)
    tuned = load(export_checkpoint(ckpt, tmp_path / "tuned", mixed_shards))
    before, after = _network_tensors(load(exported)), _network_tensors(tuned)
    frozen = [k for k in before if k.split(".", 1)[0] in ("point_in", "edges")]
    assert frozen and all(torch.equal(before[k], after[k]) for k in frozen)
    trained = [k for k in before if k not in frozen]
    assert sum(not torch.equal(before[k], after[k]) for k in trained) >= len(trained) // 2
    assert set(load(exported).config.network.anchor_phrases) < set(tuned.config.network.anchor_phrases)


@pytest.mark.slow
def test_a_config_unlike_the_export_is_refused_naming_file_and_field(exported):
    from lapp_model.export import ModelLoadError

    with pytest.raises(ModelLoadError, match=rf"^{exported / 'config.json'}: network.d_point is 16, "
                                             r"the config asks 32$"):
        _module(init_from=str(exported), network={"d_point": 32})
    with pytest.raises(ModelLoadError, match=r"config.json: network.radii is \[.*\], the config asks \[0.05\]$"):
        _module(init_from=str(exported), network={"radii": (0.05,)})
    with pytest.raises(ModelLoadError, match=r"config.json: kind is \"rgbd\", the config asks \"rgb\""):
        from lapp_model.training.module import LacoTrainingModule

        LacoTrainingModule(init_from=str(exported))


def test_an_unknown_part_to_freeze_is_refused_with_the_parts_there_are():
    from lapp_model.training.warm_start import FreezeError

    with pytest.raises(FreezeError, match=r"model.freeze: 'point_encoder' is not a part of the network; "
                                          r"its parts are .*edges.*point_in"):
        _module(freeze=["point_encoder"])
    module = _module(freeze=["edges.0", "link_embed"])
    frozen = {k for k, p in module.model.network.named_parameters() if not p.requires_grad}
    assert frozen and all(k.startswith("edges.0.") or k == "link_embed" for k in frozen)


def _split_counts(batches, split_of_context) -> list[dict[str, int]]:
    return [{s: int(n) for s, n in zip(*np.unique(split_of_context[b], return_counts=True))} for b in batches]


def test_split_weights_give_each_batch_the_mix_asked_for():
    from lapp_model.training.samplers import ImageGroupedBatches

    # 40 images of split a and 5 of b, two contexts each; 8 images a batch, b weighted 3:1
    image_of_context = np.repeat(np.arange(45), 2)
    split_of_context = np.where(image_of_context < 40, "a", "b")
    sampler = ImageGroupedBatches(image_of_context, 8, 1, seed=4, split_of_context=split_of_context,
                                  split_weights={"a": 1.0, "b": 3.0})
    epoch = list(sampler)
    assert len(epoch) == len(sampler) == 45 // 8
    counts = _split_counts(epoch, split_of_context)
    assert all(c == {"a": 2, "b": 6} for c in counts)
    images_b = image_of_context[np.concatenate(epoch)][split_of_context[np.concatenate(epoch)] == "b"]
    assert set(images_b) == set(range(40, 45)), "the small split repeats, every image of it drawn"
    again = ImageGroupedBatches(image_of_context, 8, 1, seed=4, split_of_context=split_of_context,
                                split_weights={"a": 1.0, "b": 3.0})
    assert list(again) == epoch, "deterministic by seed and epoch"
    assert list(sampler) != epoch, "the next epoch draws afresh"
    # a share that does not divide the batch: every batch within one image of it, the epoch within one
    odd = ImageGroupedBatches(image_of_context, 8, 1, seed=4, split_of_context=split_of_context,
                              split_weights={"a": 0.7, "b": 0.3})
    counts = _split_counts(list(odd), split_of_context)
    assert all(abs(c.get("b", 0) - 0.3 * 8) < 1 for c in counts)
    assert abs(sum(c.get("b", 0) for c in counts) - 0.3 * 8 * len(counts)) < 1


@pytest.mark.slow
def test_the_data_module_mixes_the_fine_tuning_splits(mixed_shards):
    from lapp_model.training.datamodule import DataConfigError, LacoDataModule

    dm = LacoDataModule(str(mixed_shards), train_splits=FINE_TUNE_SPLITS, val_splits=["real_train"],
                        test_splits=["real_train"], contexts_per_batch=8, contexts_per_image=2,
                        split_weights={"real_train": 1.0, "twin_train": 1.0})
    dm.setup("fit")
    loader = dm.train_dataloader()
    split_of_context = loader.dataset.split_of_context()
    counts = _split_counts(list(loader.batch_sampler), split_of_context)
    assert counts and all(c == {"real_train": 4, "twin_train": 4} for c in counts)
    for weights, message in [({"real_train": 1.0}, r"data.split_weights: weights for \['real_train'\], but "
                                                    r"data.train_splits is \['real_train', 'twin_train'\]"),
                             ({"real_train": 1.0, "twin_train": 0.0}, r"data.split_weights.twin_train: 0.0 is not "
                                                                      r"a positive number")]:
        bad = LacoDataModule(str(mixed_shards), train_splits=FINE_TUNE_SPLITS, contexts_per_batch=8,
                             split_weights=weights)
        with pytest.raises(DataConfigError, match=message):
            bad.setup("fit")


def test_the_twin_profile_is_the_finetuning_profile_on_twin_splits(capsys):
    """``-c configs/laco_finetune.yaml -c configs/laco_twin.yaml`` (dvc.yaml's twin model) resolves to a
    twin-only, unfrozen run writing under its own folder."""
    from lapp_model.__main__ import cli_main

    with pytest.raises(SystemExit) as stop:
        cli_main(["fit", "-c", "configs/laco_finetune.yaml", "-c", "configs/laco_twin.yaml", "--print_config"])
    assert stop.value.code in (0, None)
    config = yaml.safe_load(capsys.readouterr().out)
    assert config["model"]["freeze"] == [] and config["model"]["lr"] == pytest.approx(1e-3)
    assert config["model"]["rgbd_network"]["grounding"] == "phrase_similarity"
    data = config["data"]
    assert (data["train_splits"], data["val_splits"], data["test_splits"], data["split_weights"]) == \
        (["twin_train"], ["twin_val"], ["twin_test"], None)
    dirs = [c["init_args"]["dirpath"] for c in config["trainer"]["callbacks"] if "dirpath" in c["init_args"]]
    assert config["trainer"]["default_root_dir"] == "outputs/train/laco_twin"
    assert dirs == ["outputs/train/laco_twin/checkpoints"]
