"""evaluate's tables: the paper's numbers as it prints them, one row per model, models of either kind.

The paper's numbers are pinned here as literals, copied from its LaTeX source (the tables
labelled ``tab:accuracy``, ``tab:generalization_language``, ``tab:generalization_object``
and ``tab:model_ablation``, i.e. Tables 1 to 4). The repository does not ship the paper, so
the test cannot read it; a change to a quoted number must come with a change here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lapp_model.evaluation import cli as evaluate
from lapp_model.evaluation import tables as eval_tables
from lapp_model.evaluation import predict as predict_module
from pipelines import build_shards
from tests.support.paths import ROOT

TINY_TEXT = {"kind": "scratch", "width": 32, "layers": 1, "heads": 2, "context_length": 16}


def test_every_number_quoted_from_the_paper_is_the_papers():
    assert eval_tables.PAPER_TABLE1 == {"LACO": {"0": 82.9, "1": 78.9, "2": 77.18, "3": 82.6, "4": 72.2},
                                     "SceneCollisionNet": {"0": 67.0}}
    assert eval_tables.PAPER_TABLE2 == {"default": 78.9, "synonym": 63.9, "description": 71.4, "colour": 77.0}
    assert eval_tables.PAPER_TABLE3 == {"seen class, seen instance": 78.9, "seen class, unseen instance": 70.6,
                                     "unseen class": 54.7}
    assert eval_tables.PAPER_TABLE4 == {
        "frozen CLIP ViT-B/16 (LACO)": {"0": 82.9, "1": 78.9, "2": 77.2, "3": 82.6, "4": 72.2},
        "fine-tuned CLIP ViT-B/16": {"0": 71.5, "1": 64.9, "2": 65.14, "3": 72.9, "4": 68.9},
        "CLIP ViT-B/16 from scratch": {"0": 82.1, "1": 72.7, "2": 77.7, "3": 75.3, "4": 71.1}}


def test_the_paper_rows_print_its_numbers_as_printed():
    table = eval_tables.per_n_table({}, eval_tables.PAPER_TABLE1)
    assert "| paper LACO (acc, its data) | 82.9 | 78.9 | 77.18 | 82.6 | 72.2 |" in table
    assert "| paper SceneCollisionNet (acc, its data) | 67.0 | – | – | – | – |" in table
    lang = eval_tables.simple_table(["default", "synonym", "description", "colour"], {}, eval_tables.PAPER_TABLE2)
    assert lang.endswith("| paper LACO (acc only, its data) | 78.9 | 63.9 | 71.4 | 77.0 |")


def test_the_docs_quote_table_1_as_the_paper_prints_it():
    root = ROOT
    for doc in ("README.md", "docs/ARCHITECTURE.md"):
        text = (root / doc).read_text()
        assert "79.5 / 76.9" not in text, f"{doc} still quotes the misread Table 1"
    assert "82.9 / 78.9 / 77.18 / 82.6 / 72.2" in (root / "docs/ARCHITECTURE.md").read_text()


def _args(model, baseline=None, rgb_only=None, ablation=(), blind=None):
    return argparse.Namespace(model=Path(model), baseline=baseline and Path(baseline), blind=blind and Path(blind),
                              rgb_only=rgb_only and Path(rgb_only), ablation=list(ablation))


def test_a_model_directory_given_twice_is_one_row(tmp_path):
    (tmp_path / "quick").mkdir()
    (tmp_path / "scratch").mkdir()
    quick, scratch = tmp_path / "quick", tmp_path / "scratch"
    models, aliases = evaluate.models_to_evaluate(_args(
        quick, ablation=[f"pretrained text (MiniLM)={quick}", f"from-scratch text={scratch}",
                         f"again={tmp_path / 'scratch' / '..' / 'quick'}"]))
    assert models == {"LACO": quick, "from-scratch text": scratch}
    assert aliases == {"LACO": ["pretrained text (MiniLM)", "again"], "from-scratch text": []}
    with pytest.raises(evaluate.UserInputError, match="row name 'x' is already"):
        evaluate.models_to_evaluate(_args(quick, ablation=[f"x={quick}", f"x={scratch}"]))


def _export_rgb(out: Path) -> Path:
    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgb.model import LacoConfig, LacoModel
    from lapp_model.rgb.network import LacoNetworkConfig

    torch.manual_seed(0)
    model = LacoModel(LacoConfig(
        image_encoder=ImageEncoderSpec(kind="scratch", image_size=32, patch_size=16, width=32, layers=1, heads=2),
        text_encoder=TextEncoderSpec(**TINY_TEXT),
        network=LacoNetworkConfig(d_model=32, n_layers=1, n_heads=2, state_hidden=(32,), head_hidden=(16,))))
    return export_model(model, out)


def _export_rgbd(out: Path) -> Path:
    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import export_model
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    torch.manual_seed(0)
    model = RgbdLacoModel(RgbdLacoConfig(text_encoder=TextEncoderSpec(**TINY_TEXT),
                                         network=RgbdNetworkConfig(d_point=16, n_heads=2, head_hidden=(16,),
                                                                   grounding="cross_attention")))
    return export_model(model, out)


@pytest.mark.slow
def test_tables_show_each_model_once_and_the_rgb_only_row(colour_shards, tmp_path, capsys):
    quick, rgb_only = _export_rgb(tmp_path / "quick"), _export_rgb(tmp_path / "rgb_only")
    out = tmp_path / "eval"
    assert evaluate.main(["--model", str(quick), "--shards", str(colour_shards), "--out", str(out),
                          "--rgb-only", str(rgb_only), "--ablation", f"pretrained text (MiniLM)={quick}"]) == 0
    tables = (out / "tables.md").read_text()
    backbones = tables[tables.index("## 4. Backbones"):]
    assert backbones.count("| LACO: image scratch, text scratch (acc) |") == 1
    assert f"| {eval_tables.RGB_ONLY_ROW}: image scratch, text scratch (acc) |" in backbones
    assert "pretrained text (MiniLM):" not in tables
    assert f"`pretrained text (MiniLM)` is the same model as `LACO` (`{quick}`)" in tables
    assert "| paper fine-tuned CLIP ViT-B/16 (acc, its data) | 71.5 | 64.9 | 65.14 | 72.9 | 68.9 |" in backbones
    assert eval_tables.POINT_CHECKER_ROW not in tables, "colour-only shards have no depth for the checker"
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["models"]) == {"LACO", eval_tables.RGB_ONLY_ROW}
    assert metrics["same_model_as"] == {"pretrained text (MiniLM)": "LACO"}
    assert metrics["paper"]["table1"]["LACO"]["2"] == 77.18
    capsys.readouterr()
    assert evaluate.main(["--model", str(quick), "--shards", str(colour_shards), "--out", str(out),
                          "--point-checker"]) == 1
    assert "--point-checker: in" in capsys.readouterr().err


def test_an_rgbd_model_needs_shards_with_depth(colour_shards, tmp_path, capsys):
    model = _export_rgbd(tmp_path / "rgbd")
    assert evaluate.main(["--model", str(model), "--shards", str(colour_shards), "--out", str(tmp_path / "e")]) == 1
    err = capsys.readouterr().err
    assert "(LACO) is an RGB-D model" in err and "no depth" in err


@pytest.mark.slow
def test_rgb_and_rgbd_models_and_the_checker_in_one_evaluation(tmp_path):
    """Shards of rendered episodes (depth, masks): both kinds of model and the checker's rows."""
    from pipelines import sim_render

    for split, seed in (("train", 2), ("unseen_class", 3)):
        assert sim_render.main(["--split", split, "--scenes", "4" if split == "train" else "2", "--seed", str(seed),
                                "--states-per-scene", "20", "--out", str(tmp_path / split)]) == 0
    shards = tmp_path / "shards"
    assert build_shards.main(["--episodes", str(tmp_path / "train"), str(tmp_path / "unseen_class"),
                              "--out", str(shards)]) == 0
    rgbd, rgb = _export_rgbd(tmp_path / "rgbd"), _export_rgb(tmp_path / "rgb")
    out = tmp_path / "eval"
    assert evaluate.main(["--model", str(rgbd), "--rgb-only", str(rgb), "--shards", str(shards), "--out", str(out),
                          "--point-checker"]) == 0
    tables = (out / "tables.md").read_text()
    assert f"| {eval_tables.POINT_CHECKER_ROW} (bal. acc) |" in tables
    assert "| LACO: RGB-D points, text scratch (acc) |" in tables
    assert f"| {eval_tables.RGB_ONLY_ROW}: image scratch, text scratch (acc) |" in tables
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["point_checker"]["by_split"]["test_unseen_class"]["accuracy"] > 0.9
    import csv

    per_n = {row["n"]: row for row in csv.DictReader((out / eval_tables.PER_N_CSV).open())}
    assert list(per_n) == list(eval_tables.N_CONDITIONED)
    for n, row in per_n.items():
        if n not in metrics["models"]["LACO"]["by_n_conditioned"]:  # no test sample names n objects
            assert row["laco_accuracy"] == "nan"
            continue
        assert float(row["laco_balanced_accuracy"]) == pytest.approx(
            metrics["models"]["LACO"]["by_n_conditioned"][n]["balanced_accuracy"], abs=1e-4)
        assert float(row["point_cloud_checker_oracle_masks_accuracy"]) == pytest.approx(
            metrics["point_checker"]["by_n_conditioned"][n]["accuracy"], abs=1e-4)
    for name in ("LACO", eval_tables.RGB_ONLY_ROW):
        assert set(metrics["models"][name]) == set(metrics["point_checker"])
    _evaluate_predicts_what_one_condition_at_a_time_does(shards, rgbd)
    _laco_errors_count_what_the_tables_count(shards, rgbd, metrics["models"]["LACO"]["by_split"]["test_unseen_class"])


def _laco_errors_count_what_the_tables_count(shards: Path, model: Path, table: dict) -> None:
    """``benchmarks/laco_errors.py`` splits a test split's errors by n and by contact: its counts add
    up to the split's samples, collisions and accuracy in evaluate's metrics (this dataset's test
    scenes are all held-out classes)."""
    from benchmarks.laco_errors import error_rows

    rows = error_rows(str(model), str(shards), "test_unseen_class")
    assert len(rows) > 1
    counts = {k: sum(r[k] for r in rows) for k in ("tp", "fn", "tn", "fp", "collisions")}
    assert counts["tp"] + counts["fn"] + counts["tn"] + counts["fp"] == table["n"]
    assert counts["collisions"] == counts["tp"] + counts["fn"] == round(table["n"] * table["positive_rate"])
    assert (counts["tp"] + counts["tn"]) / table["n"] == pytest.approx(table["accuracy"], abs=1e-9)
    for r in rows:
        if r["fn"]:  # a missed collision touches a forbidden object: its deepest contact is a penetration
            assert r["fn_median_forbidden_distance"] <= 0.0


def _evaluate_predicts_what_one_condition_at_a_time_does(shards: Path, cross_attention: Path) -> None:
    """evaluate encodes each frame once for all of its prompts (``FrameEncoding``): its predictions
    must be those of ``model.condition(frame, prompt)`` called afresh for every pair, for each way
    the prompt enters (cross attention, phrase similarity, none)."""
    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import load
    from lapp_model.inputs.point_bank import index_frame
    from lapp_model.inputs.shard_index import load_shard_index
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    index = load_shard_index(shards, splits=["test", "test_unseen_class"])
    torch.manual_seed(2)
    small = dict(d_point=16, n_heads=2, head_hidden=(16,))
    models = {"cross attention": load(cross_attention),
              "phrase similarity": RgbdLacoModel(RgbdLacoConfig(
                  text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
                  network=RgbdNetworkConfig(**small))),
              "no language": RgbdLacoModel(RgbdLacoConfig(text_encoder=TextEncoderSpec(**TINY_TEXT),
                                                          network=RgbdNetworkConfig(**small, use_language=False)))}
    rows = np.arange(len(index))
    pairs = {(int(index.sample_image[r]), int(index.sample_prompt[r])) for r in rows}
    assert len({image for image, _ in pairs}) < len(pairs)  # some frame has several prompts
    for name, model in models.items():
        batched = predict_module.predict(model, index, rows)
        alone = np.empty(len(rows), dtype=np.float32)
        for image, prompt in pairs:
            mine = rows[(index.sample_image[rows] == image) & (index.sample_prompt[rows] == prompt)]
            predictor = model.condition(index_frame(index, image), index.prompts[prompt])
            alone[mine] = predictor.prob(index.joints[index.sample_state[mine]]).numpy()
        np.testing.assert_allclose(batched, alone, atol=2e-5, err_msg=name)


@pytest.mark.slow
def test_table_5_scores_the_three_models_on_twin_and_proxy_real_test(sim2real_shards, tmp_path):
    """``--sim2real-shards`` with ``--twin-model`` and ``--finetuned-model``: Table 5's rows, computed from
    each model's predictions on the twin test scenes and on the held-out proxy-real recordings
    (``sim2real_shards``: ``tests/conftest.py``)."""
    from lapp_model.evaluation import sim2real as sim2real_table
    from pipelines import sim_render

    assert sim_render.main(["--split", "unseen_class", "--scenes", "1", "--seed", "2", "--states-per-scene", "12",
                            "--out", str(tmp_path / "sim")]) == 0
    assert build_shards.main(["--episodes", str(tmp_path / "sim"), "--out", str(tmp_path / "shards")]) == 0
    s2r = sim2real_shards
    general, twin = _export_rgbd(tmp_path / "general"), _export_rgbd(tmp_path / "twin_model")
    torch.manual_seed(1)
    finetuned = _export_rgbd(tmp_path / "finetuned")
    out = tmp_path / "eval"
    assert evaluate.main(["--model", str(general), "--shards", str(tmp_path / "shards"), "--out", str(out),
                          "--sim2real-shards", str(s2r), "--twin-model", str(twin),
                          "--finetuned-model", str(finetuned)]) == 0
    tables = (out / "tables.md").read_text()
    table5 = tables[tables.index("## 5. Sim to real"):]
    for row in sim2real_table.TABLE5_ROWS:
        for split in ("twin test", "proxy-real test"):
            assert f"| {row}, {split} (acc) |" in table5 and f"| {row}, {split} (bal. acc) |" in table5
    metrics = json.loads((out / "metrics.json").read_text())["sim2real"]
    assert list(metrics["models"]) == list(sim2real_table.TABLE5_ROWS)

    from lapp_model.evaluation.predict import SharedInputs, predict
    from lapp_model.export import load
    from lapp_model.inputs.shard_index import load_shard_index

    index = load_shard_index(s2r, splits=sim2real_table.SIM2REAL_SPLITS)
    shared = SharedInputs(index)
    for row, path in zip(sim2real_table.TABLE5_ROWS, (general, twin, finetuned), strict=True):
        model = load(path)
        for split in sim2real_table.SIM2REAL_SPLITS:
            rows = index.select([split], ["default"])
            assert len(rows), split
            acc = float(((predict(model, index, rows, shared=shared) > 0.5) == index.y_l[rows]).mean())
            assert metrics["models"][row][split]["overall"]["accuracy"] == pytest.approx(acc)
    twin_drop = 100 * (metrics["models"]["twin model"]["twin_test"]["overall"]["accuracy"]
                       - metrics["models"]["twin model"]["real_test"]["overall"]["accuracy"])
    assert metrics["gap"]["twin_gap"] == pytest.approx(twin_drop)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["sim2real"]["real_test_accuracy"]) == set(sim2real_table.TABLE5_ROWS)
    assert evaluate.main(["--model", str(general), "--shards", str(tmp_path / "shards"), "--out", str(out),
                          "--twin-model", str(twin)]) == 1


def test_the_gap_and_what_fine_tuning_recovers():
    from lapp_model.evaluation.sim2real import gap

    def row(sim, real):
        return {"twin_test": {"overall": {"accuracy": sim}}, "real_test": {"overall": {"accuracy": real}}}

    g = gap({"twin model": row(0.95, 0.85), "twin + fine-tuned": row(0.94, 0.91)})
    assert g.twin_gap == pytest.approx(10.0) and g.recovered == pytest.approx(0.6)
    assert g.twin_test_cost == pytest.approx(1.0)
    assert gap({"twin model": row(0.9, 0.92)}).recovered is None
    from lapp_model.evaluation.sim2real import table5_markdown

    def full(sim, real):
        return {split: {"overall": {"accuracy": v, "balanced_accuracy": v}, "by_n_conditioned": {}}
                for split, v in (("twin_test", sim), ("real_test", real))}

    said = table5_markdown({"twin model": full(0.95, 0.85), "twin + fine-tuned": full(0.9502, 0.91)}, "d")
    assert "loses 10.0 points" in said and "recovers 60 %" in said and "at no cost on twin test (+0.0" in said
    said = table5_markdown({"twin model": full(0.95, 0.85), "twin + fine-tuned": full(0.93, 0.91)}, "d")
    assert "costs 2.0 points on twin test" in said
