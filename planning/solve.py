"""One problem, end to end: generate it, plan it with each requested combination, judge, record.

The unit of work of a run (``planning.runner`` hands one ``solve_job`` per problem to a worker):
everything that happens to a single problem lives here, so a worker process needs only this
module and what it plans with. Each problem is generated once and planned by every requested
(planner, collision function) pair, so pairs are compared on identical problems. LACO is
conditioned on the scene's camera frame (the dataset's, or rendered for sampled scenes), with
depth, camera pose and capture joints when the model is an RGB-D one. Whatever raises
(generation, the scene's frame, LACO, a planner) becomes that combination's failed row
(``failed_row``, its ``reason`` the exception's type and message), not the end of the run.
LACO's prompt is screened for names the model never trained on (``planning.unknown_names``): a
push naming one is refused (a row with ``refused`` true, status ``unknown_name``), any other task is
planned without the flagged phrases (the row's ``unknown_names``).
"""

from __future__ import annotations

import json
import logging
import time
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lapp_data.files import partial_path
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.ompl_space import OMPL_PLANNERS
from planning.beliefs import frame_beliefs
from planning.collision import GroundTruthCollision, LacoCollision, scene_frame
from planning.journal import json_default
from planning.judge import judge
from planning.ompl_planner import OmplPlanner
from planning.path import path_length
from planning.problems import PUSH_TASKS, Problem, ProblemGenerator, problem_id, sampled_scenes
from planning.recording import write_recording
from planning.results import nan_to_null
from planning.robot import RobotModel
from planning.run_config import PLANNERS, RunConfig
from planning.scenes import ProblemScenes, SceneUnusableError, scenes_from_shards, scenes_from_truth
from planning.support_plane import SupportPlaneConfig, WithSupportPlane, measured_table_height
from planning.trajopt import TrajOpt
from planning.unknown_names import UNKNOWN_NAME, NameScreen, refuses_push, screen_frame_prompt

if TYPE_CHECKING:
    from lapp_model import RgbdFrame

log = logging.getLogger(__name__)

_CACHE: dict = {}
"""Scene sources and loaded models, once per process (a worker solves many problems)."""


def scene_source(cfg: RunConfig, task: str | None = None) -> ProblemScenes:
    """The run's scenes: its shards' test split, its held-out recordings in their true scenes
    (``cfg.truth``), or fresh scenes (held-out classes; ``task``'s own where it needs others:
    ``planning.problems.sampled_scenes``) (cached)."""
    sampler = None if cfg.scenes else sampled_scenes(task)
    key = ("scenes", cfg.scenes, cfg.truth, repr(sampler))
    if key not in _CACHE:
        if cfg.truth:
            _CACHE[key] = ProblemScenes(scenes_from_truth(cfg.scenes, cfg.truth), shard_dir=cfg.scenes)
        else:
            _CACHE[key] = (ProblemScenes(scenes_from_shards(cfg.scenes), shard_dir=cfg.scenes) if cfg.scenes
                           else ProblemScenes(sampler_config=sampler))
    return _CACHE[key]


def cached_model(path: str):
    """The exported LACO model at ``path`` (``lapp_model.load``), loaded once per process."""
    key = ("model", path)
    if key not in _CACHE:
        from lapp_model import load  # torch

        _CACHE[key] = load(path)
    return _CACHE[key]


def needs_depth(cfg: RunConfig) -> bool:
    """Whether the run's model is conditioned on an RGB-D frame (depth, camera pose, capture joints)."""
    return cfg.model is not None and cached_model(cfg.model).kind == "rgbd"


def rendered_depth_noise(cfg: RunConfig):
    """The depth noise of a rendered frame for the run's model (None: an RGB model needs no depth)."""
    return DepthNoiseConfig.preset(cfg.depth_noise) if needs_depth(cfg) else None


def sampling_seed(cfg: RunConfig, problem_id: str) -> int:
    """OMPL's seed for one problem: from the problem id (which carries the run seed) and
    ``sampling.seed``, so each problem plans the same whichever problems ran before it."""
    return zlib.crc32(f"{problem_id}/{cfg.sampling.seed}".encode()) & 0x7FFFFFFF


def make_planner(name: str, collision, robot: RobotModel, cfg: RunConfig, kind: str, problem_id: str = ""):
    if name == "trajopt":
        tcfg = cfg.laco_trajopt if (kind == "laco" and cfg.laco_trajopt is not None) else cfg.trajopt
        return TrajOpt(collision, robot, tcfg)
    if name in OMPL_PLANNERS:
        return OmplPlanner(collision, robot, replace(cfg.sampling, planner=name, seed=sampling_seed(cfg, problem_id)))
    raise ValueError(f"planner {name!r}: expected one of {', '.join(PLANNERS)}")


def failure_reason(exc: BaseException) -> str:
    """A failed row's ``reason``: the exception's type and message."""
    return f"{type(exc).__name__}: {exc}"


def failed_row(task: str, planner: str, kind: str, problem_id: str, seed: int, reason: str, status: str,
               problem: Problem | None = None) -> dict:
    """The row of a problem that raised instead of finishing: every column, no plan, ``success`` false."""
    nan = float("nan")
    return dict(
        problem_id=problem_id, task=task, planner=planner, collision=kind, seed=seed,
        scene_id=problem.scene_id if problem else "", render_split=problem.scene.render_split if problem else "",
        prompt=problem.prompt if problem else "",
        allowed=list(problem.allowed) if problem else [], target=problem.target if problem else -1,
        n_objects=len(problem.scene.objects) if problem else 0, success=False, reason=reason, status=status,
        violation=False, through_target=False, planner_solved=False, plan_time=nan, condition_time=nan,
        judge_time=nan, collision_calls=0, n_solves=0,
        motion_checks=0, n_waypoints=0, path_length=nan, collision_free=False, min_forbidden_distance=nan,
        push_displacement=nan, other_contacts=[], laco_prob_max=nan, recording=None, path=[], iterations="[]",
        refused=False, unknown_names=[])


def refused_row(problem: Problem, planner: str, kind: str, screen: NameScreen) -> dict:
    """The row of a push refused because its target's name matches no trained name: not planned."""
    row = failed_row(problem.task, planner, kind, problem.problem_id, problem.seed, screen.refusal(), UNKNOWN_NAME,
                     problem)
    row.update(refused=True, unknown_names=list(screen.flagged))
    return row


def solve_problem(problem: Problem, combos: list[tuple[str, str]], cfg: RunConfig, out: dict[tuple[str, str], Path],
                  frame: RgbdFrame | None = None) -> list[dict]:
    """Plan ``problem`` with every (planner, collision) in ``combos``; judge; record; result rows.

    ``frame``: the scene's camera frame for LACO and the recording (a dataset scene's recorded
    one, ``ProblemScenes.frame``); None renders it. A combination that raises gives a failed row
    (``failed_row``), not an exception.
    """
    return [row for row, _ in _plan_combos(problem, combos, cfg, out, frame, stage=False)]


def _plan_combos(problem: Problem, combos: list[tuple[str, str]], cfg: RunConfig, out: dict[tuple[str, str], Path],
                 frame: RgbdFrame | None, stage: bool) -> list[tuple[dict, Path | None]]:
    """(row, staged recording) per combo. ``stage``: recordings go to a ``.partial-<pid>`` name
    for the caller to move into place once the row is journaled; otherwise straight into place."""
    spec = problem.scene
    try:
        gt = GroundTruthCollision(spec, problem.prompt, cfg.ground_truth, allowed=problem.allowed)
    except Exception as exc:  # noqa: BLE001 - one bad problem is a failed row, not a crash of the run
        return [(_failed(problem, p, k, exc), None) for p, k in combos]
    results = []
    robot = RobotModel(spec)
    with gt:
        try:
            if frame is None and _needs_frame(cfg):
                frame = scene_frame(spec, gt.world, rendered_depth_noise(cfg))
            laco, condition_time, screen = _condition_laco(problem, frame, cfg)
            beliefs = (frame_beliefs(cached_model(cfg.model), frame, laco.prompt)
                       if cfg.record and laco is not None else None)
        except Exception as exc:  # noqa: BLE001
            return [(_failed(problem, p, k, exc), None) for p, k in combos]
        for planner_name, kind in combos:
            if kind == "laco" and screen is not None and problem.task in PUSH_TASKS and refuses_push(screen):
                log.warning("%s %s-%s: %s", problem.problem_id, planner_name, kind, screen.refusal())
                results.append((refused_row(problem, planner_name, kind, screen), None))
                continue
            final = out[(planner_name, kind)] / f"{problem.problem_id}.rrd"
            target = partial_path(final) if stage else final
            try:
                row = _plan_one(problem, planner_name, kind, cfg, robot, gt, laco, condition_time, frame, target,
                                beliefs)
                row["unknown_names"] = list(screen.dropped) if kind == "laco" and screen is not None else []
            except Exception as exc:  # noqa: BLE001
                target.unlink(missing_ok=True)
                results.append((_failed(problem, planner_name, kind, exc), None))
                continue
            if row["recording"] is not None:
                row["recording"] = str(final)
            results.append((row, target if stage and row["recording"] is not None else None))
    return results


def _failed(problem: Problem, planner: str, kind: str, exc: BaseException) -> dict:
    log.error("%s %s-%s: %s", problem.problem_id, planner, kind, failure_reason(exc))
    return failed_row(problem.task, planner, kind, problem.problem_id, problem.seed, failure_reason(exc), "error",
                      problem)


def _needs_frame(cfg: RunConfig) -> bool:
    """A frame is read or rendered only for LACO or a recording."""
    return cfg.record or cfg.model is not None


def _condition_laco(problem: Problem, frame: RgbdFrame | None, cfg: RunConfig):
    """LACO conditioned on the scene's frame and the prompt screened for unknown names (None without a
    model), the seconds conditioning took, and the screen (None for a prompt without phrases)."""
    if cfg.model is None or frame is None:
        return None, 0.0, None
    model = cached_model(cfg.model)
    screen = screen_frame_prompt(model, frame, problem.prompt, cfg.allow_unknown)[0] if problem.prompt else None
    t0 = time.perf_counter()
    laco = LacoCollision.from_model(model, frame, problem.prompt if screen is None else screen.prompt,
                                    threshold=cfg.laco_threshold, constraint=cfg.laco_constraint)
    return laco, time.perf_counter() - t0, screen


def with_support_plane(laco, spec, cfg: RunConfig):
    """``laco`` with the measured table plane as a constraint (``RunConfig.support_plane_margin``),
    when the model measured one (an RGB-D model); ``laco`` itself otherwise."""
    if cfg.support_plane_margin is None or measured_table_height(laco) is None:
        return laco
    return WithSupportPlane.for_laco(laco, spec.robot.base_pose.matrix(),
                                     SupportPlaneConfig(margin=cfg.support_plane_margin))


def _plan_one(problem: Problem, planner_name: str, kind: str, cfg: RunConfig, robot: RobotModel,
              gt: GroundTruthCollision, laco, condition_time: float, frame: RgbdFrame | None,
              recording_path: Path, beliefs=None) -> dict:
    """Plan one combination, judge it by the ground truth, write its recording (with ``beliefs``, LACO's
    per-point beliefs on the frame, ``planning.beliefs.frame_beliefs``): the result row."""
    spec = problem.scene
    world = gt.world
    if kind == "laco":
        if laco is None:
            raise ValueError("collision function 'laco' needs --model DIR (an exported LACO model)")
        fn = with_support_plane(laco, spec, cfg)
    elif planner_name == "trajopt":
        fn = gt
    else:
        fn = GroundTruthCollision(spec, problem.prompt, replace(cfg.ground_truth, margin=cfg.sampling_margin),
                                  allowed=problem.allowed)
    try:
        calls0 = fn.calls
        planner = make_planner(planner_name, fn, robot, cfg, kind, problem.problem_id)
        result = planner.plan(problem.start, problem.goal, problem.init)
        calls = fn.calls - calls0
    finally:
        if fn is not gt and fn is not laco:
            fn.close()
    t0 = time.perf_counter()
    verdict = judge(problem, result.path, world, cfg.judge)
    judge_time = time.perf_counter() - t0
    labels = world.query(result.path)
    forbidden = np.ones(len(spec.objects), dtype=bool)
    forbidden[list(problem.allowed)] = False
    gt_flags = (labels.object_collision[:, forbidden].any(axis=1) | labels.table_collision).astype(float)
    gt_dist = np.minimum(labels.object_distance[:, forbidden].min(axis=1, initial=np.inf), labels.table_distance)
    laco_prob = laco.prob(result.path) if laco is not None else None
    recording = None
    if cfg.record:
        recording = write_recording(recording_path, problem, result, verdict,
                                    image=None if frame is None else frame.colour, world=world, robot=robot,
                                    gt_flags=gt_flags, gt_distance=gt_dist, laco_prob=laco_prob,
                                    planner=planner_name, collision=kind, beliefs=beliefs,
                                    prob_fn=laco.prob if laco is not None else None,
                                    laco_threshold=cfg.laco_threshold)
    push = verdict.push or {}
    return dict(
        problem_id=problem.problem_id, task=problem.task, planner=planner_name, collision=kind,
        seed=problem.seed, scene_id=problem.scene_id, render_split=spec.render_split, prompt=problem.prompt,
        allowed=list(problem.allowed),
        target=problem.target, n_objects=len(spec.objects), success=bool(verdict.success),
        reason=verdict.reason, status=result.status, violation=bool(verdict.violation),
        through_target=bool(verdict.through_target), planner_solved=bool(result.solved),
        plan_time=float(result.plan_time), condition_time=float(condition_time if kind == "laco" else 0.0),
        judge_time=judge_time, collision_calls=int(calls), n_solves=int(result.info.get("solves", 0)),
        motion_checks=int(result.info.get("motion_checks", 0)), n_waypoints=len(result.path),
        path_length=path_length(result.path), collision_free=bool(verdict.collision_free),
        min_forbidden_distance=float(verdict.min_forbidden_distance),
        push_displacement=float(push.get("displacement", np.nan)),
        other_contacts=list(push.get("other_contacts", [])),
        laco_prob_max=float(np.max(laco_prob)) if laco_prob is not None else float("nan"),
        recording=str(recording) if recording else None,
        path=np.asarray(result.path).tolist(), iterations=json.dumps(nan_to_null(result.iterations), default=json_default),
        refused=False, unknown_names=[])


@dataclass
class JobResult:
    """One problem, done: its rows per combo (with their staged recordings) and the problem itself."""

    task: str
    index: int
    problem: dict | None
    planned: list[tuple[str, str, dict, Path | None]]
    """(planner, collision, row, staged recording or None)."""


def solve_job(args) -> JobResult:
    """One problem of a run: ``(task, index, combos, cfg, out)`` -> its rows, recordings staged."""
    task, index, combos, cfg, out = args
    if cfg.workers > 1 or cfg.torch_threads is not None:
        import torch  # heavy: torch, only to set its threads (planning is torch-free without a model)

        torch.set_num_threads(1 if cfg.workers > 1 else cfg.torch_threads)
    gen = ProblemGenerator(task, cfg.seed, scene_source(cfg, task), cfg.problem, cfg.ground_truth)
    try:
        problem = gen.problem(index)
    except Exception as exc:  # noqa: BLE001 - a generation failure is a failed row, not a crash of the run
        log.error("%s problem %d: %s", task, index, failure_reason(exc))
        pid = problem_id(task, cfg.seed, index)
        rows = [failed_row(task, p, k, pid, cfg.seed, failure_reason(exc), "generation_error") for p, k in combos]
        if isinstance(exc, SceneUnusableError):  # drawn on a scene that could not be loaded: the row names it
            for row in rows:
                row["scene_id"] = exc.scene_id
        return JobResult(task, index, None, [(row["planner"], row["collision"], row, None) for row in rows])
    try:  # a dataset scene's recorded frame (its file may be bad)
        frame = gen.scenes.frame(problem.scene_id, depth=needs_depth(cfg)) if _needs_frame(cfg) else None
    except Exception as exc:  # noqa: BLE001
        failed = [(p, k, _failed(problem, p, k, exc), None) for p, k in combos]
        return JobResult(task, index, problem.to_dict(), failed)
    planned = _plan_combos(problem, combos, cfg, out, frame, stage=True)
    return JobResult(task, index, problem.to_dict(),
                     [(row["planner"], row["collision"], row, staged) for row, staged in planned])

