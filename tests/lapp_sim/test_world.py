"""Scenes and ground truth: the sampler's guarantees, labels against FCL, gradients."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from lapp_data.scene import ObjectSpec, Pose
from lapp_data.specs import SpecError
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from lapp_sim.xarm7 import HOME
from tests.support.scenes import make_scene, random_configs


@pytest.fixture(scope="module")
def scenes():
    sampler = SceneSampler(SamplerConfig())
    return [sampler.sample(seed) for seed in range(8)]


def test_sampler_is_reproducible_from_its_seed(scenes):
    again = SceneSampler(SamplerConfig()).sample(3)
    assert again.to_json() == scenes[3].to_json()
    assert scenes[3].to_json() != scenes[4].to_json()


def test_sampled_scenes_obey_the_layout_rules(scenes):
    ws = SamplerConfig().workspace
    counts = set()
    for spec in scenes:
        counts.add(len(spec.objects))
        assert 2 <= len(spec.objects) <= 5
        with World(spec) as world:
            for obj in spec.objects:
                x, y, z = obj.pose.position
                assert ws.min_radius - 1e-9 <= math.hypot(x, y) <= ws.max_radius + 1e-9
                assert abs(math.degrees(math.atan2(y, x))) <= ws.max_bearing_deg + 1e-9
                assert z == pytest.approx(0.0)
            for i, a in enumerate(world.objects):
                for b in world.objects[i + 1:]:
                    assert not pb.getClosestPoints(a, b, 0.0, physicsClientId=world.client), "objects overlap"
            home = world.query(HOME)
            assert (home.object_distance[0] >= ws.min_gap).all(), "an object touches the arm at home"
            # Resting on the table: touching it within the 1 mm collision margin, not sunk into it.
            for body in world.objects:
                gap = min(pt[8] for pt in pb.getClosestPoints(body, world.table, 0.01, physicsClientId=world.client))
                assert -2e-3 < gap < 2e-3
    assert len(counts) >= 2


def _configs_near_objects(spec, n: int, seed: int) -> np.ndarray:
    """Random configurations whose flange lies within 15 cm of some object's centre."""
    from lapp_sim.kinematics import flange_pose

    centres = np.array([np.asarray(o.pose.position) + (0.0, 0.0, 0.06) for o in spec.objects])
    pool = random_configs(200 * n, seed=seed)
    flange = flange_pose(pool)[:, :3, 3]
    near = np.linalg.norm(flange[:, None, :] - centres[None], axis=-1).min(axis=1) < 0.15
    assert near.sum() >= n, "not enough near-object configurations in the pool"
    return pool[near][:n]


def test_labels_agree_with_fcl_on_random_configurations(scenes):
    from tests.support.fcl_reference import FclScene

    agree = total = positives = 0
    table_agree = config_agree = 0
    dist_err = []
    for k, spec in enumerate(scenes[:5]):
        # Half uniform, half with the tool near an object, so both classes are well present.
        q = np.vstack([random_configs(60, seed=100 + k), _configs_near_objects(spec, 60, seed=200 + k)])
        with World(spec) as world:
            labels = world.query(q)
        ref = FclScene(spec)
        for row in range(len(q)):
            flags, table_hit, dist = ref.labels(q[row])
            agree += int((flags == labels.object_collision[row]).sum())
            total += len(flags)
            positives += int(flags.sum())
            table_agree += int(table_hit == labels.table_collision[row])
            config_agree += int((flags == labels.object_collision[row]).all() and table_hit == labels.table_collision[row])
            free = (dist > 0.005) & (dist < 0.2)
            dist_err.extend(np.abs(dist[free] - labels.object_distance[row][free]))
    n_configs = 5 * 120
    assert n_configs >= 500 and total >= 500
    assert positives >= 20 and total - positives >= 20, "need colliding and free cases"
    assert agree / total >= 0.99
    assert table_agree / n_configs >= 0.99
    assert config_agree / n_configs >= 0.99
    # pybullet keeps a 1 mm margin on boxes, cylinders and hulls: its distances run up to
    # 2 mm short of the exact ones, never long.
    assert np.percentile(dist_err, 99) < 2.5e-3


def test_distance_gradient_matches_finite_differences(scenes):
    spec = scenes[0]
    q = random_configs(40, seed=7)
    eps = 1e-5
    checked = 0
    with World(spec) as world:
        grads = world.distance_gradients(q)
        for row in range(len(q)):
            for col in range(len(spec.objects)):
                d = grads.distance[row, col]
                if not (0.01 < d < world.config.distance_cap - 0.01):
                    continue  # finite differences are only smooth away from contact and the cap
                fd = np.empty(7)
                for j in range(7):
                    hi, lo = q[row].copy(), q[row].copy()
                    hi[j] += eps
                    lo[j] -= eps
                    fd[j] = (world.distance_gradients(hi[None], [world.objects[col]]).distance[0, 0]
                             - world.distance_gradients(lo[None], [world.objects[col]]).distance[0, 0]) / (2 * eps)
                np.testing.assert_allclose(grads.gradient[row, col], fd, atol=2e-3)
                checked += 1
    assert checked >= 5


def test_query_shapes_and_home_restored(scenes):
    spec = scenes[1]
    with World(spec) as world:
        labels = world.query(random_configs(10), self_collision=True)
        state = [pb.getJointState(world.robot, j, physicsClientId=world.client)[0] for j in range(7)]
    n = len(spec.objects)
    assert labels.object_collision.shape == (10, n) and labels.object_distance.dtype == np.float32
    assert labels.table_collision.shape == (10,) and labels.self_collision.shape == (10,)
    np.testing.assert_allclose(state, HOME, atol=1e-9)


def test_unknown_category_is_a_clear_error():
    bad = make_scene((ObjectSpec(category="unicorn", instance=0, colour="red", rgb=(1, 0, 0),
                                 pose=Pose((0.4, 0.0, 0.0))),))
    with pytest.raises(SpecError, match=r"objects\[0\].*unicorn"):
        World(bad)


def test_wrong_robot_is_a_clear_error():
    from dataclasses import replace

    spec = make_scene()
    with pytest.raises(SpecError, match="robot.home"):
        World(replace(spec, robot=replace(spec.robot, home=(0.0,) * 6)))
    with pytest.raises(SpecError, match="robot.name"):
        World(replace(spec, robot=replace(spec.robot, name="ur5")))


def test_bad_configurations_raise_before_pybullet(scenes):
    with World(scenes[0]) as world:
        with pytest.raises(ValueError, match="joint2"):
            world.query(np.array([[0, np.inf, 0, 0, 0, 0, 0]]))
        with pytest.raises(ValueError, match="expected shape"):
            world.query(np.zeros((3, 8)))
