"""lapp_model's export, load and evaluate given bad input (issue 10, defects 7, 12, 14 and 15).

The trained checkpoint and its dataset are the session's (``rgb_checkpoint``, ``colour_shards``:
``tests/lapp_model/conftest.py``).

``load`` must refuse any weights file that is not exactly the model its config.json
describes (a module left out would otherwise keep its random init); ``export`` must never
unpickle code from a checkpoint; and every user mistake is one line on stderr with exit 1.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import pytest
import torch

from tests.support.trained_models import random_rgb_laco

READABLE_BY_ALL = 0o644


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """A small random-weight LACO with scratch encoders (so the file holds all three parts)."""
    return random_rgb_laco(tmp_path_factory.mktemp("exported") / "model", state_hidden=(32,), head_hidden=(16,),
                           seed=0)


@pytest.fixture
def model_dir(exported, tmp_path) -> Path:
    """A private copy of the export for a test to damage."""
    return Path(shutil.copytree(exported, tmp_path / "model"))


def rewrite_weights(model_dir: Path, change) -> Path:
    """Replace the weights with ``change(state)`` and record their new sha256 in config.json,
    so the checksum is not what catches the damage: ``load`` itself must."""
    import hashlib

    from safetensors.torch import load_file, save

    weights = model_dir / "model.safetensors"
    data = save(change(load_file(str(weights))))
    weights.write_bytes(data)
    config = json.loads((model_dir / "config.json").read_text())
    config["weights_sha256"] = hashlib.sha256(data).hexdigest()
    (model_dir / "config.json").write_text(json.dumps(config))
    return weights


def _first_key(state: dict, prefix: str = "network.") -> str:
    return min(k for k in state if k.startswith(prefix) and state[k].is_floating_point())


def _drop_first(state):
    del state[_first_key(state)]
    return state


def _drop_text_encoder(state):
    return {k: v for k, v in state.items() if not k.startswith("text_encoder.")}


def _add_extra(state):
    return {**state, "objectness.weight": torch.zeros(1, 32)}


def _wrong_shape(state):
    key = _first_key(state)
    state[key] = torch.zeros(state[key].numel() + 1)
    return state


def _wrong_dtype(state):
    key = _first_key(state)
    state[key] = state[key].double()
    return state


def _poison(value: float):
    def change(state):
        key = _first_key(state)
        state[key] = state[key].clone()
        state[key].view(-1)[0] = value
        return state
    return change


WEIGHT_DAMAGE = {
    # name: (change to the state dict, words the error must hold; "{key}" is the damaged tensor)
    "one tensor missing": (_drop_first, ["missing 1 tensor", "{key}"]),
    "a whole module missing": (_drop_text_encoder, ["missing", "text_encoder.", "more"]),
    "empty file": (lambda state: {}, ["missing", "network", "text_encoder", "more"]),
    "unexpected tensor": (_add_extra, ["unexpected", "objectness.weight"]),
    "wrong shape": (_wrong_shape, ["wrong shape", "{key}"]),
    "wrong dtype": (_wrong_dtype, ["dtype", "{key}", "float64"]),
    "NaN": (_poison(float("nan")), ["NaN or infinite", "{key}"]),
    "inf": (_poison(float("inf")), ["NaN or infinite", "{key}"]),
}


@pytest.mark.parametrize("damage", list(WEIGHT_DAMAGE))
def test_load_refuses_weights_unlike_the_configured_model(model_dir, damage):
    from safetensors.torch import load_file

    from lapp_model.export import ModelLoadError, load

    change, words = WEIGHT_DAMAGE[damage]
    key = _first_key(load_file(str(model_dir / "model.safetensors")))
    weights = rewrite_weights(model_dir, change)
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    message = str(raised.value)
    assert str(weights) in message and "\n" not in message
    for word in words:
        assert word.format(key=key) in message, (word, message)


def test_an_error_lists_a_few_tensor_names_then_a_count(model_dir):
    from lapp_model.export import NAMES_SHOWN, ModelLoadError, load

    rewrite_weights(model_dir, lambda state: {})
    with pytest.raises(ModelLoadError, match=r"missing (\d+) tensor\(s\)") as raised:
        load(model_dir)
    message = str(raised.value)
    missing = int(message.split("missing ")[1].split(" ")[0])
    listed = message.split("tensor(s): ")[1].split(" and ")[0].split(", ")
    assert len(listed) == NAMES_SHOWN and f"and {missing - NAMES_SHOWN} more" in message


def test_a_good_export_loads_the_same_weights_every_time(model_dir):
    from safetensors.torch import load_file

    from lapp_model.export import load

    saved = load_file(str(model_dir / "model.safetensors"))
    first, again = load(model_dir).state_dict(), load(model_dir).state_dict()
    assert first.keys() == again.keys()
    assert all(torch.equal(first[k], again[k]) for k in first)
    for key, value in saved.items():
        torch.testing.assert_close(first[key], value, rtol=0, atol=0)


def test_an_export_with_a_frozen_pretrained_encoder_loads_without_its_weights(tmp_path):
    """The frozen text tower is referenced by spec, not stored: "every tensor present" means
    every tensor of the parts the file carries."""
    from safetensors.torch import load_file

    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import export_model, load
    from lapp_model.rgb.model import LacoConfig, LacoModel
    from lapp_model.rgb.network import LacoNetworkConfig

    cfg = LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=32, patch_size=8, width=32, layers=1, heads=2),
        text_encoder=TextEncoderSpec(kind="sentence_transformers", trainable=False),
        network=LacoNetworkConfig(d_model=32, n_layers=1, n_heads=2, state_hidden=(32,), head_hidden=(16,)))
    out = export_model(LacoModel(cfg), tmp_path / "model")
    assert not any(k.startswith("text_encoder.") for k in load_file(str(out / "model.safetensors")))
    assert not load(out).text_encoder.trainable


CONFIG_DAMAGE = {
    "a list": (lambda config: [config], "expected a JSON object, got list"),
    "no network": (lambda config: {k: v for k, v in config.items() if k != "network"}, "missing field 'network'"),
    "no weights_sha256": (lambda config: {k: v for k, v in config.items() if k != "weights_sha256"},
                          "missing field 'weights_sha256'"),
    "network a list": (lambda config: {**config, "network": [1, 2]}, "field 'network' must be a JSON object"),
    "unknown network field": (lambda config: {**config, "network": {**config["network"], "d_modle": 3}}, "d_modle"),
}


@pytest.mark.parametrize("damage", list(CONFIG_DAMAGE))
def test_load_of_a_malformed_config_names_the_file_and_field(model_dir, damage):
    from lapp_model.export import ModelLoadError, load

    change, words = CONFIG_DAMAGE[damage]
    config_path = model_dir / "config.json"
    config_path.write_text(json.dumps(change(json.loads(config_path.read_text()))))
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    assert str(config_path) in str(raised.value) and words in str(raised.value)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.slow
def test_export_writes_weights_and_config_readable_by_all(rgb_checkpoint, colour_shards, tmp_path, capsys):
    from lapp_model.__main__ import main
    from lapp_model.export import load

    out = tmp_path / "model"
    assert main(["export", "--ckpt", str(rgb_checkpoint), "--out", str(out), "--shards", str(colour_shards)]) == 0
    assert _mode(out / "model.safetensors") == READABLE_BY_ALL
    assert _mode(out / "config.json") == READABLE_BY_ALL
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors"]  # no temporaries left
    load(out)


def _one_line_error(rc: int, err: str, *words: str) -> None:
    assert rc == 1, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for word in words:
        assert word in lines[0], (word, err)


@pytest.mark.slow
def test_export_of_a_truncated_checkpoint_is_one_line(rgb_checkpoint, tmp_path, capsys):
    from lapp_model.__main__ import main

    ckpt = tmp_path / "cut.ckpt"
    data = rgb_checkpoint.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])
    rc = main(["export", "--ckpt", str(ckpt), "--out", str(tmp_path / "model")])
    _one_line_error(rc, capsys.readouterr().err, str(ckpt), "truncated")
    assert not (tmp_path / "model").exists()


class RunsCode:
    """A pickle payload: unpickling it calls ``os.system``, which here creates a marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
def test_export_refuses_a_crafted_checkpoint_without_running_it(tmp_path, capsys, zip_format):
    from lapp_model.__main__ import main

    marker = tmp_path / "ran"
    ckpt = tmp_path / "crafted.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"network": RunsCode(marker)}}, ckpt,
               _use_new_zipfile_serialization=zip_format)
    rc = main(["export", "--ckpt", str(ckpt), "--out", str(tmp_path / "model")])
    _one_line_error(rc, capsys.readouterr().err, str(ckpt), "refused", "system")
    assert not marker.exists(), "unpickling the checkpoint ran its code"
    assert not (tmp_path / "model").exists()


def test_export_with_verbose_shows_the_traceback(tmp_path, capsys):
    from lapp_model.__main__ import main

    ckpt = tmp_path / "empty.ckpt"
    ckpt.write_bytes(b"")
    assert main(["export", "--ckpt", str(ckpt), "--out", str(tmp_path / "model"), "-v"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and f"error: {ckpt}" in err


def test_export_of_a_missing_checkpoint_is_one_line(tmp_path, capsys):
    from lapp_model.__main__ import main

    rc = main(["export", "--ckpt", str(tmp_path / "nope.ckpt"), "--out", str(tmp_path / "model")])
    _one_line_error(rc, capsys.readouterr().err, "nope.ckpt", "no such checkpoint")


@pytest.mark.slow
def test_a_checkpoint_holding_config_dataclasses_exports(rgb_checkpoint, colour_shards, tmp_path):
    """A LacoTrainingModule made in Python (not by LightningCLI) saves its config dataclasses: the
    allow-list lets exactly those through ``weights_only``."""
    from lapp_data.specs import from_dict
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import load
    from lapp_model.training.checkpoint import export_checkpoint
    from lapp_model.rgb.network import LacoNetworkConfig

    checkpoint = torch.load(rgb_checkpoint, map_location="cpu", weights_only=False)  # the test's own checkpoint
    hp = dict(checkpoint["hyper_parameters"])
    hp.pop("_instantiator", None)
    for name, cls in (("image_encoder", ImageEncoderSpec), ("text_encoder", TextEncoderSpec),
                      ("network", LacoNetworkConfig)):
        hp[name] = from_dict(cls, hp[name], name)
    checkpoint["hyper_parameters"] = hp
    ckpt = tmp_path / "python.ckpt"
    torch.save(checkpoint, ckpt)
    model = load(export_checkpoint(ckpt, tmp_path / "model", colour_shards))
    assert model.config.network.kinematics == hp["network"].kinematics


def test_evaluate_of_a_missing_model_is_one_line(colour_shards, tmp_path, capsys):
    from lapp_model.evaluation.cli import main as evaluate

    rc = evaluate(["--model", str(tmp_path / "no_model"), "--shards", str(colour_shards), "--out", str(tmp_path / "e")])
    _one_line_error(rc, capsys.readouterr().err, "no_model", "no config.json")
    assert not (tmp_path / "e").exists()


def test_evaluate_of_a_model_with_missing_weights_is_one_line(model_dir, colour_shards, tmp_path, capsys):
    from lapp_model.evaluation.cli import main as evaluate

    weights = rewrite_weights(model_dir, lambda state: {})
    rc = evaluate(["--model", str(model_dir), "--shards", str(colour_shards), "--out", str(tmp_path / "e")])
    _one_line_error(rc, capsys.readouterr().err, str(weights), "missing")


@pytest.mark.parametrize("dataset", ["missing", "manifest a list", "manifest without shards"])
def test_evaluate_on_a_bad_dataset_is_one_line(exported, tmp_path, capsys, dataset):
    from lapp_model.evaluation.cli import main as evaluate

    shards = tmp_path / "shards"
    if dataset != "missing":
        shards.mkdir()
        (shards / "manifest.json").write_text(json.dumps([] if dataset == "manifest a list" else {"counts": {}}))
    rc = evaluate(["--model", str(exported), "--shards", str(shards), "--out", str(tmp_path / "e")])
    _one_line_error(rc, capsys.readouterr().err, str(shards / "manifest.json"))


def test_evaluate_with_verbose_shows_the_traceback(tmp_path, capsys):
    from lapp_model.evaluation.cli import main as evaluate

    rc = evaluate(["--model", str(tmp_path / "no_model"), "--shards", str(tmp_path), "--out", str(tmp_path / "e"),
                   "--verbose"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" in err and "ModelLoadError" in err


def test_evaluate_of_a_bad_ablation_argument_is_one_line(exported, tmp_path, capsys):
    from lapp_model.evaluation.cli import main as evaluate

    rc = evaluate(["--model", str(exported), "--shards", str(tmp_path), "--out", str(tmp_path / "e"),
                   "--ablation", "no-equals-sign"])
    _one_line_error(rc, capsys.readouterr().err, "--ablation", "NAME=DIR")


def test_evaluate_on_a_truncated_shard_is_one_line(exported, colour_shards, tmp_path, capsys):
    from lapp_model.evaluation.cli import main as evaluate

    shards = Path(shutil.copytree(colour_shards, tmp_path / "shards"))
    manifest = json.loads((shards / "manifest.json").read_text())
    shard = shards / next(e["path"] for e in manifest["shards"] if e["table"] == "samples")
    shard.write_bytes(shard.read_bytes()[:100])
    rc = evaluate(["--model", str(exported), "--shards", str(shards), "--out", str(tmp_path / "e")])
    _one_line_error(rc, capsys.readouterr().err, str(shard), "unreadable Parquet shard")


def test_export_refuses_a_model_with_non_finite_weights_and_writes_nothing(model_dir, tmp_path):
    from lapp_model.export import ExportError, export_model, load

    model = load(model_dir)
    with torch.no_grad():
        next(model.network.parameters()).view(-1)[0] = float("nan")
    out = tmp_path / "diverged"
    with pytest.raises(ExportError, match="NaN or infinite values in 1 tensor"):
        export_model(model, out)
    assert not out.exists()
