"""A timed trajectory through a planner's waypoints: TOPP-RA within the arm's velocity and acceleration limits.

A planner hands back joint-space waypoints (``PlanResult.path``); an arm runs positions, velocities and
accelerations at a fixed rate. ``time_parameterise`` puts a cubic spline through the waypoints (knots at
their cumulative joint-space distance, zero path velocity at both ends, so the arm starts and stops at
rest) and finds the fastest timing along it that keeps every joint within ``speed_scale`` times the
robot's velocity and acceleration limits (``planning.robot.JOINT_VELOCITY_LIMIT`` /
``JOINT_ACCELERATION_LIMIT``): TOPP-RA (Pham and Pham 2018, the ``toppra`` package), constant
acceleration between its grid points. Then it samples that timing at ``rate`` Hz; the last sample is
the goal at rest (the final interval is held there, so every interval is ``1 / rate``).

TOPP-RA enforces the limits at its grid points; between them a joint may exceed a limit by a
fraction of a per cent, so the limits handed to it are ``LIMIT_MARGIN`` tighter, and the samples are
checked against the full scaled limits (retimed tighter still if one exceeds them).

The spline is not the piecewise-linear path the planner checked: between waypoints it bulges a little
at the corners. ``spline_states`` gives the spline's states at a joint resolution, for the caller to
check with its collision function; ``planning.scene_plan`` refines the waypoints (densified along the
planned segments, so the spline hugs them) until those states pass.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

LIMIT_MARGIN = 0.98
"""The share of each scaled limit handed to TOPP-RA (its grid-point constraints hold only at the grid)."""
RETIME_TRIES = 4
"""Timings tried before giving up: TOPP-RA's own grid, then ever finer grids with a smaller margin."""
RETIME_GRID = 400
"""Grid points of the first retry (doubled at each next one): the limits hold at the grid points only, and
a path that bends hard between two of TOPP-RA's own (its default grid is coarse) overshoots there."""


class TimingError(RuntimeError):
    """TOPP-RA found no timing along the path (a degenerate path, or limits it cannot meet)."""


@dataclass(frozen=True)
class TimedTrajectory:
    """Samples at a fixed rate: ``t`` (N,), ``q``, ``qd``, ``qdd`` (N x 7; rad, rad/s, rad/s^2)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    duration: float
    """Seconds from the first sample to the last (a multiple of ``1 / rate``)."""
    velocity_limit: np.ndarray
    """The scaled limits the trajectory keeps (7,)."""
    acceleration_limit: np.ndarray

    def to_json(self) -> dict:
        return dict(duration=self.duration, samples=len(self.t), t=self.t.tolist(), q=self.q.tolist(),
                    qd=self.qd.tolist(), qdd=self.qdd.tolist(), velocity_limit=self.velocity_limit.tolist(),
                    acceleration_limit=self.acceleration_limit.tolist())


def knots(waypoints: np.ndarray) -> np.ndarray:
    """The spline's knots: cumulative joint-space distance of the waypoints (repeated waypoints dropped first)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))])


def distinct_waypoints(waypoints: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """``waypoints`` without consecutive repeats (a spline needs increasing knots); start and goal kept."""
    waypoints = np.atleast_2d(np.asarray(waypoints, dtype=np.float64))
    keep = [0] + [i for i in range(1, len(waypoints)) if np.abs(waypoints[i] - waypoints[i - 1]).max() > tol]
    out = waypoints[keep]
    if len(out) == 1 and len(waypoints) > 1:
        return out
    out[-1] = waypoints[-1]
    return out


def _spline(waypoints: np.ndarray):
    import toppra as ta  # heavy: toppra (and its extension), only when a trajectory is timed

    w = distinct_waypoints(waypoints)
    if len(w) < 2:
        raise TimingError("start and goal are the same configuration: nothing to time")
    return ta.SplineInterpolator(knots(w), w, bc_type="clamped")


def spline_states(waypoints: np.ndarray, resolution: float) -> np.ndarray:
    """The spline through ``waypoints`` at every ``resolution`` rad of knot distance (both ends included)."""
    path = _spline(waypoints)
    s_end = float(path.path_interval[1])
    n = max(2, math.ceil(s_end / resolution) + 1)
    return np.asarray(path(np.linspace(0.0, s_end, n)), dtype=np.float64)


def time_parameterise(waypoints: np.ndarray, velocity_limit: np.ndarray, acceleration_limit: np.ndarray,
                      speed_scale: float, rate: float) -> TimedTrajectory:
    """The fastest timing along the spline through ``waypoints`` within ``speed_scale`` x the limits,
    sampled at ``rate`` Hz (see the module docstring)."""
    import toppra.algorithm as algo  # heavy: toppra, only when a trajectory is timed
    from toppra import constraint  # heavy: toppra, as above

    if not 0 < speed_scale <= 1:
        raise ValueError(f"speed_scale must lie in (0, 1]; got {speed_scale}")
    if not rate > 0:
        raise ValueError(f"rate must be > 0 Hz; got {rate}")
    v = np.asarray(velocity_limit, dtype=np.float64) * speed_scale
    a = np.asarray(acceleration_limit, dtype=np.float64) * speed_scale
    path = _spline(waypoints)
    goal = np.asarray(waypoints, dtype=np.float64)[-1]
    margin = LIMIT_MARGIN
    for attempt in range(RETIME_TRIES):
        vm, am = v * margin, a * margin
        grid = None if attempt == 0 else np.linspace(*path.path_interval, RETIME_GRID * 2 ** (attempt - 1) + 1)
        instance = algo.TOPPRA([constraint.JointVelocityConstraint(np.stack([-vm, vm], axis=1)),
                                constraint.JointAccelerationConstraint(np.stack([-am, am], axis=1))],
                               path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
        timed = instance.compute_trajectory(0.0, 0.0)
        if timed is None:
            raise TimingError("TOPP-RA found no timing along the path within the limits")
        duration = float(timed.duration)
        steps = max(1, math.ceil(duration * rate - 1e-9))
        t = np.arange(steps + 1) / rate
        inside = np.minimum(t, duration)
        q = np.asarray(timed(inside), dtype=np.float64)
        qd = np.asarray(timed(inside, 1), dtype=np.float64)
        qdd = np.asarray(timed(inside, 2), dtype=np.float64)
        held = t >= duration
        qd[held], qdd[held] = 0.0, 0.0
        q[0], q[-1] = np.asarray(waypoints, dtype=np.float64)[0], goal
        if (np.abs(qd) <= v).all() and (np.abs(qdd) <= a).all():
            return TimedTrajectory(t=t, q=q, qd=qd, qdd=qdd, duration=float(t[-1]), velocity_limit=v,
                                   acceleration_limit=a)
        margin *= 0.95
        log.debug("TOPP-RA's samples exceed the limits between its grid points: retimed at %.3f, a finer grid",
                  margin)
    raise TimingError("TOPP-RA's timing exceeds the joint limits between its grid points")
