"""Exports users already have keep loading and predicting the same.

The fixtures were written by the code before ``lapp_model`` was split by model (config.json
version 1: ``network_kind``, the network under ``network`` for both kinds); today's code
migrates them on read (``lapp_model.export._from_version_1``).
"""

import json
from pathlib import Path

import numpy as np
import pytest

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "legacy_exports"


def _reference() -> dict:
    return json.loads((FIXTURES / "reference.json").read_text())


def _colour_and_frame(ref: dict):
    from lapp_model import frame_from_arrays

    spec = ref["frame"]
    rng = np.random.default_rng(spec["seed"])  # the fixture script drew the colour image first
    colour = rng.integers(0, 255, (spec["height"], spec["width"], 3), dtype=np.uint8)
    depth = np.full((spec["height"], spec["width"]), spec["far_mm"], np.uint16)
    r0, r1, c0, c1 = spec["box"]
    depth[r0:r1, c0:c1] = spec["near_mm"]
    frame = frame_from_arrays(colour, depth, np.array(spec["intrinsics"]), np.array(spec["camera_to_base"]),
                              np.zeros(7))
    return colour, frame


def test_the_fixtures_are_version_1_exports():
    for kind in ("rgb", "rgbd"):
        config = json.loads((FIXTURES / kind / "config.json").read_text())
        assert config["version"] == 1 and "kind" not in config
    assert json.loads((FIXTURES / "rgbd" / "config.json").read_text())["network_kind"] == "rgbd"


@pytest.mark.parametrize("kind", ["rgb", "rgbd"])
def test_a_version_1_export_loads_and_predicts_as_it_did(kind):
    import lapp_model

    ref = _reference()
    colour, frame = _colour_and_frame(ref)
    model = lapp_model.load(FIXTURES / kind)
    assert model.kind == kind
    assert isinstance(model, lapp_model.RgbdLacoModel if kind == "rgbd" else lapp_model.LacoModel)
    predictor = model.condition(frame if kind == "rgbd" else colour, ref[kind]["prompt"])
    assert isinstance(predictor, lapp_model.LacoPredictor)
    prob, grad = predictor.prob_and_grad(np.asarray(ref["q"], np.float32))
    np.testing.assert_allclose(prob, ref[kind]["prob"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(grad, ref[kind]["grad"], rtol=1e-4, atol=1e-6)


def test_the_rgb_model_sees_the_colour_of_an_rgbd_frame():
    """One protocol: the RGB model takes the same RgbdFrame a planner hands the RGB-D one."""
    import lapp_model

    ref = _reference()
    colour, frame = _colour_and_frame(ref)
    model = lapp_model.load(FIXTURES / "rgb")
    q = np.asarray(ref["q"], np.float32)
    np.testing.assert_array_equal(model.condition(frame, "the bottle").prob(q), model.condition(colour, "the bottle").prob(q))


def test_a_version_1_export_rewritten_is_version_2_with_the_training_keys(tmp_path):
    from lapp_model.export import EXPORT_VERSION, export_model, load, read_config

    model = load(FIXTURES / "rgbd")
    export_model(model, tmp_path / "again")
    config = json.loads((tmp_path / "again" / "config.json").read_text())
    assert config["version"] == EXPORT_VERSION == 2
    assert config["kind"] == "rgbd" and "rgbd_network" in config and "network" not in config
    assert read_config(tmp_path / "again")["rgbd_network"] == read_config(FIXTURES / "rgbd")["rgbd_network"]
