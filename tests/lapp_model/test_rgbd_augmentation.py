"""The RGB-D training augmentation keeps every label: checked against the simulator's ground truth
and the network's own kinematics, independently of the code that applies it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from lapp_data.scene import Pose
from lapp_model.rgbd.augmentation import PointAugmentation
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from tests.support.scenes import random_configs


def _wide_table(spec):
    """The scene on a table wide enough that no state of either pose reaches past its edge (the
    rendered table, 1.4 x 1.6 m, ends where a turned arm may still reach)."""
    return dataclasses.replace(spec, table=dataclasses.replace(spec.table, size=(3.0, 3.0, spec.table.size[2]),
                                                              pose=Pose((0.0, 0.0, 0.0))))


def _turned_scene(spec, yaw: float):
    """The scene with every object turned by ``yaw`` about the base z axis (the table stays)."""
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    objects = tuple(dataclasses.replace(o, pose=Pose.from_matrix(turn @ o.pose.matrix())) for o in spec.objects)
    return dataclasses.replace(spec, objects=objects)


def _states_near_objects(spec, n: int, seed: int) -> np.ndarray:
    from lapp_sim.kinematics import flange_pose

    pool = random_configs(100 * n, seed=seed)
    centres = np.array([np.asarray(o.pose.position) + (0.0, 0.0, 0.06) for o in spec.objects])
    near = np.linalg.norm(flange_pose(pool)[:, None, :3, 3] - centres[None], axis=-1).min(axis=1) < 0.15
    return pool[near][:n]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_turning_the_scene_and_the_first_joint_keeps_the_ground_truth(seed):
    """pybullet's labels of the turned scene at the turned states are the recorded scene's own."""
    spec = _wide_table(SceneSampler(SamplerConfig()).sample(seed))
    yaw = math.radians(40.0) * (1 if seed % 2 else -1)
    q = np.vstack([random_configs(40, seed=seed), _states_near_objects(spec, 40, seed=10 + seed)])
    turned_q = q.copy()
    turned_q[:, 0] += yaw
    with World(spec) as world:
        before = world.query(q)
    with World(_turned_scene(spec, yaw)) as world:
        after = world.query(turned_q)
    assert before.object_collision.any() and not before.object_collision.all(), "need both classes"
    np.testing.assert_array_equal(after.object_collision, before.object_collision)
    np.testing.assert_array_equal(after.table_collision, before.table_collision)
    near = before.object_distance < 0.2
    np.testing.assert_allclose(after.object_distance[near], before.object_distance[near], atol=2e-3)


def test_the_networks_link_points_turn_with_the_first_joint():
    from lapp_model.core.kinematics import LinkPoints
    from lapp_model.rgbd.network import XARM7_CHAIN

    links = LinkPoints(XARM7_CHAIN)
    q = torch.from_numpy(random_configs(6, seed=4)).float()
    torch.manual_seed(0)
    drawn = PointAugmentation(yaw_deg=90.0).draw(6)
    assert drawn.yaw.abs().max() <= math.radians(90.0) and drawn.yaw.std() > 0
    points = links(q).reshape(6, -1, 3)
    turned, _ = drawn.points(points, torch.zeros_like(points))
    moved = links(drawn.states(q[:, None], torch.arange(6))[:, 0]).reshape(6, -1, 3)
    torch.testing.assert_close(moved, turned, atol=1e-5, rtol=0)
    # the heights above the table, which the collision head reads, do not move
    torch.testing.assert_close(turned[..., 2], points[..., 2])


def test_relighting_scales_each_frame_and_keeps_its_hues():
    torch.manual_seed(1)
    drawn = PointAugmentation(brightness=0.3).draw(4)
    assert ((drawn.scale >= 0.7) & (drawn.scale <= 1.3)).all() and drawn.scale.std() > 0
    rgb = torch.tensor([[0.8, 0.1, 0.1], [0.1, 0.2, 0.6]]).expand(4, -1, -1)
    _, lit = drawn.points(torch.zeros(4, 2, 3), rgb)
    assert lit.min() >= 0 and lit.max() <= 1
    unclipped = (rgb * drawn.scale[:, None, None] <= 1).all(dim=-1)
    ratio = lit / rgb
    assert torch.allclose(ratio[unclipped], drawn.scale[:, None, None].expand(-1, 2, 3)[unclipped])
    assert torch.equal(lit.argmax(dim=-1), rgb.argmax(dim=-1)), "the dominant channel (the hue) stays"


def test_an_inactive_augmentation_draws_nothing_and_bad_ranges_are_refused():
    assert not PointAugmentation().active
    state = torch.random.get_rng_state()
    assert PointAugmentation(yaw_deg=30.0).active
    assert torch.equal(torch.random.get_rng_state(), state)
    with pytest.raises(ValueError, match="yaw_deg"):
        PointAugmentation(yaw_deg=-1.0)
    with pytest.raises(ValueError, match="brightness"):
        PointAugmentation(brightness=1.0)
