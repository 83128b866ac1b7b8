"""``planning.plan`` prints the grounding report (one line per phrase) and puts it in plan.json (``grounding``),
its warnings included, and plans all the same: a tiny RGB-D LACO with a small vocabulary on one rendered frame."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planning.plan import main
from tests.support.trained_models import random_rgbd_laco

VOCABULARY = ("duck", "yellow duck", "laptop", "bottle", "yellow bottle")
"""The tiny model's anchor phrases: its trained names are the duck, the laptop and the bottle."""

FREE = "0.6"
"""Above every probability of the random-weight model: LACO calls every state free."""


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> Path:
    """One rendered scene (seed 11: a laptop, a yellow bottle, a duck), one RGB-D frame with capture joints."""
    from pipelines import sim_render

    out = tmp_path_factory.mktemp("grounding_episode")
    assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "1", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A random-weight RGB-D LACO whose vocabulary is the duck, the laptop and the bottle, exported."""
    return random_rgbd_laco(tmp_path_factory.mktemp("grounding_model"), VOCABULARY, phrase_template="a photo of a {}.")


def test_plan_json_carries_the_grounding_and_stdout_a_line_per_phrase(episode, model_dir, tmp_path, capsys):
    out = tmp_path / "plan"
    code = main(["--episode", str(episode), "--frame", "0", "--model", str(model_dir), "--out", str(out),
                 "--prompt", "you may push the lego brick and the duck", "--goal-position", "0.4", "0.1", "0.2",
                 "--threshold", FREE, "--no-rerun"])
    printed = capsys.readouterr().out.strip().splitlines()
    assert code == 0, printed
    doc = json.loads((out / "plan.json").read_text())
    assert doc["status"] == "ok" and doc["conditioned_prompt"] == "duck", "the unknown name is left out"
    assert doc["unknown_names"]["dropped"] == ["lego brick"] and doc["unknown_names"]["allowed_anyway"] is False
    grounding = doc["grounding"]
    assert grounding["prompt"] == "lego brick, duck" and grounding["model_kind"] == "rgbd"
    assert grounding["vocabulary"] == ["duck", "laptop", "bottle"]
    lego, duck = grounding["phrases"]
    assert lego["phrase"] == "lego brick" and lego["unknown"] is True
    assert any("'lego brick' matches no trained name well" in w for w in lego["warnings"])
    assert duck["unknown"] is False and duck["snaps_to"][0]["name"] == "duck"
    assert duck["match"] == {"name": "duck", "score": pytest.approx(1.0, abs=1e-4)}
    for phrase in (lego, duck):
        assert sum(s["weight"] for s in phrase["snaps_to"]) == pytest.approx(1.0, abs=1e-3)
        assert 0.0 <= phrase["allowed_share"] <= 1.0 and phrase["points"] > 0
    assert grounding["warnings"] == [*lego["warnings"], *duck["warnings"]]
    assert "grounding_s" in doc["timings"]

    lines = [line for line in printed if line.startswith("grounding: ")]
    assert len(lines) == 2 and lines[0].startswith("grounding: 'lego brick': snaps to ")
    assert "WARNING: 'lego brick' matches no trained name well" in lines[0]
    assert "match 1.00 (duck)" in lines[1] and printed[-1].startswith("ok: ")
    (note,) = [line for line in printed if line.startswith("unknown names: ")]
    assert "'lego brick' matches no trained name well" in note and "planned as if nothing it names were allowed" in note


def test_a_synonym_of_a_trained_name_is_known_through_the_catalog(episode, model_dir, tmp_path):
    """The catalog's synonyms and descriptions of the trained names are their known phrases: "rubber duck"
    (a catalog synonym of "duck") matches it exactly, the held-out "bunny" matches nothing well."""
    import lapp_model
    from planning.frame_sources import EpisodeFrame
    from planning.scene_plan import JointGoal, PlanSettings, plan

    frame = EpisodeFrame(episode, 0).read().frame
    result = plan(frame, "rubber duck, bunny", JointGoal((0.3, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0)),
                  lapp_model.load(model_dir), settings=PlanSettings(laco_threshold=0.6))
    duck, bunny = result.grounding.phrases
    assert duck.match_name == "duck" and duck.match_score == pytest.approx(1.0, abs=1e-5) and not duck.unknown
    assert bunny.unknown and result.to_json()["grounding"]["phrases"][1]["unknown"] is True
