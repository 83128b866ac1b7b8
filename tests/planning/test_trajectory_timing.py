"""TOPP-RA's timing (``planning.trajectory``): within the scaled limits at every sample, and when its own
grid lets a sample overshoot, retimed on finer grids rather than refused."""

from __future__ import annotations

import numpy as np
import pytest

from planning import trajectory
from planning.robot import RobotModel

WAYPOINTS = np.array([[0.0, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0], [0.4, -0.1, 0.2, 0.9, 0.1, 1.0, 0.2],
                      [0.1, 0.2, -0.3, 1.2, -0.2, 0.7, 0.5], [0.6, 0.1, 0.1, 0.8, 0.3, 1.1, -0.1]])


def _time(speed_scale=0.5):
    robot = RobotModel.in_base_frame()
    return trajectory.time_parameterise(WAYPOINTS, robot.velocity_limit, robot.acceleration_limit, speed_scale,
                                        100.0)


def _within(timed) -> bool:
    return bool((np.abs(timed.qd) <= timed.velocity_limit).all() and (np.abs(timed.qdd) <= timed.acceleration_limit).all())


def test_a_timing_starts_and_ends_at_the_waypoints_within_the_limits():
    timed = _time()
    np.testing.assert_array_equal(timed.q[0], WAYPOINTS[0])
    np.testing.assert_array_equal(timed.q[-1], WAYPOINTS[-1])
    assert _within(timed) and timed.duration > 0


def test_an_overshooting_first_timing_is_retimed_on_a_finer_grid(monkeypatch):
    """A first margin over 1 makes TOPP-RA's own timing break the limits at the samples: the retry's grid is finer
    (RETIME_GRID points and up) and its margin smaller, and the result is within the limits."""
    import toppra.algorithm as algo

    grids = []
    real = algo.TOPPRA

    def spy(constraints, path, gridpoints=None, **kwargs):
        grids.append(None if gridpoints is None else len(gridpoints))
        return real(constraints, path, gridpoints=gridpoints, **kwargs)

    monkeypatch.setattr(algo, "TOPPRA", spy)
    monkeypatch.setattr(trajectory, "LIMIT_MARGIN", 1.04)
    timed = _time()
    assert grids[0] is None and len(grids) >= 2 and grids[1] == trajectory.RETIME_GRID + 1
    assert _within(timed)


def test_limits_no_grid_can_meet_are_a_timing_error(monkeypatch):
    monkeypatch.setattr(trajectory, "LIMIT_MARGIN", 1.5)
    with pytest.raises(trajectory.TimingError, match="exceeds the joint limits between its grid points"):
        _time()
