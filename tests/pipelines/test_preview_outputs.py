"""preview overwrites only what it wrote (issue 25): a user's ``x.json`` beside ``--out x.png``, or an
``x.png`` without the stage's sidecar, is refused in one line before a scene is rendered."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipelines import preview

ONE_SCENE = ("--seed", "1", "--scenes", "1", "--depth-noise", "none")


def run(out: Path) -> int:
    return preview.main([*ONE_SCENE, "--out", str(out)])


def error_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]


USERS_JSON = {
    "a user's settings": '{"threshold": 0.5}\n',
    "only some of the sidecar's keys": '{"args": {}, "scenes": []}\n',
    "not JSON": "seed: 1\n",
}


@pytest.mark.parametrize("case", list(USERS_JSON))
def test_a_users_json_beside_the_png_is_never_overwritten(tmp_path, capsys, case):
    out, theirs = tmp_path / "x.png", tmp_path / "x.json"
    theirs.write_text(USERS_JSON[case])
    assert run(out) == 1
    assert theirs.read_text() == USERS_JSON[case]
    assert not out.exists()
    assert error_lines(capsys) == [
        (f"error: --out {out}: {theirs} is not a preview sidecar written by pipelines.preview (a JSON object of "
        "args, sampler_config, scenes); refusing to overwrite it (move it away or choose another --out) "
        "(-v shows the traceback)")]


def test_a_png_without_the_stages_sidecar_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "x.png"
    out.write_bytes(b"a user's picture")
    assert run(out) == 1
    assert out.read_bytes() == b"a user's picture"
    assert not (tmp_path / "x.json").exists()
    assert len(error_lines(capsys)) == 1


def test_an_out_ending_in_json_is_refused(tmp_path, capsys):
    out = tmp_path / "x.json"
    assert run(out) == 1
    assert not out.exists()
    assert error_lines(capsys) == [(f"error: --out {out}: must not end in .json: the preview's sidecar x.json is "
                                   "written beside the PNG under that name (-v shows the traceback)")]


def test_a_rerun_replaces_the_stages_own_png_and_sidecar(tmp_path):
    out, sidecar = tmp_path / "x.png", tmp_path / "x.json"
    assert run(out) == 0
    first = (out.read_bytes(), sidecar.read_bytes())
    assert preview.is_preview_sidecar(sidecar)
    out.write_bytes(b"stale")  # what an earlier, different preview left
    assert run(out) == 0
    assert (out.read_bytes(), sidecar.read_bytes()) == first
    assert json.loads(sidecar.read_text())["args"]["out"] == str(out)
