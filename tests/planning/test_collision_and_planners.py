"""planning: the collision-function protocol, gradients, LAPP-TrajOpt's DPP subproblem, OMPL."""

from __future__ import annotations

import numpy as np
import pytest

from lapp_data.scene import ObjectSpec, Pose
from planning.collision import (
    CollisionFunction,
    GroundTruthCollision,
    GroundTruthConfig,
    LacoCollision,
    allowed_for_prompt,
)
from planning.judge import judge
from planning.ompl_planner import OmplPlanner, OmplPlannerConfig
from planning.path import densify, straight_line
from planning.problems import ProblemGenerator
from planning.robot import RobotModel
from planning.trajopt import ConvexSubproblem, TrajOpt, TrajOptConfig, state_layout
from tests.support.scenes import make_scene


def _scene():
    """Two red mugs and a can: "mug" allows both mugs, "white mug" allows none."""
    objects = (ObjectSpec(category="mug", instance=3, colour="red", rgb=(0.8, 0.1, 0.1), pose=Pose((0.45, 0.15, 0.0))),
               ObjectSpec(category="mug", instance=4, colour="red", rgb=(0.8, 0.1, 0.1), pose=Pose((0.45, -0.2, 0.0))),
               ObjectSpec(category="can", instance=5, colour="blue", rgb=(0.1, 0.1, 0.8), pose=Pose((0.35, 0.0, 0.0))))
    return make_scene(objects)


@pytest.fixture(scope="module")
def reach_problem():
    return ProblemGenerator("reach_nolang", seed=0).problem(0)


def _near_states(problem, n=6):
    """States on the blocked straight path, some penetrating the blocking object."""
    dense = densify(np.stack([problem.start, problem.goal]), 0.05)
    return dense[np.linspace(0, len(dense) - 1, n).round().astype(int)]


def test_allowed_objects_follow_the_label_rules():
    spec = _scene()
    assert allowed_for_prompt(spec, "mug") == (0, 1)
    assert allowed_for_prompt(spec, "red mug, can") == (0, 1, 2)
    assert allowed_for_prompt(spec, "white mug") == ()
    assert allowed_for_prompt(spec, "") == ()
    with GroundTruthCollision(spec, "mug") as gt:
        assert gt.forbidden == (2,) and gt.body_names[-1] == "table"


def test_ground_truth_protocol_shapes_and_flags(reach_problem):
    p = reach_problem
    q = _near_states(p)
    with GroundTruthCollision(p.scene, p.prompt) as gt:
        assert isinstance(gt, CollisionFunction)
        prob = gt.prob(q)
        pg, grad = gt.prob_and_grad(q)
        flags = gt.collides(q)
        cv = gt.constraints(q)
        labels = gt.world.query(q)
    assert prob.shape == pg.shape == flags.shape == (len(q),) and grad.shape == (len(q), 7)
    assert cv.value.shape == (len(q), gt.n_constraints) and cv.grad.shape == (len(q), gt.n_constraints, 7)
    np.testing.assert_allclose(prob, pg, atol=1e-9)
    truth = labels.object_collision.any(axis=1) | labels.table_collision  # nothing is allowed: y_l = y
    assert truth.any() and (~truth).any()
    np.testing.assert_array_equal(flags, truth)
    np.testing.assert_array_equal(prob > 0.5, truth)
    # constraint rows: d_safe - distance of the closest pairs, sorted ascending by distance
    np.testing.assert_allclose(cv.value[:, 0], GroundTruthConfig().d_safe - np.minimum(
        labels.object_distance.min(axis=1), labels.table_distance), atol=2e-4)


@pytest.mark.parametrize("rows", ["bodies", "links"])
def test_ground_truth_gradient_matches_finite_differences(reach_problem, rows):
    p = reach_problem
    q = _near_states(p)
    h = 1e-5
    with GroundTruthCollision(p.scene, p.prompt, GroundTruthConfig(rows=rows)) as gt:
        cv = gt.constraints(q)
        active = cv.value > GroundTruthConfig().d_safe - gt.config.check_distance + 1e-6
        assert active.any()
        fd = np.stack([(gt.constraints(q + h * e).value - gt.constraints(q - h * e).value) / (2 * h)
                       for e in np.eye(7)], axis=-1)
    err = np.abs(fd - cv.grad)[active]
    # a closest feature can switch inside +-h on a few rows; the rest must agree tightly
    assert np.median(err) < 1e-4
    assert np.mean(err.max(axis=-1) < 2e-3) > 0.9


def test_ground_truth_pair_rows_and_prob_gradient(reach_problem):
    p = reach_problem
    q = _near_states(p)
    with GroundTruthCollision(p.scene, p.prompt) as gt:
        cv = gt.constraints(q)
        assert np.all(np.diff(cv.value, axis=1) <= 1e-12), "pair rows come closest first"
        prob, grad = gt.prob_and_grad(q)
        h = 1e-6
        fd = np.stack([(gt.prob(q + h * e) - gt.prob(q - h * e)) / (2 * h) for e in np.eye(7)], axis=-1)
        with GroundTruthCollision(p.scene, p.prompt, GroundTruthConfig(rows="bodies")) as by_body:
            body = by_body.constraints(q)
    np.testing.assert_allclose(cv.value[:, 0], body.value.max(axis=1), atol=1e-9)
    informative = (prob > 1e-3) & (prob < 1 - 1e-3)
    assert informative.any()
    np.testing.assert_allclose(grad[informative], fd[informative], rtol=1e-2, atol=1e-2)


def test_laco_collision_protocol_and_gradient(random_rgb_laco_export, reach_problem):
    _, model = random_rgb_laco_export
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    laco = LacoCollision.from_model(model, image, "mug")
    assert isinstance(laco, CollisionFunction)
    q = _near_states(reach_problem, 5)
    prob, grad = laco.prob_and_grad(q)
    assert prob.shape == (5,) and grad.shape == (5, 7) and np.isfinite(grad).all()
    np.testing.assert_allclose(laco.prob(q), prob, atol=1e-6)
    np.testing.assert_array_equal(laco.collides(q), prob >= 0.5)
    cv = laco.constraints(q)
    assert cv.value.shape == (5, 1) and cv.grad.shape == (5, 1, 7)
    np.testing.assert_allclose(cv.value[:, 0], prob - 0.5, atol=1e-9)
    h = 1e-3  # float32 network: a coarse step
    fd = np.stack([(laco.prob(q + h * e) - laco.prob(q - h * e)) / (2 * h) for e in np.eye(7)], axis=-1)
    np.testing.assert_allclose(grad, fd, atol=max(1e-4, 0.05 * np.abs(fd).max()))
    logit = LacoCollision.from_model(model, image, "mug", constraint="logit").constraints(q)
    np.testing.assert_array_equal(logit.value[:, 0] > 0, cv.value[:, 0] > 0)
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        LacoCollision.from_model(model, image.astype(np.float32), "mug")


def test_state_layout_covers_free_waypoints_and_substeps():
    t, a = state_layout(10, 4)
    assert len(t) == 9 * 4 - 1
    assert not ((t == 0) & (a == 0)).any(), "the fixed start is not constrained"
    free = {int(i) for i, f in zip(t, a) if f == 0}
    assert free == set(range(1, 9))


def test_trajopt_solves_a_blocked_reach_and_reuses_its_dpp_problem(reach_problem):
    p = reach_problem
    robot = RobotModel(p.scene)
    with GroundTruthCollision(p.scene, p.prompt) as gt:
        assert not judge(p, straight_line(p.start, p.goal, 10), gt.world).success, "the direct path is blocked"
        planner = TrajOpt(gt, robot)
        sub = planner.subproblem
        problem_object, builds = sub.problem, ConvexSubproblem.builds
        solves0 = sub.n_solves
        result = planner.plan(p.start, p.goal, p.init)
        assert result.status == "converged" and result.solved
        verdict = judge(p, result.path, gt.world)
        assert verdict.success, verdict.reason
        assert sub.problem is problem_object and ConvexSubproblem.builds == builds
        assert sub.n_solves - solves0 == len(result.iterations) >= 2
        w0_first = sub.W0.value.copy()
        # a second plan of the same shape re-solves the same cvxpy Problem with new parameter values
        again = TrajOpt(gt, robot)
        assert again.subproblem is sub
        again.plan(p.goal, p.start)
        assert sub.problem is problem_object and ConvexSubproblem.builds == builds
        assert not np.allclose(sub.W0.value, w0_first)
        assert np.allclose(sub.start.value, p.goal)
    rows = result.iterations
    assert {"merit", "trust_size", "violation", "solve_time", "accepted", "ratio"} <= set(rows[0])
    assert rows[-1]["violation"] <= TrajOptConfig().ctol
    steps = np.abs(np.diff(result.path, axis=0))
    assert steps.max() <= TrajOptConfig().max_step + 1e-6
    np.testing.assert_allclose(result.path[[0, -1]], [p.start, p.goal], atol=1e-9)


def test_trajopt_config_defaults_are_the_papers():
    cfg = TrajOptConfig()
    assert (cfg.n_waypoints, cfg.max_step, cfg.mu0, cfg.s0, cfg.c, cfg.tau_plus, cfg.tau_minus, cfg.k) == \
        (10, 0.4, 2.0, 0.01, 0.75, 1.1, 0.5, 10.0)
    assert (cfg.ftol, cfg.xtol, cfg.ctol, cfg.solver) == (1e-4, 1e-4, 0.01, "ECOS")
    assert (cfg.penalty_iterations, cfg.convexify_iterations, cfg.trust_iterations, cfg.min_trust_box) == \
        (5, 5, 2, 1e-4)
    with pytest.raises(ValueError, match="n_waypoints"):
        TrajOptConfig(n_waypoints=2)


def test_sampling_planner_finds_a_path_around_the_blocking_object(reach_problem):
    p = reach_problem
    robot = RobotModel(p.scene)
    with GroundTruthCollision(p.scene, p.prompt, GroundTruthConfig(margin=0.01)) as gt:
        planner = OmplPlanner(gt, robot, OmplPlannerConfig(planner="rrtconnect", seed=3))
        result = planner.plan(p.start, p.goal)
        assert result.status == "exact" and planner.motion_checks > 0
        verdict = judge(p, result.path, gt.world)
        assert verdict.success, verdict.reason
        again = OmplPlanner(gt, robot, OmplPlannerConfig(planner="rrtconnect", seed=3)).plan(p.start, p.goal)
        np.testing.assert_allclose(again.path, result.path)  # seeded: deterministic
        trivial = planner.plan(p.start, p.start)
        assert trivial.solved
