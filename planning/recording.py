"""One Rerun recording (``.rrd``) per planned problem; ``rerun DIR/<problem_id>.rrd`` opens it.

Written with a ``RecordingStream`` saved to a file (``save``): no viewer is spawned, no server
is contacted, and analytics are off (``RERUN_ANALYTICS=0``). Entity paths (``ENTITY_PATHS``):

- ``prompt``: the prompt, the task and the verdict (markdown);
- ``scene/image``: the camera image LACO is conditioned on;
- ``world/table``, ``world/objects/<i>``: the scene, objects green where the prompt allows
  them, red where they are forbidden, ``world/labels`` names them;
- ``world/robot``: the arm's collision capsules along the path (timeline ``path_step``);
  ``world/tool_path`` / ``world/init_tool_path``: the tool tip along the final and the initial path;
- ``collision/ground_truth`` (1 = forbidden collision, the label ``y_l``) and
  ``collision/laco_prob`` (LACO's probability, when a model is given) per waypoint
  (timeline ``waypoint``), with ``collision/min_distance`` to a forbidden body (m);
- ``trajopt/merit``, ``trajopt/trust_size``, ``trajopt/violation``, ``trajopt/solve_time``:
  TrajOpt's iterations (timeline ``iteration``);
- what LACO believed (``BELIEF_ENTITY_PATHS``, with an RGB-D model; ``planning.beliefs``):
  ``world/beliefs/p_allowed`` and ``world/beliefs/p_obstacle``, the frame's scene points coloured by
  p(allowed) (red 0 to green 1) and by p(obstacle) (grey 0 to blue 1), and ``scene/image/allowed_points``,
  the points the prompt allowed (p(allowed) > 0.5) projected into the image with the frame's camera; with
  LACO, the arm's capsules are coloured by its P(forbidden collision) against the threshold (green, amber
  near it, red at or over it), with ``collision/laco_prob_along_path`` (timeline ``path_step``) beside
  them. An RGB model has no points: the prompt text says so and the point layers are left out.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from lapp_data.files import tmp_path
from lapp_data.scene import Pose
from planning.beliefs import FrameBeliefs, allowed_colours, collision_colour, obstacle_colours
from planning.path import densify

os.environ.setdefault("RERUN_ANALYTICS", "0")

ENTITY_PATHS = ("prompt", "scene/image", "world/table", "world/objects", "world/labels", "world/robot",
                "world/tool_path", "world/init_tool_path", "collision/ground_truth", "collision/laco_prob",
                "collision/min_distance", "trajopt/merit", "trajopt/trust_size", "trajopt/violation",
                "trajopt/solve_time")

BELIEF_ENTITY_PATHS = ("world/beliefs/p_allowed", "world/beliefs/p_obstacle", "scene/image/allowed_points")
"""Written beside ``ENTITY_PATHS`` / ``PLAN_ENTITY_PATHS`` when the model is an RGB-D one."""

ALLOWED_RGBA = (40, 190, 70, 230)
FORBIDDEN_RGBA = (215, 50, 45, 230)
ROBOT_RGBA = (200, 200, 210, 255)
MAX_ROBOT_FRAMES = 60


def _blueprint():
    import rerun.blueprint as rrb  # heavy: rerun, only when a recording is written (--record)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="scene and path"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="scene", name="camera image"),
                rrb.TimeSeriesView(origin="collision", name="collision per waypoint"),
                rrb.TimeSeriesView(origin="trajopt", name="TrajOpt iterations"),
                rrb.TextDocumentView(origin="prompt", name="prompt"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _quat_from_z(direction: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) turning +z onto ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    d = direction / max(np.linalg.norm(direction), 1e-12)
    c = float(z @ d)
    if c < -1.0 + 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = np.cross(z, d)
    q = np.array([*axis, 1.0 + c])
    return q / np.linalg.norm(q)


def _log_beliefs(rr, rec, beliefs: FrameBeliefs | None, base_pose: np.ndarray | None) -> None:
    """The point layers of ``BELIEF_ENTITY_PATHS`` (nothing for an RGB model or without beliefs)."""
    if beliefs is None or beliefs.points is None or not len(beliefs.points):
        return
    xyz = beliefs.world_xyz(base_pose)
    rec.log("world/beliefs/p_allowed", rr.Points3D(xyz, colors=allowed_colours(beliefs), radii=0.006), static=True)
    rec.log("world/beliefs/p_obstacle", rr.Points3D(xyz, colors=obstacle_colours(beliefs), radii=0.006), static=True)
    seen = beliefs.allowed & np.isfinite(beliefs.pixels).all(axis=1)
    # a Rerun image's pixel (r, c) covers [c, c + 1) x [r, r + 1): its centre is half a pixel on
    rec.log("scene/image/allowed_points", rr.Points2D(beliefs.pixels[seen] + 0.5, colors=[ALLOWED_RGBA], radii=3.0),
            static=True)


def _belief_lines(beliefs: FrameBeliefs | None) -> list[str]:
    return [] if beliefs is None else ["", beliefs.summary()]


def _capsules(rr, robot, q: np.ndarray, colour) -> object:
    """The arm's capsules at ``q`` in one colour."""
    p0, p1, radii = robot.capsules(q)
    axis = p1 - p0
    lengths = np.linalg.norm(axis, axis=1)
    quats = [_quat_from_z(a) if l > 1e-9 else np.array([0.0, 0.0, 0.0, 1.0]) for a, l in zip(axis, lengths)]
    return rr.Capsules3D(lengths=lengths, radii=radii, translations=p0, quaternions=quats,
                         colors=[colour] * len(radii))


def write_recording(path: Path | str, problem, result, verdict=None, *, image: np.ndarray | None = None,
                    world=None, robot=None, gt_flags: np.ndarray | None = None,
                    gt_distance: np.ndarray | None = None, laco_prob: np.ndarray | None = None,
                    planner: str = "", collision: str = "", beliefs: FrameBeliefs | None = None,
                    prob_fn=None, laco_threshold: float | None = None) -> Path:
    """Write ``path`` (.rrd) for one problem and its plan (see the module docstring).

    ``beliefs``: LACO's per-point beliefs on the problem's frame (``planning.beliefs.frame_beliefs``);
    ``prob_fn``: LACO's P(forbidden collision) of states (N x 7 -> N), which with ``laco_threshold``
    colours the arm along the path."""
    import rerun as rr  # heavy: rerun, only when a recording is written (--record)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rid = uuid.uuid5(uuid.NAMESPACE_URL, f"lapp-planning/{problem.problem_id}/{planner}/{collision}")
    rec = rr.RecordingStream("lapp_planning", recording_id=rid, send_properties=True)
    tmp = tmp_path(path)  # hidden, with our pid: a killed writer's is found and removed by the next run
    rec.save(str(tmp), default_blueprint=_blueprint())

    names = [f"{i} {o.colour} {o.category}" for i, o in enumerate(problem.scene.objects)]
    allowed = set(problem.allowed)
    lines = [f"# {problem.problem_id}", "", f"**prompt:** `{problem.prompt or '(empty: nothing allowed)'}`", "",
             f"task `{problem.task}`, planner `{planner}`, collision function `{collision}`", "",
             "objects: " + ", ".join(f"{n} ({'allowed' if i in allowed else 'forbidden'})" for i, n in enumerate(names))]
    if verdict is not None:
        lines += ["", (f"**success:** {verdict.success} ({verdict.reason}); planner status `{result.status}`, "
                       f"{result.plan_time:.3f} s")]
        if verdict.push:
            lines.append(f"push: {verdict.push['displacement'] * 100:.1f} cm, other contacts "
                         f"{verdict.push['other_contacts']}")
    lines += _belief_lines(beliefs)
    rec.log("prompt", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
    if image is not None:
        rec.log("scene/image", rr.Image(np.asarray(image)), static=True)

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_beliefs(rr, rec, beliefs, problem.scene.robot.base_pose.matrix())
    table = problem.scene.table
    top = np.asarray(table.pose.position)
    rec.log("world/table", rr.Boxes3D(centers=[top - [0.0, 0.0, table.size[2] / 2.0]],
                                      half_sizes=[np.asarray(table.size) / 2.0],
                                      colors=[(*(int(255 * c) for c in table.rgb), 255)],
                                      fill_mode=rr.components.FillMode.Solid), static=True)
    if world is not None:
        label_points = []
        for i, (obj, geom) in enumerate(zip(problem.scene.objects, world.geometries)):
            mesh = geom.to_trimesh()
            t = Pose(obj.pose.position, obj.pose.orientation).matrix()
            v = mesh.vertices @ t[:3, :3].T + t[:3, 3]
            n = mesh.vertex_normals @ t[:3, :3].T
            rec.log(f"world/objects/{i}", rr.Mesh3D(vertex_positions=v, triangle_indices=mesh.faces, vertex_normals=n,
                                                   albedo_factor=ALLOWED_RGBA if i in allowed else FORBIDDEN_RGBA),
                    static=True)
            label_points.append([v[:, 0].mean(), v[:, 1].mean(), v[:, 2].max() + 0.03])
        if label_points:
            rec.log("world/labels", rr.Points3D(label_points, labels=names, radii=0.005,
                                                colors=[ALLOWED_RGBA if i in allowed else FORBIDDEN_RGBA
                                                        for i in range(len(names))]), static=True)

    if robot is not None:
        dense = densify(result.path, 0.02)
        rec.log("world/tool_path", rr.LineStrips3D([robot.tool_tip(dense)], colors=[(30, 120, 230, 255)],
                                                   radii=0.004), static=True)
        init = densify(problem.init, 0.02)
        rec.log("world/init_tool_path", rr.LineStrips3D([robot.tool_tip(init)], colors=[(240, 170, 30, 255)],
                                                        radii=0.003), static=True)
        frames = dense[np.unique(np.linspace(0, len(dense) - 1, min(len(dense), MAX_ROBOT_FRAMES)).round().astype(int))]
        probs = prob_fn(frames) if prob_fn is not None and laco_threshold is not None and len(frames) else None
        for k, q in enumerate(frames):
            rec.set_time("path_step", sequence=k)
            colour = ROBOT_RGBA if probs is None else collision_colour(float(probs[k]), laco_threshold)
            rec.log("world/robot", _capsules(rr, robot, q, colour))
            if probs is not None:
                rec.log("collision/laco_prob_along_path", rr.Scalars(float(probs[k])))

    for k in range(len(result.path)):
        rec.set_time("waypoint", sequence=k)
        if gt_flags is not None:
            rec.log("collision/ground_truth", rr.Scalars(float(gt_flags[k])))
        if laco_prob is not None:
            rec.log("collision/laco_prob", rr.Scalars(float(laco_prob[k])))
        if gt_distance is not None:
            rec.log("collision/min_distance", rr.Scalars(float(gt_distance[k])))

    for row in result.iterations:
        rec.set_time("iteration", sequence=int(row["iteration"]))
        for key, entity in (("merit", "trajopt/merit"), ("trust_size", "trajopt/trust_size"),
                            ("violation", "trajopt/violation"), ("solve_time", "trajopt/solve_time")):
            value = row.get(key)
            if value is not None and np.isfinite(value):
                rec.log(entity, rr.Scalars(float(value)))
    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
    return path


PLAN_ENTITY_PATHS = ("prompt", "scene/image", "world/table", "world/tool_path", "world/robot", "world/goal",
                     "trajectory/q", "trajectory/qd", "collision/laco_prob")
"""``write_plan_recording``'s entities (``python -m planning.plan``'s ``plan.rrd``): the arm along the
timed trajectory on the timeline ``time`` (seconds), its joints and velocities, LACO's probability."""


def write_plan_recording(path: Path | str, plan, *, image: np.ndarray | None = None, scene=None, robot=None,
                         laco_prob: np.ndarray | None = None, beliefs: FrameBeliefs | None = None) -> Path:
    """Write ``path`` (.rrd) for one ``planning.scene_plan.Plan``: the prompt and status, the frame's
    image, the table of ``scene`` (when the source has one), the tool tip along the trajectory and the
    arm's capsules on the timeline ``time`` (every ``MAX_ROBOT_FRAMES``-th sample; coloured by ``laco_prob``
    against the plan's threshold), ``q`` and ``qd`` per joint, ``laco_prob`` per sample, and ``beliefs``'
    layers (``BELIEF_ENTITY_PATHS``). A plan without a trajectory shows its waypoints (or nothing)."""
    import rerun as rr  # heavy: rerun, only when a recording is written

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rid = uuid.uuid5(uuid.NAMESPACE_URL, f"lapp-plan/{path.resolve()}")
    rec = rr.RecordingStream("lapp_plan", recording_id=rid, send_properties=True)
    tmp = tmp_path(path)
    rec.save(str(tmp))
    lines = [f"# plan: {plan.status}", "", f"**prompt:** `{plan.prompt or '(empty: nothing allowed)'}`",
             f"conditioned on `{plan.conditioned_prompt}`", "", f"planner `{plan.settings.planner}`"]
    if plan.reason:
        lines += ["", plan.reason]
    lines += _belief_lines(beliefs)
    rec.log("prompt", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
    if image is not None:
        rec.log("scene/image", rr.Image(np.asarray(image)), static=True)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_beliefs(rr, rec, beliefs, scene.robot.base_pose.matrix() if scene is not None else None)
    if scene is not None:
        table = scene.table
        top = np.asarray(table.pose.position)
        rec.log("world/table", rr.Boxes3D(centers=[top - [0.0, 0.0, table.size[2] / 2.0]],
                                          half_sizes=[np.asarray(table.size) / 2.0],
                                          colors=[(*(int(255 * c) for c in table.rgb), 255)]), static=True)
    traj = plan.trajectory
    states = traj.q if traj is not None else (plan.waypoints if plan.waypoints is not None else None)
    if robot is not None and states is not None and len(states):
        rec.log("world/tool_path", rr.LineStrips3D([robot.tool_tip(densify(states, 0.02))],
                                                   colors=[(30, 120, 230, 255)], radii=0.004), static=True)
        if plan.goal is not None:
            rec.log("world/goal", rr.Points3D(robot.tool_tip(plan.goal), radii=0.01, colors=[ALLOWED_RGBA]),
                    static=True)
        times = traj.t if traj is not None else np.arange(len(states), dtype=np.float64)
        picks = np.unique(np.linspace(0, len(states) - 1, min(len(states), MAX_ROBOT_FRAMES)).round().astype(int))
        coloured = laco_prob is not None and traj is not None and len(laco_prob) == len(states)
        for k in picks:
            rec.set_time("time", duration=float(times[k]))
            colour = (collision_colour(float(laco_prob[k]), plan.settings.laco_threshold) if coloured
                      else ROBOT_RGBA)
            rec.log("world/robot", _capsules(rr, robot, states[k], colour))
    if traj is not None:
        for k, t in enumerate(traj.t):
            rec.set_time("time", duration=float(t))
            for j in range(traj.q.shape[1]):
                rec.log(f"trajectory/q/joint{j + 1}", rr.Scalars(float(traj.q[k, j])))
                rec.log(f"trajectory/qd/joint{j + 1}", rr.Scalars(float(traj.qd[k, j])))
            if laco_prob is not None:
                rec.log("collision/laco_prob", rr.Scalars(float(laco_prob[k])))
    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
    return path
