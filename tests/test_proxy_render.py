"""The proxy-real renderer (``lapp_sim.proxy_render``): OpenGL through pybullet's EGL plugin, headless.

Its depth must be metric and aligned with its colour and with ``CameraSpec`` (the table's pixels
back-project onto the rig's table; its object masks are TinyRenderer's), and its appearance must
not be TinyRenderer's."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lapp_data.cli import UserInputError
from lapp_data.point_map import point_map
from lapp_data.scene import DEFAULT_LIGHTING
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.episodes import stored_depth
from lapp_sim.proxy_render import EglWorld, ProxyRenderConfig, proxy_lighting, render_proxy
from lapp_sim.render import render
from lapp_sim.rig import CameraPerturbationConfig, load_rig, perturb_pose
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World

DEFAULT_RIG = Path(__file__).resolve().parents[1] / "configs" / "rigs" / "xarm7_d435_table.yaml"


@pytest.fixture(scope="module")
def rig_scene():
    rig = load_rig(DEFAULT_RIG)
    sampler = SceneSampler(SamplerConfig(min_objects=3, max_objects=5, split_name="twin", source="twin",
                                         category_split="real_twin"), rig=rig)
    spec = sampler.sample(3)
    camera = spec.camera.__class__(**{**spec.camera.__dict__, "pose": perturb_pose(
        spec.camera.pose, np.random.default_rng(7), CameraPerturbationConfig(0.006, 1.5))})
    with World(spec) as world:
        tiny = render(world, camera)
    with EglWorld(spec) as world:
        proxy = render_proxy(world, camera)
        table_body = world.table
        relit = render_proxy(world, camera, proxy_lighting(np.random.default_rng(1), ProxyRenderConfig()))
    return rig, spec, camera, tiny, proxy, relit, table_body


def test_proxy_depth_is_metric_on_the_rig_table(rig_scene):
    """Back-projected through the (perturbed) camera, the table's pixels lie at the rig's table height."""
    rig, _, camera, _, proxy, _, table_body = rig_scene
    depth_mm = stored_depth(proxy.depth, camera.far, DepthNoiseConfig.none(), np.random.default_rng(0))
    points, valid = point_map(depth_mm, camera)
    table = rig.table
    inside = (valid & (proxy.segmentation == table_body)
              & (np.abs(points[..., 0] - table.centre[0]) < table.size[0] / 2 - 0.03)
              & (np.abs(points[..., 1] - table.centre[1]) < table.size[1] / 2 - 0.03))
    assert inside.sum() > 0.2 * inside.size
    error = np.abs(points[inside][:, 2] - table.height)
    assert np.median(error) < 0.001 and np.percentile(error, 99) < 0.003


def test_proxy_pixels_are_where_tinyrenderer_puts_them_but_look_different(rig_scene):
    """Same geometry (masks agree, depth agrees off the edges), another appearance model."""
    _, _, _, tiny, proxy, _, _ = rig_scene
    assert proxy.rgb.shape == tiny.rgb.shape == (240, 320, 3) and proxy.depth.dtype == np.float32
    assert proxy.object_ids == tiny.object_ids and all(n > 0 for n in proxy.object_pixel_counts())
    assert np.mean(proxy.segmentation == tiny.segmentation) > 0.995
    # shifting the proxy's mask by one pixel makes it agree less: the alignment is to the pixel
    for shift in ((0, 1), (1, 0)):
        assert np.mean(np.roll(proxy.segmentation, shift, (0, 1)) == tiny.segmentation) < 0.995
    same = proxy.segmentation == tiny.segmentation
    assert np.median(np.abs(proxy.depth - tiny.depth)[same]) < 0.001
    assert np.abs(proxy.rgb.astype(float) - tiny.rgb.astype(float)).mean() > 10.0


def test_the_proxy_light_changes_shading_from_outside_the_training_range(rig_scene):
    _, _, _, _, proxy, relit, _ = rig_scene
    assert np.mean(proxy.segmentation == relit.segmentation) > 0.999
    assert np.abs(proxy.rgb.astype(float) - relit.rgb.astype(float)).mean() > 2.0
    config = ProxyRenderConfig()
    rng = np.random.default_rng(0)
    for _ in range(50):
        light = proxy_lighting(rng, config)
        assert math.isclose(float(np.linalg.norm(light.direction)), 1.0, rel_tol=1e-9)
        elevation = math.degrees(math.asin(light.direction[2]))
        assert config.light_elevation_deg[0] - 1e-9 <= elevation <= config.light_elevation_deg[1] + 1e-9 < 35.0
        assert light.ambient == DEFAULT_LIGHTING.ambient


def test_render_proxy_refuses_a_world_without_the_plugin_and_a_bad_config(rig_scene):
    _, spec, *_ = rig_scene
    with World(spec) as world, pytest.raises(TypeError, match="needs an EglWorld"):
        render_proxy(world)
    with pytest.raises(UserInputError, match=r"light_elevation_deg: need 0 < low <= high <= 90, got \[40.0, 20.0\]"):
        ProxyRenderConfig(light_elevation_deg=(40.0, 20.0))
