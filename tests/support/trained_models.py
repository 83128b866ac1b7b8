"""Tiny LACO models: the quick profiles shrunk to seconds of training, and the rendered RGB-D dataset
they train on. Training runs the real command line (``python -m lapp_model fit``) in-process."""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

from pipelines import build_shards, sim_render
from tests.support.paths import ROOT

TINY_MODEL = {
    "image_encoder": {"kind": "scratch", "image_size": 32, "patch_size": 16, "width": 32, "layers": 1, "heads": 2},
    "text_encoder": {"kind": "scratch", "width": 32, "layers": 1, "heads": 2, "context_length": 16},
    "network": {"d_model": 32, "n_layers": 1, "n_heads": 2, "state_hidden": [32], "head_hidden": [16]},
    "lr": 1.0e-3,
}
"""The RGB model (``configs/laco_rgb_quick.yaml``'s) with a tiny network."""
TINY_RGBD = {"d_point": 16, "neighbours": 6, "point_layers": 1, "n_heads": 2, "head_hidden": [16]}
"""The RGB-D network (``configs/laco_rgbd_quick.yaml``'s ``rgbd_network``) made tiny."""


def tiny_config(path: Path) -> Path:
    """The quick profile with a tiny network: the same code path, seconds to train."""
    config = yaml.safe_load((ROOT / "configs/laco_rgb_quick.yaml").read_text())
    quick_network = config["model"]["network"]
    config["model"] = copy.deepcopy(TINY_MODEL)
    for key in ("attention", "readout", "state_features", "kinematics"):  # the quick profile's choices
        config["model"]["network"][key] = quick_network[key]
    path.write_text(yaml.safe_dump(config))
    return path


def fit_rgb(shards: Path, out: Path) -> Path:
    """Four steps of the tiny RGB profile on ``shards`` (validated on its train split); the last checkpoint."""
    from lapp_model.__main__ import main

    args = ["fit", "-c", str(tiny_config(out / "tiny.yaml")), "--data.shards", str(shards),
            "--data.val_splits", "[train]", "--data.num_workers", "0", "--trainer.max_steps", "4",
            "--trainer.val_check_interval", "4", "--trainer.default_root_dir", str(out),
            "--trainer.logger", "false", "--trainer.callbacks", "null",
            "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
            f"--trainer.callbacks.dirpath={out / 'ck'}", "--trainer.callbacks.save_last=true"]
    main(args)
    return out / "ck" / "last.ckpt"


def build_rgbd_shards(root: Path) -> Path:
    """``root/shards``: 8 rendered train scenes (seed 11, 12 states each) with D435-like depth and masks."""
    assert sim_render.main(["--scenes", "8", "--seed", "11", "--states-per-scene", "12", "--out",
                            str(root / "sim_train")]) == 0
    assert build_shards.main(["--episodes", str(root / "sim_train"), "--out", str(root / "shards")]) == 0
    return root / "shards"


def fit_rgbd(shards: Path, out: Path, category_weight: float = 0.0, text_encoder: dict | None = None,
             augmentation: dict | None = None, colour_weight: float = 0.0, **model) -> Path:
    """Three steps of the tiny RGB-D profile on ``shards`` into ``out``; the last checkpoint.
    ``model`` overrides fields of the RGB-D network."""
    from lapp_model.__main__ import main

    out.mkdir(parents=True, exist_ok=True)
    config = yaml.safe_load((ROOT / "configs/laco_rgbd_quick.yaml").read_text())
    if text_encoder is not None:
        config["model"]["text_encoder"] = text_encoder
    if augmentation is not None:
        config["model"]["augmentation"] = augmentation
    config["model"]["colour_weight"] = colour_weight
    config["model"]["rgbd_network"] = {**TINY_RGBD, **model}
    config["model"]["category_weight"] = category_weight
    (out / "tiny.yaml").write_text(yaml.safe_dump(config))
    main(["fit", "-c", str(out / "tiny.yaml"), "--data.shards", str(shards), "--data.val_splits", "[train]",
          "--data.feature_cache_dir", str(out / "cache"), "--data.contexts_per_batch", "4",
          "--trainer.max_steps", "3", "--trainer.val_check_interval", "3", "--trainer.default_root_dir", str(out),
          "--trainer.logger", "false", "--trainer.callbacks", "null",
          "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
          f"--trainer.callbacks.dirpath={out / 'ck'}", "--trainer.callbacks.save_last=true"])
    return out / "ck" / "last.ckpt"


def random_rgb_laco(out: Path, state_hidden=(64,), head_hidden=(32,), seed: int | None = None) -> Path:
    """A LACO model with random weights and small scratch encoders (32 px images, 8 px patches), exported
    to ``out``; ``seed`` seeds torch first (``None``: whatever torch's generator holds)."""
    import torch

    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgb.model import LacoConfig, LacoModel
    from lapp_model.rgb.network import LacoNetworkConfig

    cfg = LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=32, patch_size=8, width=32, layers=1, heads=2),
        text_encoder=TextEncoderSpec(kind="scratch", context_length=8, width=32, layers=1, heads=2),
        network=LacoNetworkConfig(d_model=32, n_layers=1, n_heads=2, state_hidden=tuple(state_hidden),
                                  head_hidden=tuple(head_hidden)))
    if seed is not None:
        torch.manual_seed(seed)
    return export_model(LacoModel(cfg), out)


def random_rgbd_laco(out: Path, anchor_phrases: tuple[str, ...] = (), phrase_template: str | None = None) -> Path:
    """A random-weight RGB-D LACO (seeded: torch seed 0) with the MiniLM phrase encoder and a tiny point network,
    exported to ``out``: it measures the table plane from a frame's depth like a trained one. ``anchor_phrases``
    gives it a training vocabulary (snapping and the grounding report); ``phrase_template`` words the phrases."""
    import torch

    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    torch.manual_seed(0)
    text = {"kind": "sentence_transformers", "granularity": "phrases"}
    if phrase_template is not None:
        text["phrase_template"] = phrase_template
    network = {"d_point": 16, "neighbours": 4, "point_layers": 1, "n_heads": 2, "head_hidden": (16,)}
    if anchor_phrases:
        network["anchor_phrases"] = tuple(anchor_phrases)
    cfg = RgbdLacoConfig(text_encoder=TextEncoderSpec(**text), network=RgbdNetworkConfig(**network))
    export_model(RgbdLacoModel(cfg), out)
    return out
