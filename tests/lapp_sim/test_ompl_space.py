"""lapp_sim.ompl_space: the OMPL pieces data generation and planning share."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from lapp_sim.ompl_space import (
    OMPL_SEED_RANGE,
    OmplJointSpace,
    motion_states,
    ompl_seed,
    plan_path,
    seed_ompl,
)
from lapp_sim.xarm7 import N_JOINTS, PLAN_LOWER, PLAN_UPPER

START = np.zeros(N_JOINTS)
GOAL = np.array([1.0, 0.5, -0.5, 1.0, 0.3, 0.8, -1.0])


def _all_valid(q: np.ndarray) -> np.ndarray:
    return np.ones(len(q), dtype=bool)


def _wall(q: np.ndarray) -> np.ndarray:
    """Joint 1 may not cross 0.5 rad while joint 2 lies below 1 rad: the straight motion is blocked."""
    return ~((np.abs(q[:, 0] - 0.5) < 0.1) & (q[:, 1] < 1.0))


def _plan(space: OmplJointSpace, seed: int, planner: str = "rrtconnect", **kw):
    kw.setdefault("stop", lambda iteration, _: iteration > 2000)
    return plan_path(space, START, GOAL, planner=planner, seed=seed, planner_range=0.5, goal_bias=0.2,
                     simplify=True, **kw)


def test_ompl_seed_is_never_zero_and_seed_ompl_refuses_what_ompl_would_ignore():
    assert [ompl_seed(s) for s in (0, 1, -1, OMPL_SEED_RANGE)] == [1, 2, OMPL_SEED_RANGE, 1]
    assert all(1 <= ompl_seed(s) <= OMPL_SEED_RANGE for s in range(-5, 5))
    for bad in (0, -3, OMPL_SEED_RANGE + 1):
        with pytest.raises(ValueError, match="OMPL seed"):
            seed_ompl(bad)
    seed_ompl(1)
    seed_ompl(OMPL_SEED_RANGE)


def test_motion_states_step_at_most_the_resolution_and_end_at_b():
    a, b = np.zeros(N_JOINTS), np.full(N_JOINTS, 0.1)
    states = motion_states(a, b, 0.03)
    assert np.array_equal(states[-1], b) and not (states == a).all(axis=1).any()
    steps = np.linalg.norm(np.diff(np.vstack([a, states]), axis=0), axis=1)
    assert steps.max() <= 0.03 + 1e-12 and len(states) == int(np.ceil(np.linalg.norm(b - a) / 0.03))
    assert np.array_equal(motion_states(a, a, 0.03), a[None])  # a zero-length motion is still checked once


def test_each_motion_is_one_batch_and_counted():
    batches = []

    def motion_valid(q):
        batches.append(len(q))
        return _wall(q)

    space = OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, _wall, motion_valid=motion_valid)
    assert _plan(space, 5).exact
    assert space.motion_checks == len(batches) > 1 and max(batches) > 1  # a motion is many states, in one call


@pytest.mark.parametrize("planner", ["rrtconnect", "rrtstar"])
def test_the_same_seed_plans_the_same_path_whatever_ran_before(planner):
    space = OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, _wall)
    first = _plan(space, 7, planner)
    assert np.allclose(first.waypoints[0], START) and _wall(first.waypoints).all() and first.iterations >= 1
    if planner == "rrtconnect":  # RRT* gets close within the budget (an approximate path), not there
        assert first.exact and np.allclose(first.waypoints[-1], GOAL)
    _plan(space, 8, planner)
    _plan(OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, _wall), 9, planner)
    again = _plan(space, 7, planner)
    assert np.array_equal(again.waypoints, first.waypoints) and again.iterations == first.iterations


def test_the_stop_rule_is_asked_once_per_iteration_and_ends_the_plan():
    space = OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, _wall)
    asked = []

    def stop(iteration, planner):
        asked.append(iteration)
        return iteration > 3

    found = _plan(space, 7, "rrtstar", stop=stop)
    assert asked == [1, 2, 3, 4] and found.iterations == 4
    assert not found.exact  # four iterations do not get around the wall


def test_plan_path_needs_exactly_one_way_to_stop():
    space = OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, _all_valid)
    with pytest.raises(ValueError, match="exactly one"):
        _plan(space, 1, stop=None)
    with pytest.raises(ValueError, match="exactly one"):
        _plan(space, 1, time_limit=1.0)
    with pytest.raises(ValueError, match="planner"):
        _plan(space, 1, planner="prm")


def test_a_joint_space_and_its_owner_are_freed():
    """OMPL holds the callbacks from C++; they must not keep the space (and its owner) alive."""

    class Owner:
        def __init__(self):
            self.space = OmplJointSpace(PLAN_LOWER, PLAN_UPPER, 0.05, self.valid)

        def valid(self, q):
            return _all_valid(q)

    owner = Owner()
    _plan(owner.space, 3)
    gone = weakref.ref(owner), weakref.ref(owner.space)
    del owner
    gc.collect()
    assert gone[0]() is None and gone[1]() is None
