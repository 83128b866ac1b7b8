"""SceneSpec: exact JSON round trip, and errors that name the broken field."""

from __future__ import annotations

import json

import pytest

from lapp_data.scene import ObjectSpec, Pose, SceneSpec
from lapp_data.specs import SpecError
from tests.support.scenes import make_scene


def _scene_with_objects():
    objects = (
        ObjectSpec(category="mug", instance=12, colour="red", rgb=(0.81, 0.1234567890123, 0.1),
                   pose=Pose((0.4, -0.1, 0.0), (0.0, 0.0, 0.3826834323650898, 0.9238795325112867))),
        ObjectSpec(category="teddy bear", instance=1_000_003, colour="pink", rgb=(0.9, 0.5, 0.7),
                   pose=Pose((0.5, 0.2, 0.0)), scale=1.1),
    )
    return make_scene(objects, seed=42)


def test_json_round_trip_is_exact():
    spec = _scene_with_objects()
    text = spec.to_json()
    again = SceneSpec.from_json(text)
    assert again == spec
    assert again.to_json() == text
    assert again.objects[0].rgb[1] == 0.1234567890123


def test_camera_look_at_points_the_optical_axis_at_the_target():
    import numpy as np

    cam = _scene_with_objects().camera
    t = cam.pose.matrix()
    forward = t[:3, 2]
    to_target = np.array([0.22, 0.0, 0.0]) - t[:3, 3]
    np.testing.assert_allclose(forward, to_target / np.linalg.norm(to_target), atol=1e-9)
    assert cam.vertical_fov_deg == pytest.approx(42.0)
    pitch = np.degrees(np.arcsin(-forward[2]))
    assert 45 < pitch < 55  # the paper's camera looks about 50 degrees down


def _drop(data, path):
    *parents, last = path
    node = data
    for key in parents:
        node = node[key]
    del node[last]


@pytest.mark.parametrize("path, expected", [
    (("objects", 1, "pose", "position"), r"scene\.objects\[1\]\.pose\.position: missing"),
    (("camera", "fx"), r"scene\.camera\.fx: missing"),
    (("robot",), r"scene\.robot: missing"),
])
def test_missing_field_is_named(path, expected):
    data = _scene_with_objects().to_dict()
    _drop(data, path)
    with pytest.raises(SpecError, match=expected):
        SceneSpec.from_dict(data)


def test_wrong_values_are_named():
    data = _scene_with_objects().to_dict()
    data["objects"][0]["pose"]["position"] = [0.1, 0.2]
    with pytest.raises(SpecError, match=r"objects\[0\]\.pose\.position: expected 3 values"):
        SceneSpec.from_dict(data)
    data = _scene_with_objects().to_dict()
    data["objects"][0]["colour"] = "mauve"
    with pytest.raises(SpecError, match=r"objects\[0\].*unknown colour 'mauve'"):
        SceneSpec.from_dict(data)
    data = _scene_with_objects().to_dict()
    data["source"] = "cgi"
    with pytest.raises(SpecError, match=r"scene\.source: 'cgi' is not one of"):
        SceneSpec.from_dict(data)
    data = _scene_with_objects().to_dict()
    data["objects"][0]["colour_name"] = "red"
    with pytest.raises(SpecError, match=r"unknown field\(s\) colour_name"):
        SceneSpec.from_dict(data)
    data = _scene_with_objects().to_dict()
    data["robot"]["home"][2] = float("nan")
    with pytest.raises(SpecError, match=r"robot\.home\[2\]: must be finite"):
        SceneSpec.from_dict(json.loads(json.dumps(data)))


def test_bad_json_names_the_source():
    with pytest.raises(SpecError, match="episode_7.mcap: not valid JSON"):
        SceneSpec.from_json("{not json", source_name="episode_7.mcap")


@pytest.mark.parametrize(("text", "why"), [
    ('{"seed": ' + "1" * 5000 + "}", "not valid JSON (Exceeds the limit (4300 digits)"),
    ("[" * 100_000 + "]" * 100_000, "nesting: too deep to parse"),
    ('{"objects": ' + "[" * 70 + "]" * 70 + "}", "nesting: at least 65 levels"),
])
def test_scene_json_that_json_loads_fails_on_is_a_spec_error_naming_the_source(text, why):
    """RecursionError and ValueError (a long integer) are no JSONDecodeError (issue 25)."""
    with pytest.raises(SpecError) as raised:
        SceneSpec.from_json(text, source_name="shards: scene a")
    assert str(raised.value).startswith(f"shards: scene a: {why}")


def test_real_scene_with_unknown_poses_and_light_round_trips_but_cannot_be_simulated():
    from dataclasses import replace

    from lapp_sim.world import World

    spec = _scene_with_objects()
    real = replace(spec, source="real", lighting=None, floor=None,
                   objects=tuple(replace(o, pose=None) for o in spec.objects))
    assert SceneSpec.from_json(real.to_json()) == real
    with pytest.raises(SpecError, match=r"objects\[0\]\.pose: .*no measured pose"):
        World(real)
