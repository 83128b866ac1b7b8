"""What LACO believed, in the terms a recording draws: per-point beliefs, their colours, the image overlay.

A plan's recordings (``plan.rrd``, ``plan.mcap``, ``plan_eval``'s ``.rrd``) show, beside the path, what the
model made of the frame: each scene point's p(allowed) and p(obstacle) for the conditioned prompt
(``lapp_model.point_beliefs``), the points the prompt allowed projected into the image with the frame's
own camera, and the arm coloured by LACO's P(forbidden collision) against the planner's threshold. An RGB
model has no points: ``FrameBeliefs.points`` is None and ``note`` says why, so a recording says so rather
than draw an empty layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import lapp_model
from lapp_data.point_map import project_to_camera

POINT_ALLOWED = 0.5
"""A point is drawn as allowed when its p(allowed) is over this: the grounding report's count (its
``thresholds["allowed"]``), so the overlay shows the points the report's share counts."""
RGB_MODEL_NOTE = ("an RGB model has no scene points: it grounds the prompt inside its network, so there are no "
                  "per-point beliefs to draw (the point layers are left out)")

FORBIDDEN_RGB = (215, 50, 45)
ALLOWED_RGB = (40, 190, 70)
NOT_OBSTACLE_RGB = (200, 200, 200)
OBSTACLE_RGB = (30, 60, 200)
FREE_RGB = (60, 170, 90)
NEAR_RGB = (240, 170, 30)


@dataclass(frozen=True)
class FrameBeliefs:
    """One frame's per-point beliefs (``points``) and where the camera sees each point (``pixels``)."""

    points: lapp_model.PointBeliefs | None
    note: str = ""
    """Why there are no points (an RGB model), else empty."""
    pixels: np.ndarray | None = None
    """K x 2 ``(column, row)`` of each point in the frame's image (pixel (r, c)'s centre at (c, r)); NaN
    for a point behind the camera."""

    @property
    def allowed(self) -> np.ndarray:
        """K bool: the points the prompt allowed (p(allowed) > ``POINT_ALLOWED``)."""
        return np.asarray(self.points.p_allowed) > POINT_ALLOWED

    def summary(self) -> str:
        """One line for a recording's text: how many points, how many allowed, or why none."""
        if self.points is None:
            return self.note
        n, k = len(self.points), int(self.allowed.sum())
        return (f"LACO's beliefs for `{self.points.prompt or '(empty prompt)'}`: {k} of {n} scene points allowed "
                f"(p(allowed) > {POINT_ALLOWED:g}), mean p(obstacle) "
                f"{float(np.mean(self.points.p_obstacle)) if n else 0.0:.2f}")

    def world_xyz(self, base_pose: np.ndarray | None) -> np.ndarray:
        """K x 3 points moved by ``base_pose`` (the robot base in the recording's world; None: the base frame)."""
        xyz = np.asarray(self.points.xyz, dtype=np.float64)
        if base_pose is None:
            return xyz
        base_pose = np.asarray(base_pose, dtype=np.float64)
        return xyz @ base_pose[:3, :3].T + base_pose[:3, 3]


def frame_beliefs(model, frame, prompt: str) -> FrameBeliefs:
    """``model``'s beliefs about ``frame``'s points for ``prompt`` (the conditioned form), projected with the
    frame's camera; an RGB model's say why there are none."""
    if model.kind != "rgbd":
        return FrameBeliefs(None, RGB_MODEL_NOTE)
    points = lapp_model.point_beliefs(model, frame, prompt)
    return FrameBeliefs(points, "", project_to_camera(points.xyz, frame.camera).pixels)


def ramp(p: np.ndarray, low: tuple[int, int, int], high: tuple[int, int, int]) -> np.ndarray:
    """N x 4 uint8 colours from ``low`` (p = 0) to ``high`` (p = 1), opaque."""
    p = np.clip(np.nan_to_num(np.asarray(p, dtype=np.float64)), 0.0, 1.0)[:, None]
    rgb = (1.0 - p) * np.asarray(low, dtype=np.float64) + p * np.asarray(high, dtype=np.float64)
    return np.concatenate([np.rint(rgb), np.full((len(p), 1), 255.0)], axis=1).astype(np.uint8)


def allowed_colours(beliefs: FrameBeliefs) -> np.ndarray:
    """Red (p(allowed) 0) to green (1)."""
    return ramp(beliefs.points.p_allowed, FORBIDDEN_RGB, ALLOWED_RGB)


def obstacle_colours(beliefs: FrameBeliefs) -> np.ndarray:
    """Light grey (p(obstacle) 0) to blue (1)."""
    return ramp(beliefs.points.p_obstacle, NOT_OBSTACLE_RGB, OBSTACLE_RGB)


def collision_colour(p: float, threshold: float) -> tuple[int, int, int, int]:
    """The arm's colour at LACO's P(forbidden collision) ``p``: green far below the planner's ``threshold``,
    amber approaching it, red at or over it (a state the planner calls in collision)."""
    if not np.isfinite(p) or p >= threshold:
        return (*FORBIDDEN_RGB, 255)
    return tuple(int(v) for v in ramp(np.array([p / threshold]), FREE_RGB, NEAR_RGB)[0])
