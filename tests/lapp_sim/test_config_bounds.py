"""The counts a sim_render ``--config`` YAML sets are bounded (issue 25, "sizes without bounds").

Frames per scene, joint states per scene and the sampler camera's image size were unbounded: a
``frames_per_scene: 100000000`` or a ``camera: {width: 64000}`` went on to allocate (or crash the
renderer) per scene. Each is checked in its dataclass's ``__post_init__`` against ``lapp_data.bounds``,
so a config read with ``from_dict`` names the file and the field, and a config built in code is
refused the same way. The shipped parameter files stay within every bound.
"""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import yaml

from lapp_data.bounds import (
    MAX_DEPTH_PATCHES,
    MAX_FRAMES_PER_SCENE,
    MAX_GOAL_POOL,
    MAX_GOAL_POOLS,
    MAX_IMAGE_SIDE,
    MAX_OBJECTS_PER_SCENE,
    MAX_PLACEMENT_ATTEMPTS,
    MAX_PLAN_ITERATIONS,
    MAX_PLANS_PER_SCENE,
    MAX_STATES_PER_SCENE,
)
from lapp_data.specs import SpecError, from_dict, to_dict
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.episodes import EpisodeConfig
from lapp_sim.joint_states import ConfigurationSamplerConfig
from lapp_sim.scene_sampler import CameraConfig, SamplerConfig
from tests.support.paths import ROOT


def test_frames_per_scene_over_the_bound_names_the_file_and_field():
    EpisodeConfig(frames_per_scene=MAX_FRAMES_PER_SCENE.limit)
    with pytest.raises(SpecError) as raised:
        from_dict(EpisodeConfig, {"frames_per_scene": 10**8}, "cfg.yaml")
    assert str(raised.value) == (f"cfg.yaml.frames_per_scene: 100000000 frames is over the bound of "
                                 f"{MAX_FRAMES_PER_SCENE.limit} (lapp_data.bounds.MAX_FRAMES_PER_SCENE)")


def test_states_per_scene_over_the_bound_names_the_file_and_field():
    ConfigurationSamplerConfig(n_states=MAX_STATES_PER_SCENE.limit)
    with pytest.raises(SpecError) as raised:
        from_dict(EpisodeConfig, {"configurations": {"n_states": MAX_STATES_PER_SCENE.limit + 1}}, "cfg.yaml")
    assert str(raised.value) == (f"cfg.yaml.configurations.n_states: {MAX_STATES_PER_SCENE.limit + 1} states is "
                                 f"over the bound of {MAX_STATES_PER_SCENE.limit} "
                                 f"(lapp_data.bounds.MAX_STATES_PER_SCENE)")


@pytest.mark.parametrize("side", ["width", "height"])
def test_a_camera_image_side_over_the_bound_names_the_file_and_field(side):
    CameraConfig(**{side: MAX_IMAGE_SIDE.limit})
    with pytest.raises(SpecError) as raised:
        from_dict(EpisodeConfig, {"sampler": {"camera": {side: 64000}}}, "cfg.yaml")
    assert str(raised.value) == (f"cfg.yaml.sampler.camera.{side}: 64000 px is over the bound of "
                                 f"{MAX_IMAGE_SIDE.limit} (lapp_data.bounds.MAX_IMAGE_SIDE)")


def test_a_config_built_in_code_is_refused_as_well():
    with pytest.raises(SpecError, match=r"^frames_per_scene: 5000 frames is over the bound"):
        replace(EpisodeConfig(), frames_per_scene=5000)
    with pytest.raises(SpecError, match=r"^n_states: 200000 states is over the bound"):
        ConfigurationSamplerConfig(n_states=200_000)
    with pytest.raises(SpecError, match=r"^width: 4097 px is over the bound"):
        CameraConfig(width=4097)


@pytest.mark.parametrize("params", ["params.yaml", "params_paper.yaml"])
def test_the_shipped_parameters_are_within_the_bounds(params):
    sim = yaml.safe_load((ROOT / params).read_text())["sim"]
    for key, value in sim.items():
        if key.endswith("frames_per_scene"):
            EpisodeConfig(frames_per_scene=value)
        elif key.endswith("states_per_scene"):
            ConfigurationSamplerConfig(n_states=value)
    EpisodeConfig()  # the defaults, the sampler camera's 224 x 224 among them


COUNT_FIELDS = [
    # (the field's path under EpisodeConfig, its bound)
    ("sampler.max_objects", MAX_OBJECTS_PER_SCENE),
    ("sampler.max_placement_attempts", MAX_PLACEMENT_ATTEMPTS),
    ("configurations.goal_pool_size", MAX_GOAL_POOL),
    ("configurations.max_goal_pools", MAX_GOAL_POOLS),
    ("configurations.plan_iterations", MAX_PLAN_ITERATIONS),
    ("configurations.plan_motion_checks", MAX_PLAN_ITERATIONS),
    ("configurations.max_plans", MAX_PLANS_PER_SCENE),
    ("configurations.states_per_path", MAX_STATES_PER_SCENE),
    ("depth_noise.edge_radius", MAX_IMAGE_SIDE),
]


def _nested(path: str, value) -> dict:
    parent, name = path.split(".")
    return {parent: {name: value}}


@pytest.mark.parametrize(("path", "bound"), COUNT_FIELDS, ids=[path for path, _ in COUNT_FIELDS])
def test_a_count_over_its_bound_names_the_file_and_field(path, bound):
    from_dict(EpisodeConfig, _nested(path, bound.limit), "cfg.yaml")  # the bound itself is allowed
    with pytest.raises(SpecError) as raised:
        from_dict(EpisodeConfig, _nested(path, bound.limit + 1), "cfg.yaml")
    assert str(raised.value) == f"cfg.yaml.{path}: {bound.describe(bound.limit + 1)}"
    assert "\n" not in str(raised.value)


def test_the_depth_patches_over_their_bound_name_the_file_and_field():
    from_dict(EpisodeConfig, {"depth_noise": {"patch_count": [0, MAX_DEPTH_PATCHES.limit]}}, "cfg.yaml")
    with pytest.raises(SpecError) as raised:
        from_dict(EpisodeConfig, {"depth_noise": {"patch_count": [0, 10**9]}}, "cfg.yaml")
    assert str(raised.value) == f"cfg.yaml.depth_noise.patch_count: {MAX_DEPTH_PATCHES.describe(10**9)}"


def test_the_counts_are_refused_in_code_as_well():
    with pytest.raises(SpecError, match=r"^max_objects: 65 objects is over the bound of 64 "):
        SamplerConfig(max_objects=65)
    with pytest.raises(SpecError, match=r"^goal_pool_size: 10000000 configurations is over the bound"):
        ConfigurationSamplerConfig(goal_pool_size=10**7)
    with pytest.raises(SpecError, match=r"^edge_radius: 5000 px is over the bound"):
        DepthNoiseConfig(edge_radius=5000)


def test_the_recorded_configs_of_the_pipelines_datasets_still_load():
    """The configs the pipeline's sim_render runs recorded (each dataset folder's ``sim_render.json``,
    where the pipeline has run here) load unchanged: every bound is above what they set."""
    records = sorted((ROOT / "datasets").glob("*/sim_render.json"))
    if not records:
        pytest.skip("no sim_render run here (datasets/ is the pipeline's output)")
    for record in records:
        episode = json.loads(record.read_text())["config"]["episode"]
        episode.pop("rig", None)  # the rig file's own bounds are tests/lapp_sim/test_rig_bounds.py's
        loaded = to_dict(from_dict(EpisodeConfig, episode, str(record)))
        assert {key: loaded[key] for key in episode} == episode
    from_dict(EpisodeConfig, {"depth_noise": to_dict(DepthNoiseConfig.none())}, "none")  # the other preset
