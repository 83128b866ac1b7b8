"""``solve_ik_batch`` (every seed of a position goal in one forward-kinematics call per iteration) gives what
``solve_ik`` gives seed by seed: the same configurations and the same converged flags, unreachable targets
included."""

from __future__ import annotations

import numpy as np
import pytest

from lapp_sim.xarm7 import HOME
from planning.ik import DOWN, ik_seeds, solve_ik, solve_ik_batch, solve_ik_from_seeds
from planning.robot import RobotModel

TARGETS = ([0.45, 0.1, 0.08], [0.3, -0.25, 0.2], [0.6, 0.05, 0.04], [1.5, 0.0, 0.1])
"""Three within reach, one 1.5 m out (none converges)."""


@pytest.mark.parametrize("target", TARGETS)
def test_the_batch_is_solve_ik_seed_by_seed(target):
    robot = RobotModel.in_base_frame()
    seeds = ik_seeds(robot, [HOME], 8, seed=3)
    axis = np.array([0.2, 0.0, -1.0]) / np.linalg.norm([0.2, 0.0, -1.0])
    q, ok = solve_ik_batch(robot, np.asarray(target), seeds, axis)
    one_by_one = [solve_ik(robot, np.asarray(target), s, axis) for s in seeds]
    np.testing.assert_allclose(q[ok], np.array([qs for qs, oks in one_by_one if oks]).reshape(-1, 7), atol=1e-9)
    assert ok.tolist() == [oks for _, oks in one_by_one]
    if target[0] > 1.0:
        assert not ok.any() and len(solve_ik_from_seeds(robot, np.asarray(target), seeds, DOWN)) == 0
    else:
        assert ok.any()
        tips = robot.tool_tip(q[ok])
        assert np.linalg.norm(tips - np.asarray(target), axis=1).max() < 1e-3
