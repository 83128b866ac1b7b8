"""Table 1's blind network: a network that reads the prompt and the state but no scene, trained
by ``configs/laco_blind.yaml`` and scored by ``evaluate --blind`` as a computed row."""

from __future__ import annotations

import json
import re

import pytest
import torch

from lapp_model.evaluation import cli as evaluate
from lapp_model.evaluation import tables as eval_tables
from lapp_model.evaluation import scores
from lapp_model.evaluation import predict as predict_module
from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig

TI, TT, DI, DT = 6, 8, 24, 16
TINY_TEXT = {"kind": "scratch", "width": 32, "layers": 1, "heads": 2, "context_length": 16}


def _blind(attention: str = "context_cached") -> LacoNetwork:
    torch.manual_seed(0)
    return LacoNetwork(LacoNetworkConfig(image_token_dim=DI, text_token_dim=DT, d_model=32, n_layers=2, n_heads=4,
                                         state_hidden=(32,), head_hidden=(16,), attention=attention,
                                         use_image=False)).eval()


@pytest.mark.parametrize("attention", ["full", "context_cached"])
def test_a_blind_network_reads_the_prompt_and_the_state_but_no_image(attention):
    net = _blind(attention)
    assert net.image_proj is None
    g = torch.Generator().manual_seed(1)
    image, other_image = torch.randn(2, TI, DI, generator=g)
    text, other_text = torch.randn(2, TT, DT, generator=g)
    mask = torch.arange(TT) < 5
    q = (torch.rand(4, 7, generator=g) * 2 - 1) * 3.0
    p = net.condition(image, text, mask).prob(q)
    torch.testing.assert_close(net.condition(other_image * 10, text, mask).prob(q), p, atol=0, rtol=0)
    assert not torch.allclose(net.condition(image, other_text, mask).prob(q), p), "the prompt must matter"
    assert not torch.allclose(p[:1].expand(4), p), "the state must matter"
    forward = net(image.expand(4, -1, -1), text.expand(4, -1, -1), mask.expand(4, -1), q).y_l
    torch.testing.assert_close(torch.sigmoid(forward), p, atol=1e-5, rtol=1e-5)
    if attention == "context_cached":
        grouped = net.forward_grouped(other_image[None], text[None], mask[None], q[None]).y_l[0]
        torch.testing.assert_close(grouped, forward, atol=1e-5, rtol=1e-5)


def test_link_pixels_need_an_image():
    from lapp_model.rgb.link_pixels import LinkPixelConfig
    from lapp_model.rgbd.network import XARM7_CHAIN

    with pytest.raises(ValueError, match="blind network"):
        LacoNetworkConfig(use_image=False, state_features="kinematic", kinematics=XARM7_CHAIN,
                          link_pixels=LinkPixelConfig())


def _export(out, use_image: bool):
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgb.model import LacoConfig, LacoModel

    torch.manual_seed(0 if use_image else 1)
    model = LacoModel(LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=32, patch_size=16, width=32, layers=1, heads=2),
        text_encoder=TextEncoderSpec(**TINY_TEXT),
        network=LacoNetworkConfig(d_model=32, n_layers=1, n_heads=2, state_hidden=(32,), head_hidden=(16,),
                                  use_image=use_image)))
    return export_model(model, out)


def _row(tables: str, name: str) -> list[str]:
    match = re.search(rf"^\| {re.escape(name)} \| (.*) \|$", tables, re.MULTILINE)
    assert match, f"no row {name!r}"
    return match.group(1).split(" | ")


@pytest.mark.slow
def test_the_blind_row_is_computed_and_in_table_1_only(colour_shards, tmp_path):
    from lapp_model.export import load
    from lapp_model.inputs.shard_index import load_shard_index

    laco, blind = _export(tmp_path / "laco", True), _export(tmp_path / "blind", False)
    assert load(blind).network.image_proj is None, "the export keeps the network blind"
    out = tmp_path / "eval"
    assert evaluate.main(["--model", str(laco), "--blind", str(blind), "--shards", str(colour_shards),
                          "--out", str(out)]) == 0
    tables = (out / "tables.md").read_text()
    table1, rest = tables[:tables.index("## 2.")], tables[tables.index("## 2."):]
    metrics = json.loads((out / "metrics.json").read_text())
    # the row is the model's own predictions scored, not numbers carried in from elsewhere
    index = load_shard_index(colour_shards, splits=evaluate.SIM_TEST_SPLITS)
    rows = index.select(evaluate.SIM_TEST_SPLITS)
    expected = scores.scores(index, rows, predict_module.predict(load(blind), index, rows))["by_n_conditioned"]
    got = metrics["models"][eval_tables.BLIND_ROW]["by_n_conditioned"]
    assert set(got) == set(expected)
    for n, m in expected.items():
        assert got[n] == pytest.approx(m, nan_ok=True), n
    for key, label in (("accuracy", "acc"), ("balanced_accuracy", "bal. acc")):
        assert _row(table1, f"{eval_tables.BLIND_ROW} ({label})") == [
            eval_tables.pct(expected.get(n, {}), key) for n in eval_tables.N_CONDITIONED]
    assert f"{eval_tables.BLIND_ROW} (F1)" not in table1
    assert eval_tables.BLIND_ROW not in rest, "the blind network is a baseline of Table 1, not a backbone"


@pytest.mark.slow
def test_the_blind_config_trains_a_network_without_the_image(colour_shards, tmp_path):
    """configs/laco_blind.yaml over the quick profile, as dvc.yaml's train stage gives them."""
    from lapp_model.__main__ import cli_main

    cli = cli_main(["fit", "-c", "configs/laco_rgb_quick.yaml", "-c", "configs/laco_blind.yaml",
                    "--data.shards", str(colour_shards), "--data.val_splits", "[train]", "--data.num_workers", "0",
                    "--trainer.fast_dev_run=true", "--trainer.logger", "false", "--trainer.callbacks", "null",
                    "--trainer.default_root_dir", str(tmp_path), "--data.feature_cache_dir", str(tmp_path / "f")])
    model = cli.model.model
    assert model.network.cfg.use_image is False and model.network.image_proj is None
    assert not model.image_encoder.trainable, "the unread image tower is frozen, so its tokens are cached once"
