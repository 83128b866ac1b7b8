"""``lapp_model.grounding_report``: per phrase, the trained names it snaps to, the share of the frame's
points it allows and the warnings, on one rendered frame with the real default text encoder (MiniLM)."""

from __future__ import annotations

import io
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image

import lapp_model
from lapp_data.episode import read_episode
from lapp_model.backbones import TextEncoderSpec
from lapp_model.rgbd.grounding import ALLOWED_THRESHOLD, NameMatcher, object_words
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd.network import RgbdNetworkConfig
from lapp_model.rgbd.vocabulary import anchor_names
from pipelines import sim_render
from tests.support.trained_models import random_rgb_laco

ANCHORS = ("airplane", "red airplane", "laptop", "red laptop", "yellow laptop", "bottle", "yellow bottle", "duck")
WORDED = TextEncoderSpec(kind="sentence_transformers", granularity="phrases", phrase_template="a photo of a {}.")
"""The trained models' text path: MiniLM (pip-installed), each phrase worded as CLIP's zero-shot prompt."""


@pytest.fixture(scope="module")
def frame():
    """One rendered scene (seed 11: a laptop, a yellow bottle, a duck) as an RGB-D frame."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as out:
        assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "1", "--out", out]) == 0
        (path,) = Path(out).glob("*.mcap")
        image = read_episode(path).images[0]
    colour = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))
    return lapp_model.RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera,
                                capture_joints=image.capture_joints)


@pytest.fixture(scope="module")
def model():
    """A tiny random-weight RGB-D LACO with a small anchor vocabulary."""
    torch.manual_seed(0)
    m = RgbdLacoModel(RgbdLacoConfig(text_encoder=WORDED, network=RgbdNetworkConfig(
        d_point=16, neighbours=4, point_layers=1, n_heads=2, head_hidden=(16,), phrase_thresholds=True)))
    m.set_anchor_phrases(ANCHORS)
    return m


def test_anchor_names_and_object_words_drop_the_colour():
    assert anchor_names(ANCHORS) == ("airplane", "airplane", "laptop", "laptop", "laptop", "bottle", "bottle", "duck")
    assert anchor_names(("red", "red ball")) == ("red", "red ball"), "a colour alone or before no anchor is kept"
    assert object_words(" Red  Mug ") == "mug" and object_words("red") == "red" and object_words("mug") == "mug"


def test_the_report_snaps_each_phrase_and_flags_what_no_trained_name_matches(model, frame):
    report = lapp_model.grounding_report(model, frame, "red airplane, zorblax quux, aircraft",
                                         known_phrases={"airplane": ["aircraft"], "mug": ["cup"]})
    assert isinstance(report, lapp_model.GroundingReport) and report.model_kind == "rgbd"
    assert report.vocabulary == ("airplane", "laptop", "bottle", "duck")
    assert [p.phrase for p in report.phrases] == ["red airplane", "zorblax quux", "aircraft"]
    for p in report.phrases:
        assert isinstance(p, lapp_model.PhraseGrounding)
        assert {n for n, _ in p.snaps_to} == set(report.vocabulary)
        assert sum(w for _, w in p.snaps_to) == pytest.approx(1.0, abs=1e-5)
        assert [w for _, w in p.snaps_to] == sorted((w for _, w in p.snaps_to), reverse=True)
        assert 0.0 <= p.allowed_share <= 1.0 and p.points > 0 and 0 <= p.allowed_points <= p.points
    red_airplane, nonsense, aircraft = report.phrases
    assert red_airplane.snaps_to[0][0] == "airplane" and red_airplane.snaps_to[0][1] > 0.9, "its colours count with it"
    assert red_airplane.match_name == "airplane" and red_airplane.match_score == pytest.approx(1.0, abs=1e-5)
    assert not red_airplane.unknown and aircraft.match_score == pytest.approx(1.0, abs=1e-5), "a known phrase"
    assert nonsense.unknown and nonsense.match_score < lapp_model.UNKNOWN_NAME_THRESHOLD
    assert any("'zorblax quux' matches no trained name well" in w for w in nonsense.warnings)
    assert not any("matches no trained name" in w for w in (*red_airplane.warnings, *aircraft.warnings))
    assert len(report.lines()) == 3 and "snaps to airplane" in report.lines()[0]

    doc = json.loads(json.dumps(report.to_json()))
    assert doc["prompt"] == "red airplane, zorblax quux, aircraft" and len(doc["phrases"]) == 3
    assert doc["phrases"][1]["unknown"] is True and doc["warnings"] == report.warnings
    assert doc["thresholds"] == {"unknown_name": lapp_model.UNKNOWN_NAME_THRESHOLD, "allowed": ALLOWED_THRESHOLD}


def test_the_allowed_share_counts_the_points_over_the_threshold(model, frame):
    """The random model's point vectors sit far from every phrase (p(allowed) ~ sigmoid(-7)): nothing in
    view matches; with the match's bias raised every point is allowed, and the warning goes."""
    phrase = lapp_model.grounding_report(model, frame, "duck").phrases[0]
    assert phrase.allowed_points == 0 and phrase.allowed_share == 0.0 and phrase.max_allowed < ALLOWED_THRESHOLD
    assert "nothing in view matches 'duck'" in phrase.warnings
    assert not phrase.unknown, "a trained name"
    generous = RgbdLacoModel(model.config)
    generous.load_state_dict(model.state_dict())
    with torch.no_grad():
        generous.network.match_bias.fill_(20.0)
    phrase = lapp_model.grounding_report(generous, frame, "duck").phrases[0]
    assert phrase.allowed_points == phrase.points > 0 and phrase.allowed_share == 1.0 and phrase.warnings == ()


def test_models_without_a_vocabulary_say_so(model, frame, tmp_path):
    bare = RgbdLacoModel(RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers",
                                                                     granularity="phrases"),
                                        network=replace(model.config.network, anchor_phrases=())))
    report = lapp_model.grounding_report(bare, frame, "duck")
    assert report.vocabulary == () and report.phrases[0].snaps_to == () and report.phrases[0].match_score is None
    assert "no anchor vocabulary" in report.note and report.phrases[0].allowed_points is not None

    rgb = lapp_model.load(random_rgb_laco(tmp_path / "rgb", seed=0))
    report = lapp_model.grounding_report(rgb, frame.colour, "duck, mug")
    assert report.model_kind == "rgb" and [p.phrase for p in report.phrases] == ["duck", "mug"]
    assert all(p.snaps_to == () and p.allowed_share is None and p.warnings == () for p in report.phrases)
    assert "an RGB model has no training vocabulary" in report.note and report.lines()[-1].endswith("network")
    assert report.to_json()["phrases"][0]["allowed_share"] is None


def test_the_matcher_leaves_a_phrase_out_of_its_own_keys():
    """The benchmark's leave-one-out: a known phrase scored with itself left out matches only the rest."""
    from lapp_model.backbones import build_text_encoder

    matcher = NameMatcher(build_text_encoder(WORDED), ["airplane", "laptop"], {"airplane": ["aircraft"], "x": ["y"]})
    assert [k for k, _ in matcher.keys] == ["airplane", "laptop", "aircraft"], "only trained names' phrases count"
    (name, with_self), = matcher.match(["aircraft"])
    (_, without), = matcher.match(["aircraft"], leave_out=True)
    assert name == "airplane" and with_self == pytest.approx(1.0, abs=1e-5) and 0.8 < without < 0.99
