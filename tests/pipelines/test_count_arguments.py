"""Every count a stage's flag sets has its bound from ``lapp_data.bounds`` (issue 25, "sizes without
bounds"): over it is an argument error (one line naming the flag and the bound, exit 2) before
anything is rendered or written; at it, the flag is accepted."""

import importlib

import pytest

from lapp_data.bounds import MAX_FRAMES_PER_SCENE, MAX_PREVIEW_SCENES, MAX_SCENES, MAX_STATES_PER_SCENE

BASE = {
    "sim_render": ["--scenes", "1", "--out", "{tmp}/out"],
    "make_proxy_real": ["--rig", "{tmp}/rig.yaml", "--scenes", "1", "--out", "{tmp}/out"],
    "preview": ["--out", "{tmp}/out/preview.png"],
}
COUNTS = [
    ("sim_render", "--scenes", MAX_SCENES),
    ("sim_render", "--start", MAX_SCENES),
    ("sim_render", "--frames-per-scene", MAX_FRAMES_PER_SCENE),
    ("sim_render", "--states-per-scene", MAX_STATES_PER_SCENE),
    ("make_proxy_real", "--scenes", MAX_SCENES),
    ("make_proxy_real", "--frames-per-scene", MAX_FRAMES_PER_SCENE),
    ("make_proxy_real", "--states-per-scene", MAX_STATES_PER_SCENE),
    ("make_proxy_real", "--test-scenes", MAX_SCENES),
    ("make_proxy_real", "--val-scenes", MAX_SCENES),
    ("preview", "--scenes", MAX_PREVIEW_SCENES),
    ("preview", "--columns", MAX_PREVIEW_SCENES),
]


def _argv(stage: str, tmp_path, flag: str, value: int) -> list[str]:
    return [a.format(tmp=tmp_path) for a in BASE[stage]] + [flag, str(value)]


@pytest.mark.parametrize(("stage", "flag", "bound"), COUNTS, ids=[f"{s} {f}" for s, f, _ in COUNTS])
def test_a_count_over_its_bound_is_a_one_line_argument_error(stage, flag, bound, tmp_path, capsys):
    module = importlib.import_module(f"pipelines.{stage}")
    value = bound.limit + 1
    with pytest.raises(SystemExit) as exit_info:
        module.main(_argv(stage, tmp_path, flag, value))
    assert exit_info.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert errors == [f"python -m pipelines.{stage}: error: argument {flag}: {bound.describe(value)}"]
    assert bound.describe(value) == (f"{value} {bound.unit} is over the bound of {bound.limit} "
                                     f"(lapp_data.bounds.{bound.name})")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("stage", "flag", "bound"), COUNTS, ids=[f"{s} {f}" for s, f, _ in COUNTS])
def test_a_count_at_its_bound_is_accepted(stage, flag, bound, tmp_path):
    module = importlib.import_module(f"pipelines.{stage}")
    argv = _argv(stage, tmp_path, flag, bound.limit)
    if flag in ("--test-scenes", "--val-scenes"):
        argv += ["--scenes", str(MAX_SCENES.limit)]  # held-out scenes are some of --scenes
    args = module.parse_args(argv)
    assert getattr(args, flag.removeprefix("--").replace("-", "_")) == bound.limit


def test_workers_over_its_bound_is_one_argument_error(capsys):
    from lapp_data.bounds import MAX_WORKERS  # the bound's constant, named in the message
    from pipelines import build_shards

    with pytest.raises(SystemExit) as exited:
        build_shards.main(["--episodes", "x", "--out", "y", "--workers", str(MAX_WORKERS.limit + 1)])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "--workers" in err and "MAX_WORKERS" in err
