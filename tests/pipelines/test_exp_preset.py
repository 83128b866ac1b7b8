"""DVC experiment presets (``pipelines.exp_preset``) and the plots ``dvc plots show`` draws."""

from __future__ import annotations


import pytest
import yaml

from pipelines import exp_preset
from tests.support.paths import ROOT


def test_a_preset_becomes_one_flag_per_changed_parameter(tmp_path):
    base = tmp_path / "params.yaml"
    base.write_text("seed: 0\nsim:\n  train_scenes: 800\n  depth_noise: d435\ntrain:\n  accelerator: cpu\n")
    preset = tmp_path / "preset.yaml"
    preset.write_text("sim:\n  train_scenes: 5000\n  depth_noise: d435\ntrain:\n  accelerator: gpu\n")
    assert exp_preset.preset_flags(preset, base) == ["-S", "sim.train_scenes=5000", "-S", "train.accelerator=gpu"]
    preset.write_text("sim:\n  train_scene: 5000\n")
    with pytest.raises(exp_preset.UserInputError, match=r"preset.yaml: sim.train_scene: not a parameter of"):
        exp_preset.preset_flags(preset, base)


def test_the_paper_preset_only_names_parameters_of_the_pipeline(capsys):
    flags = exp_preset.preset_flags(ROOT / "params_paper.yaml", ROOT / "params.yaml")
    assert "sim.train_scenes=5000" in flags and "sim.states_per_scene=40" in flags
    assert exp_preset.main([str(ROOT / "params_paper.yaml"), "--params", str(ROOT / "params.yaml")]) == 0
    assert capsys.readouterr().out.split() == flags


def test_the_table_1_plots_name_columns_that_evaluate_writes():
    from lapp_model.evaluation import tables as eval_tables

    written = {f"{eval_tables.plot_column(row)}_{key}" for row in
               ("LACO", eval_tables.BASELINE_ROW, eval_tables.BLIND_ROW, eval_tables.POINT_CHECKER_ROW)
               for key in ("accuracy", "balanced_accuracy")}
    plots = yaml.safe_load((ROOT / "dvc.yaml").read_text())["plots"]
    named = [c for plot in plots for definition in plot.values()
             for columns in definition["y"].values() for c in columns]
    assert named and set(named) <= written
    assert all(f"outputs/eval/{eval_tables.PER_N_CSV}" in definition["y"] for plot in plots for definition in plot.values())


@pytest.mark.parametrize("key", ["two\nlines", "a\u2028b", "x y"])
def test_an_unknown_key_that_is_no_plain_word_is_quoted_on_one_line(tmp_path, key):
    base = tmp_path / "params.yaml"
    base.write_text("seed: 0\n")
    preset = tmp_path / "preset.yaml"
    preset.write_text(yaml.safe_dump({"sim": {key: 1}}))
    with pytest.raises(exp_preset.UserInputError) as raised:
        exp_preset.preset_flags(preset, base)
    assert str(raised.value) == f"{preset}: {'sim.' + key!r}: not a parameter of {base}"
