"""``load`` checks an export's sizes before it builds anything (issue 25, "sizes without bounds").

config.json's sizes go against ``lapp_data.bounds``, then the weights file's header (read without
its tensors) against the network the config implies, and only then is the model built. Each test
makes the model's constructor fail if it is called, so "refused before anything is allocated" is
checked without timing anything.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from pathlib import Path

import pytest

from lapp_data.bounds import MAX_MODEL_PARAMETERS, MAX_NETWORK_WIDTH
from lapp_data.specs import read_yaml
from tests.support.paths import ROOT
from tests.support.trained_models import random_rgb_laco


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    return random_rgb_laco(tmp_path_factory.mktemp("bounded") / "model", state_hidden=(32,), head_hidden=(16,),
                           seed=0)


@pytest.fixture
def model_dir(exported, tmp_path) -> Path:
    return Path(shutil.copytree(exported, tmp_path / "model"))


def _refuse(*args, **kwargs):
    raise AssertionError("load built a model from an export it should have refused unbuilt")


@pytest.fixture
def nothing_built(monkeypatch):
    """The models ``load`` would build fail the test when built."""
    from lapp_model.rgb.model import LacoModel
    from lapp_model.rgbd.model import RgbdLacoModel

    for model_class in (LacoModel, RgbdLacoModel):
        monkeypatch.setattr(model_class, "__init__", _refuse)


def _edit_config(model_dir: Path, change) -> Path:
    path = model_dir / "config.json"
    config = json.loads(path.read_text())
    change(config)
    path.write_text(json.dumps(config))
    return path


def test_a_network_wider_than_its_bound_is_refused_unbuilt(model_dir, nothing_built, monkeypatch):
    """Not even on the meta device: the bound is checked on config.json's values."""
    from lapp_model import export
    from lapp_model.rgb.network import LacoNetwork

    monkeypatch.setattr(LacoNetwork, "__init__", _refuse)
    path = _edit_config(model_dir, lambda c: c["network"].update(d_model=200_000))
    with pytest.raises(export.ModelLoadError) as raised:
        export.load(model_dir)
    assert str(raised.value) == (f"{path}: network.d_model: 200000 is over the bound of {MAX_NETWORK_WIDTH.limit} "
                                 f"(lapp_data.bounds.MAX_NETWORK_WIDTH)")


def test_a_config_unlike_its_weights_is_refused_before_the_model_is_built(model_dir, nothing_built):
    """Within the bounds but not the network the file holds: the header says so, no model is built."""
    from lapp_model.export import ModelLoadError, load

    _edit_config(model_dir, lambda c: c["network"].update(d_model=64))
    with pytest.raises(ModelLoadError, match="weights do not fit the network in config.json: .*wrong shape"):
        load(model_dir)


def test_a_scratch_encoder_too_large_to_hold_is_refused_unbuilt(model_dir, nothing_built):
    from lapp_model.export import ModelLoadError, load

    path = _edit_config(model_dir, lambda c: c["text_encoder"].update(width=8192, layers=64, heads=2))
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    assert str(raised.value).startswith(f"{path}: text_encoder: width 8192 x layers 64 x mlp_ratio 4: at least ")
    assert f"over the bound of {MAX_MODEL_PARAMETERS.limit} (lapp_data.bounds.MAX_MODEL_PARAMETERS)" in str(raised.value)


def _header_only_file(path: Path, shape: list[int]) -> bytes:
    """A safetensors file whose header claims one huge float32 tensor and holds none of its bytes."""
    header = json.dumps({"network.huge": {"dtype": "F32", "shape": shape, "data_offsets": [0, 4 * shape[0]]}})
    data = struct.pack("<Q", len(header)) + header.encode()
    path.write_bytes(data)
    return data


def test_a_weights_header_claiming_too_many_parameters_is_refused_unread(model_dir, nothing_built):
    from lapp_model.export import ModelLoadError, load

    weights = model_dir / "model.safetensors"
    data = _header_only_file(weights, [100_000, 100_000])
    _edit_config(model_dir, lambda c: c.update(weights_sha256=hashlib.sha256(data).hexdigest()))
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    assert str(raised.value) == (f"{weights}: tensors: 10000000000 parameters is over the bound of "
                                 f"{MAX_MODEL_PARAMETERS.limit} (lapp_data.bounds.MAX_MODEL_PARAMETERS)")


def test_a_config_nested_past_the_bound_is_one_line(model_dir):
    from lapp_model.export import ModelLoadError, load

    path = model_dir / "config.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    assert str(raised.value).startswith(f"{path}: nesting: ") and "MAX_NESTING_DEPTH" in str(raised.value)


def test_a_good_export_still_loads(model_dir):
    from lapp_model.export import load

    assert load(model_dir).config.network.d_model == 32


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "configs").glob("*.yaml")))
def test_every_training_config_is_within_the_bounds(name):
    """The repository's training configs, the paper's included: their model sections pass the checks
    an export's config.json gets."""
    from lapp_model.export import ModelLoadError, check_size_bounds

    model = read_yaml(ROOT / "configs" / name, "training config")["model"]
    for key in ("image_encoder", "text_encoder", "network", "rgbd_network"):
        if isinstance(model.get(key), dict):
            check_size_bounds(model[key], f"{name}: model.{key}", ModelLoadError)


def test_a_config_json_integer_past_the_digit_limit_is_one_line(model_dir, nothing_built):
    """json.loads raises ValueError (not JSONDecodeError) for it (issue 25)."""
    from lapp_model.export import ModelLoadError, load

    path = model_dir / "config.json"
    path.write_text(path.read_text().replace('"version": 2', '"version": ' + "2" * 5000))
    with pytest.raises(ModelLoadError, match=rf"^{path}: not valid JSON \(Exceeds the limit \(4300 digits\)"):
        load(model_dir)


@pytest.mark.parametrize("fingerprint", ["two\nlines", "x" * 5000, 7, ["a"]],
                         ids=["a line break", "long", "int", "list"])
def test_a_fingerprint_that_is_no_hex_string_is_one_line(model_dir, fingerprint):
    """load_weights quoted config.json's fingerprint as it was (a line break made two lines; 7 a TypeError)."""
    from lapp_model.export import ModelLoadError, load

    _edit_config(model_dir, lambda c: c.update(image_encoder_fingerprint=fingerprint))
    with pytest.raises(ModelLoadError) as raised:
        load(model_dir)
    message = str(raised.value)
    assert message.startswith(str(model_dir)) and "image_encoder" in message and "\n" not in message, message
    assert len(message) < 400, message


def test_a_fingerprint_mismatch_names_both_fingerprints_short(model_dir):
    from lapp_model.export import ModelLoadError, load

    _edit_config(model_dir, lambda c: c.update(image_encoder_fingerprint="ab" * 32))
    with pytest.raises(ModelLoadError, match=r": the image_encoder built from config\.json has fingerprint "
                                             r"[0-9a-f]{12}, the model was trained with abababababab \(different"):
        load(model_dir)
