"""A negative ``--seed`` is an argument error (one line, exit 2), not numpy's traceback from deep
inside a run (issue 25: sim_render, make_proxy_real and preview raised; build_shards blamed the
episodes)."""

import importlib

import pytest

STAGES = {
    "sim_render": ["--scenes", "1", "--out", "{tmp}/out"],
    "make_proxy_real": ["--rig", "{tmp}/rig.yaml", "--scenes", "1", "--out", "{tmp}/out"],
    "preview": ["--out", "{tmp}/preview.png"],
    "build_shards": ["--episodes", "{tmp}", "--out", "{tmp}/shards"],
}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_negative_seed_is_a_one_line_argument_error(stage, tmp_path, capsys):
    main = importlib.import_module(f"pipelines.{stage}").main
    argv = [a.format(tmp=tmp_path) for a in STAGES[stage]] + ["--seed", "-1"]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert errors == [f"python -m pipelines.{stage}: error: argument --seed: must be >= 0, got -1"]
    assert not (tmp_path / "out").exists() and not (tmp_path / "shards").exists()
