"""Solving problems end to end: generate, plan, judge by the ground truth, record, summarise.

``planning.run`` (one task, planner and collision function) and ``planning.plan_eval`` (a matrix
of them, for DVC) are thin command lines over ``run_matrix``. One job is one problem: it is
generated once and planned by every requested (planner, collision function) pair, so pairs are
compared on identical problems. Jobs run in a process pool when ``workers > 1`` (each worker
builds its own worlds and cvxpy subproblems; torch gets one thread per worker).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from planning.collision import GroundTruthCollision, GroundTruthConfig, LacoCollision, scene_image
from planning.evaluate import JudgeConfig, judge
from planning.path import path_length
from planning.problems import TASKS, Problem, ProblemConfig, ProblemGenerator, SceneSource, scenes_from_shards
from planning.robot import RobotModel
from planning.sampling import SamplingConfig, SamplingPlanner
from planning.trajopt import TrajOpt, TrajOptConfig

log = logging.getLogger(__name__)

PLANNERS = ("trajopt", "rrtconnect", "rrtstar")
COLLISIONS = ("ground_truth", "laco")

PAPER_SUCCESS = {"reach_nolang": "7/10", "reach_1lang": "8/10", "push_1lang": "9/10"}
"""LAPP-TrajOpt with LACO in the paper (table "success rates of LAPP-TrajOpt")."""


@dataclass(frozen=True)
class RunConfig:
    seed: int = 0
    problems: int = 10
    scenes: str | None = None
    """Shard directory whose test-split scenes are used; None = fresh held-out-class scenes."""
    model: str | None = None
    """Exported LACO model directory (``lapp_model.load``): needed for ``laco``; with the ground
    truth it only adds LACO's per-waypoint probability to the recordings."""
    record: bool = True
    workers: int = 1
    torch_threads: int | None = 1
    """Threads for LACO's forward/backward (None = torch's default). One by default: LACO's calls
    are many and small, and with two OpenMP threads on a busy 2-core machine each op waits for a
    descheduled thread (measured 150x slower under a concurrent training job)."""
    trajopt: TrajOptConfig = field(default_factory=TrajOptConfig)
    laco_trajopt: TrajOptConfig | None = None
    """TrajOpt settings with LACO (None = ``trajopt``)."""
    laco_constraint: str = "prob"
    laco_threshold: float = 0.5
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    sampling_margin: float = 0.01
    """Ground-truth ``margin`` (m) for sampling planners: clear between their motion checks."""
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    judge: JudgeConfig = field(default_factory=JudgeConfig)


def config_dict(cfg: RunConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg), default=str))


# -- one job ------------------------------------------------------------------------------------

_CACHE: dict = {}


def _scene_source(cfg: RunConfig) -> SceneSource:
    key = ("scenes", cfg.scenes)
    if key not in _CACHE:
        _CACHE[key] = SceneSource(scenes_from_shards(cfg.scenes), shard_dir=cfg.scenes) if cfg.scenes else SceneSource()
    return _CACHE[key]


def _model(path: str):
    key = ("model", path)
    if key not in _CACHE:
        from lapp_model.export import load

        _CACHE[key] = load(path)
    return _CACHE[key]


def make_planner(name: str, collision, robot: RobotModel, cfg: RunConfig, kind: str):
    if name == "trajopt":
        tcfg = cfg.laco_trajopt if (kind == "laco" and cfg.laco_trajopt is not None) else cfg.trajopt
        return TrajOpt(collision, robot, tcfg)
    if name in ("rrtconnect", "rrtstar"):
        return SamplingPlanner(collision, robot, replace(cfg.sampling, planner=name, seed=cfg.seed))
    raise ValueError(f"planner {name!r}: expected one of {', '.join(PLANNERS)}")


def solve_problem(problem: Problem, combos: list[tuple[str, str]], cfg: RunConfig, out: dict[tuple[str, str], Path],
                  image: np.ndarray | None = None) -> list[dict]:
    """Plan ``problem`` with every (planner, collision) in ``combos``; judge; record; result rows.

    ``image``: the scene's camera image for LACO (a dataset scene's recorded frame); None renders it.
    """
    rows = []
    spec = problem.scene
    gt_cfg = cfg.ground_truth
    robot = RobotModel(spec)
    with GroundTruthCollision(spec, problem.prompt, gt_cfg, allowed=problem.allowed) as gt:
        world = gt.world
        need_image = cfg.record or cfg.model is not None
        if image is None and need_image:
            image = scene_image(spec, world)
        laco = None
        condition_time = 0.0
        if cfg.model is not None and image is not None:
            t0 = time.perf_counter()
            laco = LacoCollision.from_model(_model(cfg.model), image, problem.prompt, threshold=cfg.laco_threshold,
                                            constraint=cfg.laco_constraint)
            condition_time = time.perf_counter() - t0
        for planner_name, kind in combos:
            if kind == "laco":
                if laco is None:
                    raise ValueError("collision function 'laco' needs --model DIR (an exported LACO model)")
                fn = laco
            elif planner_name == "trajopt":
                fn = gt
            else:
                fn = GroundTruthCollision(spec, problem.prompt, replace(gt_cfg, margin=cfg.sampling_margin),
                                          allowed=problem.allowed)
            calls0 = fn.calls
            planner = make_planner(planner_name, fn, robot, cfg, kind)
            result = planner.plan(problem.start, problem.goal, problem.init)
            calls = fn.calls - calls0
            if fn is not gt and fn is not laco:
                fn.close()
            t0 = time.perf_counter()
            verdict = judge(problem, result.path, world, cfg.judge)
            judge_time = time.perf_counter() - t0
            labels = world.query(result.path)
            forbidden = np.ones(len(spec.objects), dtype=bool)
            forbidden[list(problem.allowed)] = False
            gt_flags = (labels.object_collision[:, forbidden].any(axis=1) | labels.table_collision).astype(float)
            gt_dist = np.minimum(labels.object_distance[:, forbidden].min(axis=1, initial=np.inf),
                                 labels.table_distance)
            laco_prob = laco.prob(result.path) if laco is not None else None
            recording = None
            if cfg.record:
                from planning.recording import write_recording

                recording = write_recording(out[(planner_name, kind)] / f"{problem.problem_id}.rrd", problem, result,
                                            verdict, image=image, world=world, robot=robot, gt_flags=gt_flags,
                                            gt_distance=gt_dist, laco_prob=laco_prob, planner=planner_name,
                                            collision=kind)
            push = verdict.push or {}
            rows.append(dict(
                problem_id=problem.problem_id, task=problem.task, planner=planner_name, collision=kind,
                seed=problem.seed, scene_id=problem.scene_id, prompt=problem.prompt, allowed=list(problem.allowed),
                target=problem.target, n_objects=len(spec.objects), success=bool(verdict.success),
                reason=verdict.reason, status=result.status, planner_solved=bool(result.solved),
                plan_time=float(result.plan_time), condition_time=float(condition_time if kind == "laco" else 0.0),
                judge_time=judge_time, collision_calls=int(calls), n_solves=int(result.info.get("solves", 0)),
                motion_checks=int(result.info.get("motion_checks", 0)), n_waypoints=len(result.path),
                path_length=path_length(result.path), collision_free=bool(verdict.collision_free),
                min_forbidden_distance=float(verdict.min_forbidden_distance),
                push_displacement=float(push.get("displacement", np.nan)),
                other_contacts=list(push.get("other_contacts", [])),
                laco_prob_max=float(np.max(laco_prob)) if laco_prob is not None else float("nan"),
                recording=str(recording) if recording else None,
                path=np.asarray(result.path).tolist(), iterations=json.dumps(_finite(result.iterations), default=_json_default)))
    return rows


def _job(args) -> tuple[list[dict], dict | None]:
    task, index, combos, cfg, out = args
    if cfg.workers > 1 or cfg.torch_threads is not None:
        import torch

        torch.set_num_threads(1 if cfg.workers > 1 else cfg.torch_threads)
    gen = ProblemGenerator(task, cfg.seed, _scene_source(cfg), cfg.problem, cfg.ground_truth)
    try:
        problem = gen.problem(index)
    except Exception as exc:  # noqa: BLE001 - a generation failure is a result, not a crash of the run
        log.error("%s problem %d: %s", task, index, exc)
        return [], dict(task=task, index=index, error=str(exc))
    image = gen.scenes.image(problem.scene_id)
    return solve_problem(problem, combos, cfg, out, image=image), problem.to_dict()


# -- many jobs ----------------------------------------------------------------------------------

def combo_dir(out: Path, task: str, planner: str, collision: str, flat: bool) -> Path:
    return out if flat else out / f"{task}-{planner}-{collision}"


def run_matrix(tasks: list[str], combos: list[tuple[str, str]], cfg: RunConfig, out: Path,
               flat: bool = False) -> list[dict]:
    """Solve ``cfg.problems`` problems per task with every combo; write results, summaries, recordings.

    ``flat``: one task and combo, everything directly in ``out`` (``planning.run``'s layout);
    otherwise one sub-directory ``<task>-<planner>-<collision>`` per combination.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        if task not in TASKS:
            raise SystemExit(f"--task {task!r}: expected one of {', '.join(TASKS)}")
    for planner, kind in combos:
        if planner not in PLANNERS:
            raise SystemExit(f"--planner {planner!r}: expected one of {', '.join(PLANNERS)}")
        if kind not in COLLISIONS:
            raise SystemExit(f"--collision {kind!r}: expected one of {', '.join(COLLISIONS)}")
        if kind == "laco" and cfg.model is None:
            raise SystemExit("--collision laco needs --model DIR (an exported LACO model, see `python -m lapp_model "
                             "export`)")
    if cfg.model is not None and not (Path(cfg.model) / "config.json").exists():
        raise SystemExit(f"--model {cfg.model}: no config.json there (not an exported LACO model)")
    if cfg.scenes is not None:
        try:
            scenes_from_shards(cfg.scenes)  # fail early on a bad directory
        except (OSError, ValueError) as exc:
            raise SystemExit(str(exc)) from exc
    jobs = []
    for task in tasks:
        dirs = {(p, k): combo_dir(out, task, p, k, flat) for p, k in combos}
        for d in dirs.values():
            d.mkdir(parents=True, exist_ok=True)
        jobs += [(task, i, combos, cfg, dirs) for i in range(cfg.problems)]
    rows: list[dict] = []
    problems: list[dict] = []
    errors: list[dict] = []
    t0 = time.perf_counter()
    if cfg.workers > 1:
        import multiprocessing as mp
        import threading

        tqdm.set_lock(threading.RLock())  # tqdm's default multiprocessing lock leaks a semaphore here

        with mp.get_context("spawn").Pool(cfg.workers) as pool:
            results = list(tqdm(pool.imap(_job, jobs), total=len(jobs), desc="planning", unit="problem"))
    else:
        results = [_job(j) for j in tqdm(jobs, desc="planning", unit="problem")]
    for job_rows, problem in results:
        rows += job_rows
        if problem is not None and "error" in problem:
            errors.append(problem)
        elif problem is not None:
            problems.append(problem)
    wall = time.perf_counter() - t0
    for task in tasks:
        for planner, kind in combos:
            d = combo_dir(out, task, planner, kind, flat)
            sel = [r for r in rows if r["task"] == task and r["planner"] == planner and r["collision"] == kind]
            write_results(d, sel)
            summary = summarise(sel, task, planner, kind)
            summary["generation_errors"] = [e for e in errors if e["task"] == task]
            _write_json(d / "summary.json", summary)
            (d / "success_table.md").write_text(success_table([summary]))
            _write_json(d / "config.json", dict(run=config_dict(cfg), task=task, planner=planner, collision=kind,
                                                versions=versions()))
            if flat:
                _write_json(d / "problems.json", [p for p in problems if p["task"] == task])
    log.info("planned %d problems x %d combos in %.1f s", len(problems), len(combos), wall)
    return rows


def write_results(d: Path, rows: list[dict]) -> None:
    """``results.parquet`` (with the paths and iteration logs) and ``results.json`` (the same rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    d.mkdir(parents=True, exist_ok=True)
    _write_json(d / "results.json", rows)
    if rows:
        table = pa.Table.from_pylist(rows)
        tmp = d / f".results.parquet.{os.getpid()}.tmp"
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, d / "results.parquet")


def summarise(rows: list[dict], task: str, planner: str, collision: str) -> dict:
    n = len(rows)
    ok = sum(r["success"] for r in rows)
    times = np.array([r["plan_time"] for r in rows]) if rows else np.zeros(0)
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return dict(task=task, planner=planner, collision=collision, problems=n, successes=int(ok),
                success_rate=float(ok / n) if n else float("nan"),
                planner_solved_rate=float(np.mean([r["planner_solved"] for r in rows])) if n else float("nan"),
                median_plan_time=float(np.median(times)) if n else float("nan"),
                mean_plan_time=float(times.mean()) if n else float("nan"),
                p90_plan_time=float(np.percentile(times, 90)) if n else float("nan"),
                max_plan_time=float(times.max()) if n else float("nan"),
                median_condition_time=float(np.median([r["condition_time"] for r in rows])) if n else float("nan"),
                failures=reasons, paper_laco_trajopt=PAPER_SUCCESS.get(task))


def success_table(summaries: list[dict]) -> str:
    lines = ["| task | planner | collision | success | rate | median plan time (s) | p90 (s) | paper (LACO, TrajOpt) |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        lines.append(f"| {s['task']} | {s['planner']} | {s['collision']} | {s['successes']}/{s['problems']} | "
                     f"{s['success_rate']:.0%} | {s['median_plan_time']:.3f} | {s['p90_plan_time']:.3f} | "
                     f"{s['paper_laco_trajopt']} |")
    return "\n".join(lines) + "\n"


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("cvxpy", "ecos", "rerun-sdk", "ompl", "pybullet", "torch", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def _finite(o):
    """NaN/inf -> None, recursively: the files stay strict JSON (DVC reads the metrics)."""
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(_finite(data), indent=2, default=_json_default, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
