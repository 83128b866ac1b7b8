"""Link-pixel features: the projection is the renderer's camera, and the network stays exact."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.support.networks import (
    assert_grouped_equals_per_sample,
    forward_prob_and_grad,
    make_net,
    states,
    tokens,
    xarm7_chain,
)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LAPP_CACHE_DIR", str(tmp_path / "cache"))


def pixel_net(dtype=torch.float64, **overrides):
    from dataclasses import replace

    from lapp_model.rgb.link_pixels import LinkPixelConfig

    # the patch grid is the last grid * grid of the TI = 9 image tokens (here a 2 x 2 grid)
    cfg = {"state_features": "kinematic", "kinematics": replace(xarm7_chain(), subdivisions=2),
           "attention": "context_cached", "link_pixels": LinkPixelConfig(grid=2, features=8, hidden=16)}
    cfg.update(overrides)
    return make_net(dtype, **cfg)


def test_link_points_project_onto_the_rendered_arm():
    """Points along the arm, projected with LinkPixelConfig's camera, land on pixels the
    renderer drew as the robot (the camera of a jitter-free scene is the config's)."""
    import dataclasses

    from lapp_model.core.kinematics import LinkPoints
    from lapp_model.rgb.link_pixels import LinkPixelConfig, LinkPixelFeatures
    from lapp_sim.render import render
    from lapp_sim.scene_sampler import CameraConfig, SamplerConfig, SceneSampler
    from lapp_sim.world import World

    cfg = LinkPixelConfig()
    camera = CameraConfig(eye=cfg.eye, target=cfg.target, vertical_fov_deg=cfg.vertical_fov_deg,
                          eye_jitter=0.0, target_jitter=0.0, fov_jitter_deg=0.0)
    spec = SceneSampler(SamplerConfig(camera=camera, min_objects=1, max_objects=1)).sample(3)
    spec = dataclasses.replace(spec, objects=())
    pixels = LinkPixelFeatures(cfg, d_model=8).double()
    chain = dataclasses.replace(xarm7_chain(), subdivisions=3)
    rng = np.random.default_rng(0)
    hits = total = 0
    with World(spec) as world:
        for _ in range(6):
            q = rng.uniform(-1.2, 1.2, 7) * np.array([1.0, 0.6, 1.0, 0.6, 1.0, 0.6, 1.0])
            world.set_joints(q)
            seg = render(world).segmentation
            points = LinkPoints(chain)(torch.from_numpy(q)).reshape(-1, 3)
            cam = points @ pixels.rotation.T + pixels.translation
            uv = (pixels.focal * cam[:, :2] / cam[:, 2:]).numpy()  # normalised, [-1, 1] across the image
            h, w = seg.shape
            for u, v in uv:
                col, row = int((u + 1) / 2 * w), int((v + 1) / 2 * h)
                if 2 <= row < h - 2 and 2 <= col < w - 2:
                    total += 1
                    hits += bool((seg[row - 2:row + 3, col - 2:col + 3] == world.robot).any())
    assert total >= 60 and hits / total >= 0.95


def test_link_pixel_network_keeps_the_cached_predictor_exact():
    net = pixel_net()
    image, text, mask = tokens(5, torch.float64)
    q = states(8, torch.float64) * 0.5
    _, ref_p, ref_g = forward_prob_and_grad(net, image, text, mask, q)
    p, g = net.condition(image, text, mask).prob_and_grad(q)
    torch.testing.assert_close(p, ref_p, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(g, ref_g, atol=1e-10, rtol=1e-10)
    assert g.abs().max() > 0


def test_link_pixel_grouped_forward_equals_the_per_sample_forward():
    assert_grouped_equals_per_sample(pixel_net(), q_scale=0.5)


def test_points_read_the_patch_they_project_into():
    """A point seen at a patch centre reads exactly that patch's features; one outside the
    image reads zeros."""
    from lapp_model.rgb.link_pixels import LinkPixelConfig, LinkPixelFeatures

    grid = 4
    pixels = LinkPixelFeatures(LinkPixelConfig(grid=grid, features=3), d_model=8).double()
    fmap = torch.randn(1, 3, grid, grid, dtype=torch.float64)
    depth = 1.7
    cells = [(0, 0), (1, 3), (3, 2)]
    cam = [((2 * c + 1) / grid - 1) * depth / pixels.focal for _, c in cells], \
          [((2 * r + 1) / grid - 1) * depth / pixels.focal for r, _ in cells]
    cam = torch.tensor([[x, y, depth] for x, y in zip(*cam)] + [[10.0 * depth, 0.0, depth]], dtype=torch.float64)
    points = (cam - pixels.translation) @ pixels.rotation  # camera frame -> base frame
    inputs = pixels.point_inputs(fmap, points[None, None])[0, 0]
    for i, (r, c) in enumerate(cells):
        torch.testing.assert_close(inputs[i, :3], fmap[0, :, r, c])
    torch.testing.assert_close(inputs[3, :3], torch.zeros(3, dtype=torch.float64))
    torch.testing.assert_close(inputs[:, 3:6], points)
    torch.testing.assert_close(inputs[:, 6], torch.full((4,), depth - pixels.depth_ref, dtype=torch.float64))


def test_link_pixel_config_errors():
    from lapp_model.rgb.link_pixels import LinkPixelConfig

    with pytest.raises(ValueError, match="link_pixels needs"):
        make_net(link_pixels=LinkPixelConfig(grid=2))
    with pytest.raises(ValueError, match="link_pixels needs"):
        make_net(state_features="kinematic", kinematics=xarm7_chain(), attention="full",
                 link_pixels=LinkPixelConfig(grid=2))
    with pytest.raises(ValueError, match="eye"):
        LinkPixelConfig(eye=(1.0, 2.0))
    with pytest.raises(ValueError, match="patch grid"):
        pixel_net(link_pixels=LinkPixelConfig(grid=4)).condition(*tokens(5, torch.float64))


def test_link_pixel_config_survives_the_export_json():
    import json
    from dataclasses import asdict

    from lapp_data.specs import from_dict
    from lapp_model.rgb.network import LacoNetworkConfig

    cfg = pixel_net().cfg
    back = from_dict(LacoNetworkConfig, json.loads(json.dumps(asdict(cfg))), "config.json:network")
    assert back == cfg and back.link_pixels.eye == cfg.link_pixels.eye
