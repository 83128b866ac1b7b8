"""The D435-like depth noise model and the depth-buffer conversion (lapp_sim.depth_noise)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pybullet as pb
import pytest

from lapp_data.scene import CameraSpec
from lapp_data.specs import SpecError, from_dict, to_dict
from lapp_sim.depth_noise import DepthNoiseConfig, apply_depth_noise
from lapp_sim.render import depth_buffer_to_metres
from tests.support.scenes import make_scene

SHAPE = (224, 224)
NOISE_ONLY = dataclasses.replace(DepthNoiseConfig(), edge_dropout=0.0, patch_count=(0, 0))
"""The defaults' Gaussian noise and limits, no dropout."""


def _flat(z: float, shape=SHAPE) -> np.ndarray:
    return np.full(shape, z, dtype=np.float32)


def _step(near: float = 1.0, far: float = 1.3, shape=SHAPE) -> np.ndarray:
    """Left half at ``near``, right half at ``far``: one vertical depth edge in the middle."""
    depth = _flat(far, shape)
    depth[:, : shape[1] // 2] = near
    return depth


def _noise(depth, config, seed: int = 0) -> np.ndarray:
    return apply_depth_noise(depth, config, np.random.default_rng(seed))


# -- the Gaussian noise ------------------------------------------------------------------------
@pytest.mark.parametrize("z", [0.6, 1.8])
def test_noise_std_follows_the_model_and_is_unbiased(z):
    out = _noise(_flat(z), NOISE_ONLY)
    assert out.dtype == np.uint16 and out.shape == SHAPE
    assert np.all(out > 0)
    error = out.astype(np.float64) / 1000.0 - z
    sigma = NOISE_ONLY.sigma(z)
    assert error.std() == pytest.approx(sigma, rel=0.2)
    assert abs(error.mean()) < 4 * sigma / np.sqrt(error.size) + 1e-4


def test_default_sigma_is_d435_like():
    config = DepthNoiseConfig()
    assert 0.0005 < config.sigma(0.5) < 0.002
    assert 0.003 < config.sigma(1.0) < 0.006
    assert 0.01 < config.sigma(2.0) < 0.04  # datasheet: under 2 % at 2 m


def test_output_is_whole_millimetres():
    depth = np.random.default_rng(3).uniform(0.4, 2.5, SHAPE).astype(np.float32)
    out = _noise(depth, DepthNoiseConfig.none())
    assert np.abs(out - depth.astype(np.float64) * 1000.0).max() <= 0.5 + 1e-3
    noisy = _noise(_flat(1.0), NOISE_ONLY)
    assert len(np.unique(noisy)) > 5  # the noise spreads over many millimetre levels


# -- limits ------------------------------------------------------------------------------------
def test_beyond_the_far_and_before_the_near_limit_is_no_reading():
    config = DepthNoiseConfig()
    depth = _flat(1.0)
    depth[:10] = config.far_limit + 0.5
    depth[10:20] = config.near_limit - 0.05
    depth[20:30] = np.inf
    depth[30:40] = np.nan
    depth[40:50] = 0.0
    depth[50:60] = -1.0
    out = _noise(depth, NOISE_ONLY)
    assert np.all(out[:60] == 0)
    assert np.all(out[60:] > 0)


def test_the_none_preset_is_exact_to_the_millimetre():
    depth = np.random.default_rng(5).uniform(0.01, 20.0, SHAPE)
    out = _noise(depth, DepthNoiseConfig.preset("none"))
    assert np.all(out > 0)
    assert np.abs(out / 1000.0 - depth).max() <= 0.0005 + 2e-6  # + float32 rounding at 20 m
    assert _noise(_flat(70.0), DepthNoiseConfig.none()).max() == 0  # past the 16UC1 range


# -- dropout -----------------------------------------------------------------------------------
def test_edge_dropout_hits_a_step_edge_and_not_a_flat_plane():
    config = dataclasses.replace(DepthNoiseConfig(), patch_count=(0, 0), edge_dropout=0.5)
    out = _noise(_step(), config)
    middle = SHAPE[1] // 2
    at_edge = out[:, middle - 1:middle + 1]  # radius 1: the two columns beside the jump
    assert 0.3 < np.mean(at_edge == 0) < 0.7
    assert np.all(out[:, : middle - 1] > 0) and np.all(out[:, middle + 1:] > 0)

    always = dataclasses.replace(config, edge_dropout=1.0, edge_radius=3)
    out = _noise(_step(), always)
    assert np.all(out[:, middle - 3:middle + 3] == 0)
    assert np.all(out[:, : middle - 3] > 0) and np.all(out[:, middle + 3:] > 0)

    tilted = np.linspace(1.0, 2.0, SHAPE[0], dtype=np.float32)[:, None] * np.ones(SHAPE, np.float32)
    for flat in (_flat(1.5), tilted):
        assert np.all(_noise(flat, always) > 0)


def test_small_steps_are_not_edges():
    config = dataclasses.replace(DepthNoiseConfig(), patch_count=(0, 0), edge_dropout=1.0)
    assert np.all(_noise(_step(1.0, 1.0 + 0.8 * config.edge_threshold), config) > 0)


def test_patches_drop_the_configured_fraction():
    side = 0.1
    one = dataclasses.replace(NOISE_ONLY, patch_count=(1, 1), patch_size=(side, side))
    for seed in range(5):
        dropped = np.count_nonzero(_noise(_flat(1.0), one, seed) == 0)
        assert dropped == round(side * min(SHAPE)) ** 2

    config = dataclasses.replace(NOISE_ONLY, patch_count=(1, 4), patch_size=(0.05, 0.15))
    low = round(0.05 * min(SHAPE)) ** 2 / np.prod(SHAPE)
    high = 4 * round(0.15 * min(SHAPE)) ** 2 / np.prod(SHAPE)
    fractions = [np.mean(_noise(_flat(1.0), config, seed) == 0) for seed in range(40)]
    assert all(low <= f <= high for f in fractions)
    assert len(set(fractions)) > 10

    wide = (120, 400)
    for seed in range(10):  # patches stay inside a non-square image
        out = _noise(_flat(1.0, wide), dataclasses.replace(config, patch_size=(1.0, 1.0)), seed)
        assert np.count_nonzero(out == 0) >= min(wide) ** 2


def test_default_frames_keep_most_pixels():
    rows = np.linspace(0.8, 2.2, SHAPE[0], dtype=np.float32)[:, None]
    depth = np.broadcast_to(rows, SHAPE).copy()
    depth[80:140, 60:120] -= 0.3  # an object in front of the table
    valid = [np.mean(_noise(depth, DepthNoiseConfig(), seed) > 0) for seed in range(20)]
    assert 0.85 < min(valid) and max(valid) < 1.0


# -- determinism -------------------------------------------------------------------------------
def test_same_seed_same_bytes_other_seed_other_bytes():
    depth = _step()
    config = dataclasses.replace(DepthNoiseConfig(), patch_count=(2, 3))
    first = _noise(depth, config, seed=7)
    assert first.tobytes() == _noise(depth, config, seed=7).tobytes()
    assert first.tobytes() != _noise(depth, config, seed=8).tobytes()


def test_input_is_not_modified_and_must_be_2d():
    depth = _step()
    before = depth.copy()
    _noise(depth, DepthNoiseConfig())
    np.testing.assert_array_equal(depth, before)
    with pytest.raises(ValueError, match="depth_m"):
        _noise(np.ones((4, 4, 1)), DepthNoiseConfig())


# -- the config ----------------------------------------------------------------------------------
@pytest.mark.parametrize("changes, field", [
    ({"sigma_quadratic": -0.1}, "sigma_quadratic"),
    ({"sigma_constant": float("nan")}, "sigma_constant"),
    ({"near_limit": -0.1}, "near_limit"),
    ({"near_limit": 2.0, "far_limit": 1.0}, "far_limit"),
    ({"far_limit": 70.0}, "far_limit"),
    ({"edge_threshold": 0.0}, "edge_threshold"),
    ({"edge_radius": 0}, "edge_radius"),
    ({"edge_radius": 1.5}, "edge_radius"),
    ({"edge_dropout": 1.5}, "edge_dropout"),
    ({"patch_count": (3, 1)}, "patch_count"),
    ({"patch_count": (-1, 1)}, "patch_count"),
    ({"patch_count": (1,)}, "patch_count"),
    ({"patch_size": (0.0, 0.1)}, "patch_size"),
    ({"patch_size": (0.2, 0.1)}, "patch_size"),
    ({"patch_size": (0.1, 1.5)}, "patch_size"),
])
def test_invalid_config_names_the_field(changes, field):
    with pytest.raises(SpecError, match=f"^{field}: "):
        DepthNoiseConfig(**changes)


def test_config_round_trips_through_strict_json():
    for config in (DepthNoiseConfig(), DepthNoiseConfig.none(),
                   DepthNoiseConfig(sigma_quadratic=0.002, edge_radius=2, patch_count=(1, 5), patch_size=(0.01, 0.2))):
        text = json.dumps(to_dict(config), allow_nan=False)
        assert from_dict(DepthNoiseConfig, json.loads(text), "depth_noise") == config


def test_strict_reader_rejects_bad_fields_with_their_path():
    data = to_dict(DepthNoiseConfig())
    with pytest.raises(SpecError, match=r"^depth_noise\.edge_dropout: must be in \[0, 1\]"):
        from_dict(DepthNoiseConfig, {**data, "edge_dropout": 2.0}, "depth_noise")
    with pytest.raises(SpecError, match="unknown field"):
        from_dict(DepthNoiseConfig, {**data, "sigma": 0.1}, "depth_noise")
    with pytest.raises(SpecError, match=r"depth_noise\.patch_count\[0\]: expected an integer"):
        from_dict(DepthNoiseConfig, {**data, "patch_count": [0.5, 2]}, "depth_noise")


def test_presets():
    assert DepthNoiseConfig.preset("d435") == DepthNoiseConfig()
    assert DepthNoiseConfig.preset("none") == DepthNoiseConfig.none()
    with pytest.raises(SpecError, match="'perfect' is not one of 'd435', 'none'"):
        DepthNoiseConfig.preset("perfect")


# -- the depth buffer ----------------------------------------------------------------------------
def test_depth_buffer_ends_map_to_near_and_far():
    np.testing.assert_allclose(depth_buffer_to_metres(np.array([0.0, 1.0]), 0.05, 5.0), [0.05, 5.0])
    with pytest.raises(ValueError, match="near/far"):
        depth_buffer_to_metres(np.zeros(2), 1.0, 0.5)


@pytest.mark.parametrize("camera", ["oblique", "straight_down"])
def test_depth_buffer_gives_the_table_tops_z_depth(camera):
    """A rendered table top (the plane z = 0) comes back at its ray-plane z-depth, per pixel."""
    from lapp_sim.render import camera_matrices
    from lapp_sim.world import World

    spec = make_scene()
    cam = spec.camera if camera == "oblique" else CameraSpec.look_at(
        (0.7, 0.3, 1.2), (0.7, 0.3, 0.0), 30.0, 160, 120, world_up=(1.0, 0.0, 0.0))
    with World(spec) as world:
        view, proj = camera_matrices(cam, renderer=pb.ER_TINY_RENDERER)
        w, h, _, buffer, seg = pb.getCameraImage(cam.width, cam.height, viewMatrix=view, projectionMatrix=proj,
                                                 renderer=pb.ER_TINY_RENDERER, physicsClientId=world.client)
        on_table = np.asarray(seg).reshape(h, w) == world.table
    z = depth_buffer_to_metres(np.asarray(buffer).reshape(h, w), cam.near, cam.far)

    rows, cols = np.mgrid[0:h, 0:w]
    rays = np.stack([(cols + 0.5 - cam.cx) / cam.fx, (rows + 0.5 - cam.cy) / cam.fy, np.ones((h, w))], axis=-1)
    cam_to_world = cam.pose.matrix()
    expected = -cam_to_world[2, 3] / (rays @ cam_to_world[2, :3])  # the ray's z at which it meets z = 0
    assert on_table.mean() > 0.5
    assert np.abs(z - expected)[on_table].max() < 0.001
    if camera == "straight_down":
        np.testing.assert_allclose(z, 1.2, atol=0.001)
