"""sim_render's depth and segmentation: from the colour image's own render call, in the episode's
conventions, through the seeded noise model, without moving any other draw of the scene seed."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from lapp_data.episode import SEGMENTATION_ROBOT, read_episode
from lapp_data.specs import to_dict
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.episodes import stored_depth
from lapp_sim.render import episode_segmentation, render
from lapp_sim.world import World
from pipelines import sim_render

SEED = 3


def _episode(out, *extra):
    assert sim_render.main(["--scenes", "1", "--seed", str(SEED), "--states-per-scene", "4", "--out", str(out),
                            *extra]) == 0
    (path,) = sorted(out.glob("*.mcap"))
    return path


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    """The same scene rendered with D435 noise (twice) and with perfect depth."""
    root = tmp_path_factory.mktemp("depth")
    return {"d435": _episode(root / "d435"), "again": _episode(root / "again", "--depth-noise", "d435"),
            "none": _episode(root / "none", "--depth-noise", "none")}


@pytest.fixture(scope="module")
def truth(episodes):
    """pybullet's own render of the episode's scene: exact depth, body-id mask, and the body ids."""
    scene = read_episode(episodes["d435"]).scene
    with World(scene) as world:
        rendering = render(world)
        return rendering, world.robot, world.table


def _frame(path):
    (image,) = read_episode(path).images
    return image


def test_episode_segmentation_maps_bodies_to_the_episode_convention():
    robot, table, floor, objects = 0, 1, 2, (3, 5, 4)
    seg = np.array([[-1, robot, table], [floor, 3, 4], [5, 5, robot]], dtype=np.int32)
    out = episode_segmentation(seg, objects, robot)
    assert out.dtype == np.uint16
    assert out.tolist() == [[0, SEGMENTATION_ROBOT, 0], [0, 1, 3], [2, 2, SEGMENTATION_ROBOT]]


def test_depth_and_segmentation_have_the_colour_image_size(episodes):
    from PIL import Image

    image = _frame(episodes["d435"])
    height, width = np.asarray(Image.open(io.BytesIO(image.data))).shape[:2]
    assert image.depth_mm.shape == image.segmentation.shape == (height, width)
    assert image.depth_mm.dtype == image.segmentation.dtype == np.uint16


def test_segmentation_is_pybullets_mask_in_scene_order(episodes, truth):
    rendering, robot, _ = truth
    segmentation = _frame(episodes["d435"]).segmentation
    for k, body in enumerate(rendering.object_ids):
        assert np.array_equal(segmentation == k + 1, rendering.segmentation == body), f"object {k}"
    robot_pixels = rendering.segmentation == robot
    assert robot_pixels.any(), "the arm should be in view of the default camera"
    assert np.array_equal(segmentation == SEGMENTATION_ROBOT, robot_pixels)
    objects_or_robot = np.isin(rendering.segmentation, [*rendering.object_ids, robot])
    assert not segmentation[~objects_or_robot].any()  # table, floor, nothing hit: 0


def test_perfect_depth_is_the_renderers_depth_to_the_millimetre(episodes, truth):
    rendering, _, _ = truth
    depth_mm = _frame(episodes["none"]).depth_mm.astype(np.float64)
    far = np.float32(read_episode(episodes["none"]).scene.camera.far)
    hit = rendering.depth < far
    assert hit.all() or (depth_mm[~hit] == 0).all()
    assert np.abs(depth_mm[hit] - rendering.depth[hit] * 1000.0).max() <= 1.0


def test_pixels_where_nothing_was_hit_are_no_reading_under_every_preset():
    far = 5.0
    depth = np.full((8, 8), 1.0, dtype=np.float32)
    depth[:, :3] = np.float32(far)  # what render() gives where nothing was hit
    for preset in ("none", "d435"):
        config = DepthNoiseConfig.preset(preset)
        config = DepthNoiseConfig(**{**to_dict(config), "patch_count": (0, 0), "edge_dropout": 0.0})
        out = stored_depth(depth, far, config, np.random.default_rng(0))
        assert (out[:, :3] == 0).all(), preset
        assert (out[:, 3:] > 0).all(), preset


def test_d435_depth_is_noisy_within_the_models_bounds_on_the_table(episodes, truth):
    rendering, _, table = truth
    config = DepthNoiseConfig()
    noisy = _frame(episodes["d435"]).depth_mm.astype(np.float64) / 1000.0
    on_table = (rendering.segmentation == table) & (rendering.depth <= config.far_limit - 0.1)
    assert on_table.sum() > 1000
    z = rendering.depth[on_table].astype(np.float64)
    read = noisy[on_table] > 0
    assert read.mean() > 0.8  # dropout takes edges and a few patches, not the table
    error = np.abs(noisy[on_table][read] - z[read])
    assert (error <= 5 * config.sigma(z[read]) + 0.0005).all()
    exact = _frame(episodes["none"]).depth_mm.astype(np.float64)[on_table][read] / 1000.0
    assert np.mean(noisy[on_table][read] != exact) > 0.3  # noise, not the exact depth


def test_same_seed_same_bytes(episodes):
    assert episodes["d435"].read_bytes() == episodes["again"].read_bytes()


def test_depth_noise_moves_no_other_draw(episodes):
    noisy, perfect = read_episode(episodes["d435"]), read_episode(episodes["none"])
    assert [i.data for i in noisy.images] == [i.data for i in perfect.images]
    assert not np.array_equal(noisy.images[0].depth_mm, perfect.images[0].depth_mm)
    assert np.array_equal(noisy.images[0].segmentation, perfect.images[0].segmentation)
    for name in ("joints", "object_collision", "object_distance", "table_collision", "table_distance"):
        assert np.array_equal(getattr(noisy, name), getattr(perfect, name), equal_nan=True), name


def test_frames_carry_the_configuration_the_arm_is_rendered_in(episodes):
    episode = read_episode(episodes["d435"])
    np.testing.assert_allclose(episode.images[0].capture_joints, episode.scene.robot.home, atol=1e-6)


def test_noise_parameters_are_in_the_producer_record_and_the_config_hash(episodes):
    noisy, perfect = read_episode(episodes["d435"]), read_episode(episodes["none"])
    assert json.loads(noisy.producer["depth_noise"]) == json.loads(json.dumps(to_dict(DepthNoiseConfig())))
    assert json.loads(perfect.producer["depth_noise"]) == json.loads(json.dumps(to_dict(DepthNoiseConfig.none())))
    assert noisy.producer["config_hash"] != perfect.producer["config_hash"]


def test_depth_noise_flag_overrides_the_config_default():
    def config(*argv):
        return sim_render.episode_config(sim_render.parse_args(["--scenes", "1", "--out", "x", *argv]))

    assert config().depth_noise == DepthNoiseConfig()
    assert config("--depth-noise", "none").depth_noise == DepthNoiseConfig.none()
    with pytest.raises(SystemExit):
        sim_render.parse_args(["--scenes", "1", "--out", "x", "--depth-noise", "kinect"])
