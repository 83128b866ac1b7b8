"""Joint-space paths: piecewise-linear interpolation between waypoints."""

from __future__ import annotations

import math

import numpy as np


def straight_line(start: np.ndarray, goal: np.ndarray, n: int) -> np.ndarray:
    """``n`` waypoints evenly spaced from ``start`` to ``goal`` (both included), n x 7."""
    a = np.linspace(0.0, 1.0, n)[:, None]
    return (1.0 - a) * np.asarray(start, dtype=np.float64) + a * np.asarray(goal, dtype=np.float64)


def densify(waypoints: np.ndarray, max_step: float) -> np.ndarray:
    """The path through ``waypoints`` (K x 7) with no joint moving more than ``max_step`` rad between
    consecutive states (every waypoint kept). The dense path ground-truth checks run on."""
    waypoints = np.atleast_2d(np.asarray(waypoints, dtype=np.float64))
    if len(waypoints) < 2:
        return waypoints.copy()
    out = [waypoints[:1]]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        n = max(1, math.ceil(float(np.abs(b - a).max()) / max_step))
        t = (np.arange(1, n + 1) / n)[:, None]
        out.append(a + (b - a) * t)
    return np.vstack(out)


def path_length(waypoints: np.ndarray) -> float:
    """Euclidean joint-space length (rad)."""
    waypoints = np.atleast_2d(waypoints)
    return float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum()) if len(waypoints) > 1 else 0.0
