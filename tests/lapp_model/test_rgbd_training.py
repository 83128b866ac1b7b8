"""The RGB-D LACO profile end to end on a tiny rendered dataset: fit (CLI), export, load, condition.

The dataset (``rgbd_shards``, 8 rendered scenes) is built once per run (``tests/lapp_model/conftest.py``)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
import yaml

from pipelines import build_shards
from tests.support.scenes import random_configs
from tests.support.shards import write_test_episodes
from tests.support.trained_models import TINY_RGBD, fit_rgbd as _fit


@pytest.mark.slow
def test_fit_export_load_and_condition_on_the_datasets_frame(rgbd_shards, tmp_path):
    from lapp_model import load
    from lapp_model.training.checkpoint import export_checkpoint
    from lapp_model.inputs.point_bank import index_frame
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.model import RgbdLacoModel
    from lapp_model.training.module import LacoTrainingModule

    ckpt = _fit(rgbd_shards, tmp_path)
    trained = LacoTrainingModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    assert trained.model.kind == "rgbd"
    export_checkpoint(ckpt, tmp_path / "model", rgbd_shards)
    model = load(tmp_path / "model")
    assert isinstance(model, RgbdLacoModel)
    index = load_shard_index(rgbd_shards)
    frame = index_frame(index, 0)
    q = random_configs(16, seed=3)
    p, grad = model.condition(frame, "you may touch the mug").prob_and_grad(q)
    assert p.shape == (16,) and grad.shape == (16, 7) and torch.isfinite(grad).all()
    # the export folds the oversampling offset into the head: the exported model's logit is the
    # trained module's corrected one
    points = model.frame_points(frame)
    raw = trained.model.condition(frame, "you may touch the mug", points=points).logits(q).y_l
    exported = model.condition(frame, "you may touch the mug", points=points).logits(q).y_l
    assert torch.allclose(exported, raw + trained.y_l_logit_offset, atol=1e-5)
    # the anchor vocabulary is the training scenes' names with their palettes' colours, and travels
    # from the run through the checkpoint into the export (computed again from the frozen encoder)
    from lapp_model.rgbd.vocabulary import training_vocabulary

    vocabulary = training_vocabulary(index, ["train"])
    assert vocabulary and all(len(p.split()) <= 3 for p in vocabulary)
    assert trained.model.config.network.anchor_phrases == vocabulary
    assert model.config.network.anchor_phrases == vocabulary
    assert torch.allclose(model.network.anchors, trained.model.network.anchors)
    assert model.network.anchors.shape[0] == len(vocabulary)


@pytest.mark.slow
def test_the_point_bank_holds_mask_targets_and_the_no_language_baseline_trains(rgbd_shards, tmp_path):
    from lapp_model.inputs.point_bank import PointBank
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.network import XARM7_CHAIN
    from lapp_model.rgbd.scene_points import ScenePointsConfig

    index = load_shard_index(rgbd_shards)
    bank = PointBank.build(index, XARM7_CHAIN, ScenePointsConfig(), tmp_path / "points", workers=1)
    again = PointBank.build(index, XARM7_CHAIN, ScenePointsConfig(), tmp_path / "points", workers=1)
    assert torch.equal(bank.xyz, again.xyz), "the second build reads the cache"
    on_objects = (bank.segment >= 1) & (bank.segment < 65535)
    assert on_objects[bank.valid].float().mean() > 0.5
    _labelled, is_object, allowed = bank.targets(torch.tensor([0, 0]), torch.tensor([0, 0b1]))
    assert not allowed[0].any(), "nothing allowed, no allowed point"
    assert torch.equal(allowed[1], is_object[1] & (bank.segment[0] == 1))
    assert (_fit(rgbd_shards, tmp_path / "nolang", use_language=False)).exists()


@pytest.mark.slow
def test_augmented_training_runs_and_stays_out_of_evaluation_and_the_export(rgbd_shards, tmp_path):
    """Training steps turn and re-light the frames (lapp_model.rgbd.augmentation); validation reads
    the recorded frames, and the export carries no trace of the augmentation."""
    from lapp_model.export import read_config
    from lapp_model.training.checkpoint import export_checkpoint
    from lapp_model.rgbd.augmentation import PointAugmentation
    from lapp_model.training.module import LacoTrainingModule

    ckpt = _fit(rgbd_shards, tmp_path, augmentation={"yaw_deg": 45.0, "brightness": 0.2})
    module = LacoTrainingModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    assert module.objective.augmentation == PointAugmentation(yaw_deg=45.0, brightness=0.2)
    export_checkpoint(ckpt, tmp_path / "model", rgbd_shards)
    assert "augmentation" not in json.dumps(read_config(tmp_path / "model"))

    # one batch of two contexts through the module: the training path moves with the draw, evaluation's does not
    from lapp_model.inputs.point_bank import PointBank
    from lapp_model.inputs.shard_index import load_shard_index

    index = load_shard_index(rgbd_shards)
    net = module.model.config.network
    module.attach_data(index, None, points=PointBank.build(index, net.kinematics, net.points, tmp_path / "points",
                                                           workers=1))
    rows = np.array([0, len(index) - 1])
    batch = {"image": torch.from_numpy(index.sample_image[rows]), "prompt": torch.from_numpy(index.sample_prompt[rows]),
             "allowed": torch.from_numpy(index.sample_allowed[rows]),
             "q": torch.from_numpy(random_configs(8, seed=5)).float().reshape(2, 4, 7)}
    module.eval()
    with torch.no_grad():
        plain = module(batch).y_l
        again = module(batch).y_l
        torch.manual_seed(0)
        turned = module.objective.step(module.model, batch, train=True).logits.y_l
    assert torch.equal(plain, again)
    assert not torch.allclose(turned, plain)


@pytest.mark.slow
@pytest.mark.parametrize("grounding", ["phrase_similarity", "cross_attention"])
def test_the_category_loss_trains_and_stays_out_of_the_export(rgbd_shards, tmp_path, grounding):
    from lapp_model.export import read_config
    from lapp_model.training.checkpoint import export_checkpoint
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.training.module import LacoTrainingModule
    from lapp_model.rgbd.vocabulary import image_object_categories

    text = None if grounding == "phrase_similarity" else {"kind": "scratch", "width": 32, "layers": 1, "heads": 2,
                                                          "context_length": 16}
    ckpt = _fit(rgbd_shards, tmp_path, category_weight=0.5, text_encoder=text, grounding=grounding)
    module = LacoTrainingModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    assert (module.objective.category_head is not None) == (grounding == "cross_attention")
    export_checkpoint(ckpt, tmp_path / "model", rgbd_shards)
    from safetensors.torch import load_file

    assert not any("category" in key for key in load_file(str(tmp_path / "model" / "model.safetensors")))
    assert read_config(tmp_path / "model")["kind"] == "rgbd"
    index = load_shard_index(rgbd_shards)
    table = image_object_categories(index)
    vocabulary = sorted(index.manifest.vocabulary)
    import json

    first = json.loads(index.scene_json[index.image_scene[0]])["objects"]
    assert [vocabulary[int(c)] for c in table[0, :len(first)]] == [o["category"] for o in first]
    assert (table[0, len(first):] == -1).all()


@pytest.mark.slow
def test_the_name_alignment_candidates_are_the_training_scenes_categories(rgbd_shards):
    """The point-to-name alignment contrasts each point with the training scenes' category names
    only: a held-out (or absent) category's name is never a candidate, and the rows are the
    text encoder's own phrase embeddings of the names."""
    import json

    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.network import RgbdNetworkConfig
    from lapp_model.training.module import LacoTrainingModule

    index = load_shard_index(rgbd_shards)
    module = LacoTrainingModule(text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
                                rgbd_network=RgbdNetworkConfig(**TINY_RGBD), category_weight=0.5)
    module.attach_data(index, None, train_splits=("train",))
    vocabulary = sorted(index.manifest.vocabulary)
    trained = {o["category"] for r in range(len(index.image_scene))
               if set(index.split[index.sample_image == r]) == {"train"}
               for o in json.loads(index.scene_json[index.image_scene[r]])["objects"]}
    candidates = {vocabulary[i] for i in np.flatnonzero((module.objective.category_names != 0).any(dim=1).numpy())}
    assert candidates == trained and not candidates & {"mug", "basket", "bag", "can", "train"}
    tokens, _ = module.model.text_encoder(sorted(trained))
    rows = torch.stack([module.objective.category_names[vocabulary.index(name)] for name in sorted(trained)])
    assert torch.allclose(rows, tokens[:, 0], atol=1e-6)


@pytest.mark.slow
def test_an_rgbd_model_refuses_a_colour_only_dataset(tmp_path, capsys):
    """``fit`` reports it as a user's mistake: one line naming the image, no checkpoint written."""
    write_test_episodes(tmp_path / "rgb", 2)
    assert build_shards.main(["--episodes", str(tmp_path / "rgb"), "--out", str(tmp_path / "shards")]) == 0
    capsys.readouterr()
    assert not _fit(tmp_path / "shards", tmp_path).exists()
    errors = re.findall(r"error: [^\r\n]*", capsys.readouterr().err)  # after a progress bar's \r, if any
    assert len(errors) == 1 and "has no depth; an RGB-D model needs RGB-D images" in errors[0], errors


@pytest.mark.slow
def test_sample_allowed_bits_match_the_allowed_lists(rgbd_shards):
    from lapp_data.dataset import LappDataset
    from lapp_model.inputs.shard_index import load_shard_index

    index = load_shard_index(rgbd_shards)
    allowed = LappDataset.open(rgbd_shards).samples(columns=["allowed"]).column("allowed").to_pylist()
    bits = [sum(1 << k for k in row) for row in allowed]
    assert np.array_equal(index.sample_allowed, np.asarray(bits))


@pytest.mark.parametrize("configs, field, expected", [
    (["configs/laco_rgbd_quick.yaml"], ("rgbd_network", "use_language"), True),
    (["configs/laco_rgbd_quick.yaml", "configs/laco_rgbd_nolang.yaml"], ("rgbd_network", "use_language"), False),
    (["configs/laco_rgbd_quick.yaml"], ("rgbd_network", "grounding"), "phrase_similarity"),
    (["configs/laco_rgbd_quick.yaml"], ("text_encoder", "granularity"), "phrases"),
])
def test_the_profiles_compose_to_the_networks_they_claim(configs, field, expected, capsys):
    """What LightningCLI resolves from the dvc.yaml `-c` chains (the no-language baseline once set
    the RGB network's field, which the RGB-D network never reads, and so trained with language)."""
    from lapp_model.__main__ import cli_main

    args = ["fit"] + [a for c in configs for a in ("-c", c)] + ["--print_config"]
    with pytest.raises(SystemExit) as stop:
        cli_main(args)
    assert stop.value.code in (0, None)
    model = yaml.safe_load(capsys.readouterr().out)["model"]
    assert model[field[0]][field[1]] == expected


@pytest.mark.slow
def test_the_colour_alignment_targets_each_objects_name_and_colour(rgbd_shards, tmp_path):
    """``colour_weight`` > 0: every training vocabulary phrase is a candidate (never a held-out name), an
    object's targets are the rows of its own name and of its colour with its name, and a colour is
    contrasted with its own name's other colours only."""
    import json

    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.network import RgbdNetworkConfig
    from lapp_model.training.module import LacoTrainingModule
    from lapp_model.rgbd.vocabulary import training_vocabulary

    index = load_shard_index(rgbd_shards)
    text = TextEncoderSpec(kind="sentence_transformers", granularity="phrases")
    module = LacoTrainingModule(text_encoder=text, rgbd_network=RgbdNetworkConfig(**TINY_RGBD), category_weight=0.5,
                                colour_weight=0.5)
    module.attach_data(index, None, train_splits=("train",))
    phrases = training_vocabulary(index, ["train"])
    tokens, _ = module.model.text_encoder(list(phrases))
    assert torch.allclose(module.objective.phrase_embeddings, tokens[:, 0], atol=1e-6)
    checked = 0
    for image in range(len(index.image_scene)):
        for slot, o in enumerate(json.loads(index.scene_json[index.image_scene[image]])["objects"]):
            name, coloured = module.objective.object_phrases[image, slot].tolist()
            if o["category"] not in phrases:
                assert name == coloured == -1
                continue
            assert phrases[name] == o["category"]
            if f"{o['colour']} {o['category']}" in phrases:
                assert phrases[coloured] == f"{o['colour']} {o['category']}"
                checked += 1
    assert checked > 0
    assert (_fit(rgbd_shards, tmp_path, category_weight=0.5, colour_weight=0.5)).exists()
    names = [p for p in phrases if " " not in p or p in index.manifest.vocabulary]
    assert module.objective.phrase_is_name.tolist() == [p in index.manifest.vocabulary for p in phrases]
    assert int(module.objective.phrase_is_name.sum()) == len(names)
    for row, phrase in enumerate(phrases):  # a coloured phrase shares its category with its bare name
        name = phrase if phrase in index.manifest.vocabulary else phrase.split(" ", 1)[1]
        assert module.objective.phrase_category[row] == module.objective.phrase_category[phrases.index(name)]
    with pytest.raises(ValueError, match="colour_weight"):
        LacoTrainingModule(text_encoder=text, rgbd_network=RgbdNetworkConfig(**TINY_RGBD), colour_weight=0.5)
