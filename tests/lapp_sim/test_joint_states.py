"""Configuration sampling: the numpy collision model against pybullet, and the planner-path sampler."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lapp_sim.fast_collision import ArmCollisionModel, segment_distances
from lapp_sim.joint_states import ORIGIN_PATH, ORIGIN_UNIFORM, ConfigurationSamplerConfig, sample_configurations
from lapp_sim.kinematics import dh_transforms
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER, N_JOINTS, PLAN_LOWER, PLAN_UPPER, TOOL_LENGTH
from tests.support.scenes import make_scene, random_configs


@pytest.fixture(scope="module")
def scenes():
    sampler = SceneSampler(SamplerConfig())
    return [sampler.sample(seed) for seed in range(4)]


@pytest.fixture(scope="module")
def sampled(scenes):
    out = []
    for spec in scenes:
        with World(spec) as world:
            out.append(sample_configurations(spec, np.random.default_rng(spec.seed), world=world))
    return out


# -- the numpy collision model -------------------------------------------------------------


def test_segment_distances_match_brute_force():
    rng = np.random.default_rng(0)
    n = 300
    a0, a1, b0, b1 = rng.normal(size=(4, 3, n))
    a1[:, :40] = a0[:, :40]  # points
    b1[:, 30:80] = b0[:, 30:80]
    b1[:, 100:130] = b0[:, 100:130] + 1.5 * (a1[:, 100:130] - a0[:, 100:130])  # parallel
    exact = segment_distances(a0, a1, b0, b1)
    s = np.linspace(0.0, 1.0, 201)
    pa = a0.T[:, None] + (a1 - a0).T[:, None] * s[None, :, None]
    pb = b0.T[:, None] + (b1 - b0).T[:, None] * s[None, :, None]
    brute = np.linalg.norm(pa[:, :, None] - pb[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(exact <= brute + 1e-12)  # a true minimum is never above a sampled one
    assert np.all(brute - exact < 0.02)  # and within the grid's resolution of it


def test_model_kinematics_match_the_dh_table():
    q = random_configs(50, seed=3)
    frames = ArmCollisionModel().frames(q)
    assert np.allclose(frames[:, 0], np.eye(4))
    assert np.allclose(frames[:, 1:], dh_transforms(q), atol=1e-12)


def test_model_agrees_with_pybullet_and_errs_on_the_safe_side():
    spec = make_scene()
    model = ArmCollisionModel.from_spec(spec)
    q = random_configs(1500, seed=11)
    with World(spec) as world:
        labels = world.query(q, self_collision=True)
    self_hit = (model.self_distance(q) < model.margin).any(axis=1)
    table_hit = model.table_clearance(q) < model.margin
    assert 0.05 < labels.self_collision.mean() < 0.5 and 0.05 < labels.table_collision.mean() < 0.5
    assert (self_hit == labels.self_collision).mean() >= 0.98
    assert (table_hit == labels.table_collision).mean() >= 0.98
    # Disagreements are conservative: never "valid" where pybullet finds a collision.
    valid = model.valid(q, PLAN_LOWER, PLAN_UPPER)
    assert not (valid & (labels.self_collision | labels.table_collision)).any()


# -- sample_configurations -----------------------------------------------------------------


def test_shapes_limits_and_origins(sampled):
    cfg = ConfigurationSamplerConfig()
    for result in sampled:
        assert result.q.shape == (cfg.n_states, N_JOINTS) and result.q.dtype == np.float64
        assert np.all(result.q >= JOINT_LOWER) and np.all(result.q <= JOINT_UPPER)
        assert np.all(result.q >= PLAN_LOWER) and np.all(result.q <= PLAN_UPPER)
        assert set(result.origin) <= {ORIGIN_PATH, ORIGIN_UNIFORM}
        n_uniform = int(round(cfg.n_states * cfg.uniform_fraction))
        assert (result.origin == ORIGIN_PATH).sum() == cfg.n_states - n_uniform
        assert result.stats.plans_attempted >= 1 and 0 <= result.stats.plans_solved <= result.stats.plans_attempted
        assert len(np.unique(result.q, axis=0)) == len(result.q)


def test_all_states_are_valid_for_planning_per_world(scenes, sampled):
    for spec, result in zip(scenes, sampled):
        with World(spec) as world:
            labels = world.query(result.q, self_collision=True)
        assert not labels.self_collision.any()
        assert not labels.table_collision.any()


def test_same_seed_gives_identical_configurations(scenes, sampled):
    spec = scenes[1]
    again = sample_configurations(spec, np.random.default_rng(spec.seed))  # no World: geometry rebuilt
    assert np.array_equal(again.q, sampled[1].q)
    assert np.array_equal(again.origin, sampled[1].origin)
    # Independent of what ran before in the process (OMPL's seed generator is re-seeded per plan).
    sample_configurations(scenes[2], np.random.default_rng(123))
    third = sample_configurations(spec, np.random.default_rng(spec.seed))
    assert np.array_equal(third.q, sampled[1].q)
    other = sample_configurations(spec, np.random.default_rng(spec.seed + 1))
    assert not np.array_equal(other.q, sampled[1].q)


def test_rrtconnect_is_selectable_and_deterministic(scenes):
    cfg = ConfigurationSamplerConfig(planner="rrtconnect", n_states=20)
    a = sample_configurations(scenes[0], np.random.default_rng(5), cfg)
    b = sample_configurations(scenes[0], np.random.default_rng(5), cfg)
    assert a.q.shape == (20, N_JOINTS) and np.array_equal(a.q, b.q)


def _tool_tips(q: np.ndarray) -> np.ndarray:
    flange = ArmCollisionModel().frames(q)[:, N_JOINTS]
    return flange[:, :3, 3] + TOOL_LENGTH * flange[:, :3, 2]


def test_states_are_biased_towards_the_objects(scenes, sampled):
    for spec, result in zip(scenes, sampled):
        centres = np.array([o.pose.position for o in spec.objects])
        model = ArmCollisionModel.from_spec(spec)
        uniform = random_configs(2000, seed=spec.seed)
        uniform = uniform[model.valid(uniform, PLAN_LOWER, PLAN_UPPER)]

        def mean_distance(q):
            return np.linalg.norm(_tool_tips(q)[:, None] - centres[None], axis=-1).min(axis=1).mean()

        path = result.q[result.origin == ORIGIN_PATH]
        assert mean_distance(path) < 0.7 * mean_distance(uniform)


def test_both_collision_labels_are_present(scenes, sampled):
    hits = []
    for spec, result in zip(scenes, sampled):
        with World(spec) as world:
            hits.append(world.query(result.q).object_collision.any(axis=1))
    fraction = np.concatenate(hits).mean()
    assert 0.0 < fraction < 1.0
    assert 0.1 < fraction < 0.8  # the defaults aim at 25-60% over many scenes


def test_a_scene_without_objects_gets_uniform_states():
    result = sample_configurations(make_scene(), np.random.default_rng(0), ConfigurationSamplerConfig(n_states=12))
    assert result.q.shape == (12, N_JOINTS)
    assert (result.origin == ORIGIN_UNIFORM).all() and result.stats.plans_attempted == 0


def test_config_validation():
    with pytest.raises(ValueError, match="planner"):
        ConfigurationSamplerConfig(planner="prm")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="uniform_fraction"):
        ConfigurationSamplerConfig(uniform_fraction=1.5)
    with pytest.raises(ValueError, match="goal_radius"):
        ConfigurationSamplerConfig(goal_radius=0.0)
    cfg = ConfigurationSamplerConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_states = 3  # type: ignore[misc]
