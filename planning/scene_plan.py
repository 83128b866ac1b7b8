"""Plan on your own scene: one frame, a prompt and a goal in; a timed trajectory an arm can run out.

    import lapp_model, planning
    from planning.scene_plan import PositionGoal
    model = lapp_model.load("models/laco_rgbd_quick")
    result = planning.plan(frame, "you may push the mustard bottle", PositionGoal((0.45, 0.1, 0.08)), model)
    result.status, result.trajectory.t, result.trajectory.q        # "ok", N, N x 7 (100 Hz)

Everything is in the robot base frame: the frame's camera pose (``RgbdFrame.camera``), a position
goal (the tool tip, the end of the 12 cm tool) and the table plane the RGB-D model measures. The
prompt is read by ``lapp_data.language.parse_prompt`` (the paper's phrase lists, or a sentence) and
LACO is conditioned once on the frame and the prompt in the paper's form (``canonical_prompt``),
the form its text encoder was trained on. Defaults are ``plan_eval``'s (``planning.run_config.RunConfig``):
LACO's threshold 0.03, the support plane's 1 cm margin, LAPP-TrajOpt's settings, OMPL's.

Steps: the start (the frame's capture joints unless given) and the goal (7 joints, or a tool-tip
position solved by IK from several seeds: the start, the capture and home configurations and
``ik_seeds`` seeded random ones; the solution within the joint limits that LACO calls free and
closest to the start) must be valid: the start within the limits and clear of the arm itself (it is
where the arm is, so LACO's view of it is recorded, ``start_laco_prob``, never a reason to refuse),
the goal that and called free by LACO (P below ``accept_threshold``, default 0.1) and above the
table plane. The planner (``trajopt`` or ``rrtconnect``) plans between
them; a spline through its waypoints is checked state by state with the same checks (and refined
along the planned segments until it passes) and timed by TOPP-RA (``planning.trajectory``). A plan
that fails says why in ``status`` (``start_in_collision``, ``goal_unreachable``, ``goal_in_collision``,
``no_path``, ``trajectory_in_collision``) and ``reason`` (one line); bad input (a prompt the grammar
cannot read, a start outside the limits) raises a ``UserInputError``.

Beside the plan, ``Plan.grounding`` is ``lapp_model.grounding_report`` of the conditioned prompt on the
frame (per phrase: the trained names it snaps to, the share of the frame's points it allows, a warning
when it matches no trained name well or allows nothing in view), with the catalog's synonyms and
descriptions of the model's trained names as their known phrases. A phrase it flags (it matches no
trained name well) is left out of the conditioned prompt (``planning.unknown_names``): the plan goes
as if nothing it names were allowed, ``Plan.names`` says so, and when that plan fails (typically a
push, whose goal lies in the object) the status is ``unknown_name``, the reason naming the phrase
and its nearest trained names. ``PlanSettings.allow_unknown`` plans with the phrase all the same.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

import lapp_model
from lapp_data.cli import UserInputError
from lapp_data.files import sha256_file
from lapp_data.language import canonical_prompt, parse_prompt
from lapp_sim.catalog import vocabulary
from lapp_sim.ompl_space import OMPL_PLANNERS
from lapp_sim.xarm7 import HOME, N_JOINTS
from planning.collision import LACO_CONSTRAINTS, LacoCollision
from planning.ik import DOWN, IKConfig, ik_seeds, solve_ik_from_seeds
from planning.ompl_planner import OmplPlanner, OmplPlannerConfig
from planning.path import densify
from planning.robot import RobotModel
from planning.run_config import RunConfig
from planning.support_plane import SupportPlaneConfig, WithSupportPlane, measured_table_height
from planning.trajectory import TimedTrajectory, TimingError, spline_states, time_parameterise
from planning.trajopt import TrajOpt, TrajOptConfig
from planning.types import PlanResult, check_field
from planning.unknown_names import UNKNOWN_NAME, NameScreen, catalog_phrases, screen_prompt

PLAN_SCHEMA = "lapp.plan/1"
"""``plan.json``'s ``schema``: a reader checks it before reading the rest."""
PLAN_PLANNERS = ("trajopt", *OMPL_PLANNERS)
REFINE_STEPS = (None, 0.1, 0.05, 0.02)
"""rad: the planned path handed to the spline as it is, then densified along its segments to these steps."""
_PIPELINE = RunConfig()
"""``plan_eval``'s defaults, which these follow."""
ACCEPT_THRESHOLD = 0.1
"""``PlanSettings.accept_threshold``'s default: LACO's P below which a goal or a path sample is accepted
(``plan_eval`` judges by the ground truth and never asks; its threshold study is in ``RunConfig``)."""


class PlanInputError(UserInputError, ValueError):
    """A plan's input is unusable (joints of the wrong length or outside the limits, a frame without a start)."""


@dataclass(frozen=True)
class JointGoal:
    joints: tuple[float, ...]
    """7 joint angles (rad)."""


@dataclass(frozen=True)
class PositionGoal:
    position: tuple[float, float, float]
    """The tool tip (the end of the 12 cm tool) in the robot base frame (m)."""
    axis: tuple[float, float, float] = tuple(DOWN)
    """The tool's direction in the base frame (default straight down)."""


@dataclass(frozen=True)
class PlanSettings:
    """Every setting of ``plan``; the defaults are ``plan_eval``'s, the trajectory's the issue's."""

    planner: str = "trajopt"
    laco_threshold: float = _PIPELINE.laco_threshold
    laco_constraint: str = _PIPELINE.laco_constraint
    support_plane_margin: float | None = _PIPELINE.support_plane_margin
    """m above the table plane an RGB-D model measured; None = LACO alone (an RGB model measures none)."""
    trajopt: TrajOptConfig = field(default_factory=lambda: _PIPELINE.laco_trajopt or _PIPELINE.trajopt)
    sampling: OmplPlannerConfig = field(default_factory=lambda: _PIPELINE.sampling)
    speed_scale: float = 0.5
    """Share of the arm's joint velocity and acceleration limits (``planning.robot``) the trajectory uses."""
    rate: float = 100.0
    """Hz: the trajectory's samples."""
    check_resolution: float = 0.02
    """rad of joint-space distance between the spline's checked states."""
    ik_seeds: int = 24
    """Random IK seeds for a position goal, after the start, the capture and the home configuration."""
    seed: int = 0
    """Seeds the random IK seeds and OMPL."""
    torch_threads: int | None = _PIPELINE.torch_threads
    allow_unknown: bool = _PIPELINE.allow_unknown
    """Plan with a phrase that matches no trained name (``planning.unknown_names``) rather than leave it out."""
    accept_threshold: float | None = None
    """A goal and every sample of the smoothed path are accepted when LACO's P(forbidden collision) is
    below this; None: :data:`ACCEPT_THRESHOLD`, or ``laco_threshold`` when that is higher. The planner
    aims below ``laco_threshold`` at its constrained states only, so a path it calls free peaks just
    over it between them (0.031-0.033 on the held-out proxy-real frames), and a goal within a few
    millimetres of an object it may touch sits at 0.04-0.12: refused at 0.03, they were most of
    ``plan_frames``' failures, while the recordings' true scenes judged such plans free."""

    def __post_init__(self) -> None:
        check_field(self.planner in PLAN_PLANNERS, "planner", f"must be one of {', '.join(PLAN_PLANNERS)}",
                    self.planner)
        check_field(0 < self.laco_threshold < 1, "laco_threshold", "must lie in (0, 1)", self.laco_threshold)
        check_field(self.laco_constraint in LACO_CONSTRAINTS, "laco_constraint",
                    f"must be one of {', '.join(LACO_CONSTRAINTS)}", self.laco_constraint)
        check_field(self.support_plane_margin is None or self.support_plane_margin >= 0, "support_plane_margin",
                    "must be >= 0 (m), or None for LACO alone", self.support_plane_margin)
        check_field(self.accept_threshold is None or 0 < self.accept_threshold < 1, "accept_threshold",
                    "must lie in (0, 1), or None for the default", self.accept_threshold)
        check_field(0 < self.speed_scale <= 1, "speed_scale", "must lie in (0, 1]", self.speed_scale)
        check_field(0 < self.rate <= 10_000, "rate", "must lie in (0, 10000] Hz", self.rate)
        check_field(0 < self.check_resolution <= 0.2, "check_resolution", "must lie in (0, 0.2] rad",
                    self.check_resolution)
        check_field(0 <= self.ik_seeds <= 1000, "ik_seeds", "must lie in [0, 1000]", self.ik_seeds)
        check_field(self.seed >= 0, "seed", "must be >= 0", self.seed)
        check_field(self.torch_threads is None or self.torch_threads >= 1, "torch_threads",
                    "must be >= 1, or None for torch's default", self.torch_threads)


@dataclass
class Plan:
    """What ``plan`` found: ``status`` ``ok`` (a ``trajectory``) or why not (``reason``, one line)."""

    status: str
    reason: str
    prompt: str
    conditioned_prompt: str
    allowed: list[dict]
    start: np.ndarray
    goal: np.ndarray | None
    goal_request: dict
    settings: PlanSettings
    model: dict
    waypoints: np.ndarray | None = None
    """The planner's waypoints (K x 7)."""
    trajectory: TimedTrajectory | None = None
    planner: dict = field(default_factory=dict)
    """The planner's own status, verdict, solves and the spline refinement used."""
    checks: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    sample_prob: np.ndarray | None = None
    """LACO's P(forbidden collision) at each trajectory sample."""
    result: PlanResult | None = None
    grounding: lapp_model.GroundingReport | None = None
    """What each phrase of the conditioned prompt means to the model on the frame (the module docstring)."""
    start_laco_prob: float | None = None
    """LACO's P(forbidden collision) at the start: recorded, never a reason to refuse (the arm is there)."""
    names: NameScreen | None = None
    """The prompt screened for names the model was never trained on: what was left out, and why."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict:
        """``plan.json``: schema-versioned, strict JSON (no NaN)."""
        return dict(schema=PLAN_SCHEMA, status=self.status, reason=self.reason, prompt=self.prompt,
                    conditioned_prompt=self.conditioned_prompt, allowed=self.allowed,
                    start=self.start.tolist(), goal=None if self.goal is None else self.goal.tolist(),
                    goal_request=self.goal_request, model=self.model, settings=settings_json(self.settings),
                    waypoints=None if self.waypoints is None else self.waypoints.tolist(),
                    trajectory=None if self.trajectory is None else self.trajectory.to_json(),
                    planner=self.planner, checks=self.checks, timings=self.timings,
                    grounding=None if self.grounding is None else self.grounding.to_json(),
                    unknown_names=None if self.names is None else self.names.to_json(),
                    start_laco_prob=self.start_laco_prob)


def settings_json(settings: PlanSettings) -> dict:
    return asdict(settings)


def model_record(model_dir: str | Path | None, model) -> dict:
    """The model's folder, kind and weights' checksum (every ``*.safetensors`` file in it)."""
    record = dict(kind=model.kind, directory=None if model_dir is None else str(model_dir), weights_sha256=None)
    if model_dir is not None:
        weights = sorted(Path(model_dir).glob("*.safetensors"))
        record["weights_sha256"] = {w.name: sha256_file(w) for w in weights}
    return record


def joints_arg(values, what: str) -> np.ndarray:
    """7 finite joint angles within the arm's limits, or a ``PlanInputError`` naming ``what``."""
    q = np.asarray(values, dtype=np.float64).reshape(-1)
    if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
        raise PlanInputError(f"{what}: expected {N_JOINTS} finite joint angles (rad), "
                             f"got {np.asarray(values).tolist()}")
    robot = RobotModel.in_base_frame()
    if not robot.within_limits(q)[0]:
        out = [i + 1 for i in range(N_JOINTS) if not robot.lower[i] - 1e-9 <= q[i] <= robot.upper[i] + 1e-9]
        raise PlanInputError(f"{what}: joint(s) {out} outside the xArm7's limits")
    return q


class StateChecks:
    """The checks every state of a plan passes: joint limits, self-clearance, the collision function
    (LACO's P below ``accept``, and above the support plane when there is one)."""

    def __init__(self, fn, robot: RobotModel, accept: float):
        self.fn, self.robot, self.accept = fn, robot, accept

    def kinematic(self, q: np.ndarray) -> np.ndarray:
        """Within the joint limits and clear of the arm itself: what the start must be (it is where the arm is)."""
        q = np.atleast_2d(q)
        return self.robot.within_limits(q) & ~self.robot.self_collides(q)

    def valid(self, q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(q)
        ok = self.kinematic(q)
        if ok.any():
            idx = np.flatnonzero(ok)
            hit = self.fn.prob(q[idx]) >= self.accept
            if isinstance(self.fn, WithSupportPlane):
                hit |= self.fn.clearance(q[idx]) < self.fn.config.margin
            ok[idx] = ~hit
        return ok

    def why(self, q: np.ndarray) -> str:
        """Why one configuration is not valid, in words."""
        q = np.atleast_2d(q)
        if not self.robot.within_limits(q)[0]:
            return "outside the joint limits"
        if self.robot.self_collides(q)[0]:
            return "the arm touches itself"
        p = float(self.fn.prob(q)[0])
        if p >= self.accept:
            return f"LACO's P(forbidden collision) {p:.3g} >= the accepted {self.accept:g}"
        if isinstance(self.fn, WithSupportPlane):
            return (f"{self.fn.clearance(q)[0] * 100:.1f} cm above the table plane, below the "
                    f"{self.fn.config.margin * 100:g} cm margin")
        return "in collision"

    def figures(self, q: np.ndarray) -> dict:
        """The worst of each check along states ``q``."""
        q = np.atleast_2d(q)
        out = dict(states=len(q), max_laco_prob=float(self.fn.prob(q).max()),
                   min_self_clearance=float(self.robot.self_clearance(q).min()))
        if isinstance(self.fn, WithSupportPlane):
            out["min_table_clearance"] = float(self.fn.clearance(q).min())
        return out


def collision_function(model, frame, prompt: str, settings: PlanSettings):
    """LACO conditioned once on ``frame`` and ``prompt``, with the measured table plane when the model has one."""
    laco = LacoCollision.from_model(model, frame, prompt, threshold=settings.laco_threshold,
                                    constraint=settings.laco_constraint)
    if settings.support_plane_margin is None or measured_table_height(laco) is None:
        return laco
    return WithSupportPlane.for_laco(laco, np.eye(4), SupportPlaneConfig(margin=settings.support_plane_margin))


def checked_goal(goal) -> JointGoal | PositionGoal:
    """``goal`` with its values checked (7 joints within the limits; a finite position and a non-zero axis,
    made unit), or a ``PlanInputError``; a bare sequence of 7 is a ``JointGoal``."""
    if not isinstance(goal, (JointGoal, PositionGoal)):
        goal = JointGoal(tuple(np.asarray(goal, dtype=np.float64).reshape(-1)))
    if isinstance(goal, JointGoal):
        return JointGoal(tuple(joints_arg(goal.joints, "goal joints").tolist()))
    position = np.asarray(goal.position, dtype=np.float64).reshape(-1)
    axis = np.asarray(goal.axis, dtype=np.float64).reshape(-1)
    if position.shape != (3,) or axis.shape != (3,) or not (np.isfinite(position).all() and np.isfinite(axis).all()):
        raise PlanInputError(f"goal position and axis: expected 3 finite values each, got {position.tolist()}, "
                             f"{axis.tolist()}")
    if not np.linalg.norm(axis) > 1e-9:
        raise PlanInputError("goal axis: must not be the zero vector")
    return PositionGoal(tuple(position.tolist()), tuple((axis / np.linalg.norm(axis)).tolist()))


def _goal(goal: JointGoal | PositionGoal, start: np.ndarray, capture, checks: StateChecks,
          settings: PlanSettings) -> tuple:
    """(goal joints or None, the request as JSON, status, reason) for a ``checked_goal``."""
    if isinstance(goal, JointGoal):
        q = np.asarray(goal.joints, dtype=np.float64)
        request = dict(kind="joints", joints=q.tolist())
        if not checks.valid(q)[0]:
            return q, request, "goal_in_collision", f"the goal is not free: {checks.why(q)}"
        return q, request, "ok", ""
    position, axis = np.asarray(goal.position), np.asarray(goal.axis)
    request = dict(kind="position", position=position.tolist(), axis=axis.tolist())
    first = [start] + ([np.asarray(capture, dtype=np.float64)] if capture is not None else []) + [HOME]
    seeds = ik_seeds(checks.robot, first, settings.ik_seeds, settings.seed)
    solutions = solve_ik_from_seeds(checks.robot, position, seeds, axis, IKConfig())
    request["ik_solutions"] = len(solutions)
    if len(solutions) == 0:
        return None, request, "goal_unreachable", (f"no IK solution within the joint limits puts the tool tip at "
                                                   f"{position.tolist()} along {np.round(axis, 3).tolist()} "
                                                   f"({len(seeds)} seeds)")
    free = checks.valid(solutions)
    request["ik_free"] = int(free.sum())
    if not free.any():
        return None, request, "goal_in_collision", (f"none of the {len(solutions)} IK solutions is free: "
                                                    f"{checks.why(solutions[0])}")
    candidates = solutions[free]
    q = candidates[int(np.argmin(np.linalg.norm(candidates - start, axis=1)))]
    return q, request, "ok", ""


def _planner(fn, robot: RobotModel, settings: PlanSettings):
    if settings.planner == "trajopt":
        return TrajOpt(fn, robot, settings.trajopt)
    return OmplPlanner(fn, robot, replace(settings.sampling, planner=settings.planner, seed=settings.seed))


def _timed(result: PlanResult, checks: StateChecks, robot: RobotModel, settings: PlanSettings) -> tuple:
    """(trajectory or None, the refinement step, status, reason, checked states' figures)."""
    bad_states = None
    for step in REFINE_STEPS:
        waypoints = result.path if step is None else densify(result.path, step)
        states = spline_states(waypoints, settings.check_resolution)
        bad = ~checks.valid(states)
        if not bad.any():
            trajectory = time_parameterise(waypoints, robot.velocity_limit, robot.acceleration_limit,
                                           settings.speed_scale, settings.rate)
            if checks.valid(trajectory.q).all():
                figures = checks.figures(states)
                figures["sample_prob"] = checks.fn.prob(trajectory.q)
                return trajectory, step, "ok", "", figures
            bad = np.zeros(1, dtype=bool)
        bad_states = states[bad] if bad.any() else bad_states
    why = checks.why(bad_states[0]) if bad_states is not None else "a trajectory sample is not free"
    return None, REFINE_STEPS[-1], "trajectory_in_collision", f"the smoothed path is not free: {why}", {}


def plan(frame, prompt: str, goal, model, start=None, settings: PlanSettings | None = None) -> Plan:
    """Plan from ``start`` (default: the frame's capture joints) to ``goal`` (a ``JointGoal``,
    ``PositionGoal`` or 7 joint angles) in ``frame``, allowed to touch what ``prompt`` names.

    ``model``: a loaded LACO model (``lapp_model.load``) or its export folder. See the module docstring.
    """
    settings = settings or PlanSettings()
    t_total = time.perf_counter()
    model_dir = None
    if isinstance(model, (str, Path)):
        from lapp_model import load  # heavy: torch, only when given a folder rather than a loaded model

        model_dir, model = model, load(model)
    items = parse_prompt(prompt, vocabulary())
    conditioned = canonical_prompt(items)
    goal = checked_goal(goal)
    capture = getattr(frame, "capture_joints", None)
    if start is None and capture is None:
        raise PlanInputError("no start: the frame has no capture joints; give the start joints")
    start_q = joints_arg(capture if start is None else start, "start joints" if start is not None else
                         "the frame's capture joints")
    robot = RobotModel.in_base_frame()
    base = dict(prompt=prompt, conditioned_prompt=conditioned, settings=settings,
                allowed=[dict(category=i.category, colour=i.colour, phrase=i.phrase) for i in items],
                model=model_record(model_dir, model), start=start_q)
    timings: dict[str, float] = {}
    if settings.torch_threads is not None:
        import torch  # heavy: torch, only to set its threads (LACO's calls are many and small)

        torch.set_num_threads(settings.torch_threads)
    t0 = time.perf_counter()
    base["grounding"] = lapp_model.grounding_report(model, frame, conditioned, known_phrases=catalog_phrases())
    timings["grounding_s"] = time.perf_counter() - t0
    names = base["names"] = screen_prompt(base["grounding"], settings.allow_unknown)
    base["conditioned_prompt"] = names.prompt
    t0 = time.perf_counter()
    fn = collision_function(model, frame, names.prompt, settings)
    timings["condition_s"] = time.perf_counter() - t0
    accept = max(settings.laco_threshold, ACCEPT_THRESHOLD if settings.accept_threshold is None
                 else settings.accept_threshold)
    checks = StateChecks(fn, robot, accept)

    def done(status: str, reason: str, goal_q=None, request=None, **extra) -> Plan:
        timings["total_s"] = time.perf_counter() - t_total
        if status != "ok" and names.dropped:  # it failed without what the unknown phrase names: say that first
            status, reason = UNKNOWN_NAME, f"{names.note()}, and then {status}: {reason}; allow unknown names " \
                                           f"(--allow-unknown) to plan with it"
        return Plan(status=status, reason=reason, goal=goal_q, goal_request=request or {}, timings=timings,
                    **base, **extra)

    if not checks.kinematic(start_q)[0]:
        return done("start_in_collision", f"the start is not valid: {checks.why(start_q)}")
    base["start_laco_prob"] = float(fn.prob(start_q[None])[0])  # where the arm is: recorded, never refused
    t0 = time.perf_counter()
    goal_q, request, status, reason = _goal(goal, start_q, capture, checks, settings)
    timings["goal_s"] = time.perf_counter() - t0
    if status != "ok":
        return done(status, reason, goal_q, request)
    t0 = time.perf_counter()
    result = _planner(fn, robot, settings).plan(start_q, goal_q)
    timings["plan_s"] = time.perf_counter() - t0
    planner = dict(name=settings.planner, status=result.status, solved=bool(result.solved),
                   waypoints=len(result.path), solves=int(result.info.get("solves", 0)),
                   collision_calls=int(getattr(fn, "calls", 0)))
    if not result.solved:
        return done("no_path", f"{settings.planner} found no free path ({result.status})", goal_q, request,
                    waypoints=result.path, planner=planner, result=result)
    t0 = time.perf_counter()
    try:
        trajectory, step, status, reason, figures = _timed(result, checks, robot, settings)
    except TimingError as exc:
        trajectory, step, status, reason, figures = None, None, "no_timing", str(exc), {}
    timings["timing_s"] = time.perf_counter() - t0
    planner["refine_step"] = step
    sample_prob = figures.pop("sample_prob", None)
    return done(status, reason, goal_q, request, waypoints=result.path, trajectory=trajectory, planner=planner,
                checks=figures, result=result, sample_prob=sample_prob)


__all__ = ["PLAN_SCHEMA", "JointGoal", "Plan", "PlanInputError", "PlanSettings", "PositionGoal", "plan"]
