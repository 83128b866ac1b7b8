"""The counts a sim_render ``--config`` YAML sets are bounded (issue 25, "sizes without bounds").

Frames per scene, joint states per scene and the sampler camera's image size were unbounded: a
``frames_per_scene: 100000000`` or a ``camera: {width: 64000}`` went on to allocate (or crash the
renderer) per scene. Each is checked in its dataclass's ``__post_init__`` against ``lapp_data.bounds``,
so a config read with ``from_dict`` names the file and the field, and a config built in code is
refused the same way. The shipped parameter files stay within every bound.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import yaml

from lapp_data.bounds import MAX_FRAMES_PER_SCENE, MAX_IMAGE_SIDE, MAX_STATES_PER_SCENE
from lapp_data.specs import SpecError, from_dict
from lapp_sim.episodes import EpisodeConfig
from lapp_sim.joint_states import ConfigurationSamplerConfig
from lapp_sim.scene_sampler import CameraConfig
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
