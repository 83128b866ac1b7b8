"""Solving problems end to end: generate, plan, judge by the ground truth, record, summarise.

``planning.run`` (one task, planner and collision function) and ``planning.plan_eval`` (a matrix
of them, for DVC) are thin command lines over ``run_matrix``. One job is one problem: it is
generated once and planned by every requested (planner, collision function) pair, so pairs are
compared on identical problems. Jobs run in a process pool when ``workers > 1`` (each worker
builds its own worlds and cvxpy subproblems; torch gets one thread per worker).

Nothing finished is lost: each problem's rows are journaled the moment it is done
(``planning.journal``) and the result files are rebuilt from the journal at the end, so a rerun
after a kill plans only what is missing. A problem that raises is a failed row (its ``reason``
is the exception's type and message), not the end of the run.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.files import partial_path, sha256_file, write_bytes_atomic, write_text_atomic
from lapp_sim.ompl_space import OMPL_PLANNERS
from planning.collision import LACO_CONSTRAINTS, GroundTruthCollision, GroundTruthConfig, LacoCollision, scene_image
from planning.evaluate import JudgeConfig, judge
from planning.journal import Journal, json_default, lock_output
from planning.ompl_planner import OmplPlanner, OmplPlannerConfig
from planning.path import path_length
from planning.problems import (
    TASKS,
    Problem,
    ProblemConfig,
    ProblemGenerator,
    ProblemScenes,
    problem_id,
    scenes_from_shards,
)
from planning.robot import RobotModel
from planning.trajopt import TrajOpt, TrajOptConfig
from planning.types import check_field

log = logging.getLogger(__name__)

PLANNERS = ("trajopt", *OMPL_PLANNERS)
COLLISIONS = ("ground_truth", "laco")

PAPER_SUCCESS = {"reach_nolang": "7/10", "reach_1lang": "8/10", "push_1lang": "9/10"}
"""LAPP-TrajOpt with LACO in the paper (table "success rates of LAPP-TrajOpt")."""


class PlanningInputError(UserInputError):
    """A task, planner, collision function, model or scene folder that a run cannot use."""


RESUME_NEUTRAL_FIELDS = ("problems", "workers")
"""``RunConfig`` fields that cannot change any problem's row: a rerun that changes only these
keeps the finished rows (more problems plan only the new ones, fewer keep the first ones)."""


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
    sampling: OmplPlannerConfig = field(default_factory=OmplPlannerConfig)
    """The sampling planners' settings (``rrtconnect``, ``rrtstar``; the planner is the run's)."""
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    sampling_margin: float = 0.01
    """Ground-truth ``margin`` (m) for sampling planners: clear between their motion checks."""
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    judge: JudgeConfig = field(default_factory=JudgeConfig)

    def __post_init__(self) -> None:
        """The run's own ranges (the nested configs check theirs): one rule for code, files and flags."""
        check_field(self.seed >= 0, "seed", "must be >= 0", self.seed)
        check_field(self.problems >= 1, "problems", "must be >= 1 (problems per task)", self.problems)
        check_field(self.workers >= 1, "workers", "must be >= 1", self.workers)
        check_field(self.torch_threads is None or self.torch_threads >= 1, "torch_threads",
                    "must be >= 1, or null for torch's default", self.torch_threads)
        check_field(self.laco_constraint in LACO_CONSTRAINTS, "laco_constraint",
                    f"must be one of {', '.join(LACO_CONSTRAINTS)}", self.laco_constraint)
        check_field(0 < self.laco_threshold < 1, "laco_threshold", "must lie in (0, 1)", self.laco_threshold)
        check_field(self.sampling_margin >= 0, "sampling_margin", "must be >= 0 (m)", self.sampling_margin)


def config_dict(cfg: RunConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg), default=str))


def config_key(cfg: RunConfig, task: str, planner: str, collision: str) -> str:
    """What a result row depends on, hashed: every setting but ``RESUME_NEUTRAL_FIELDS``, the combo,
    and the contents (not just the paths) of the model and the scene shards."""
    settings = {k: v for k, v in config_dict(cfg).items() if k not in RESUME_NEUTRAL_FIELDS}
    data = dict(settings=settings, task=task, planner=planner, collision=collision,
                model=_file_digest(Path(cfg.model) / "config.json") if cfg.model else None,
                scenes=_file_digest(Path(cfg.scenes) / "manifest.json") if cfg.scenes else None)  # the card lists every shard's sha256
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:KEY_HEX_DIGITS]


KEY_HEX_DIGITS = 16


def _file_digest(path: Path) -> str | None:
    return sha256_file(path) if path.is_file() else None


# -- one job ------------------------------------------------------------------------------------

_CACHE: dict = {}


def _scene_source(cfg: RunConfig) -> ProblemScenes:
    key = ("scenes", cfg.scenes)
    if key not in _CACHE:
        _CACHE[key] = (ProblemScenes(scenes_from_shards(cfg.scenes), shard_dir=cfg.scenes) if cfg.scenes
                       else ProblemScenes())
    return _CACHE[key]


def _model(path: str):
    key = ("model", path)
    if key not in _CACHE:
        from lapp_model.export import load

        _CACHE[key] = load(path)
    return _CACHE[key]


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
        scene_id=problem.scene_id if problem else "", prompt=problem.prompt if problem else "",
        allowed=list(problem.allowed) if problem else [], target=problem.target if problem else -1,
        n_objects=len(problem.scene.objects) if problem else 0, success=False, reason=reason, status=status,
        planner_solved=False, plan_time=nan, condition_time=nan, judge_time=nan, collision_calls=0, n_solves=0,
        motion_checks=0, n_waypoints=0, path_length=nan, collision_free=False, min_forbidden_distance=nan,
        push_displacement=nan, other_contacts=[], laco_prob_max=nan, recording=None, path=[], iterations="[]")


def solve_problem(problem: Problem, combos: list[tuple[str, str]], cfg: RunConfig, out: dict[tuple[str, str], Path],
                  image: np.ndarray | None = None) -> list[dict]:
    """Plan ``problem`` with every (planner, collision) in ``combos``; judge; record; result rows.

    ``image``: the scene's camera image for LACO (a dataset scene's recorded frame); None renders it.
    A combination that raises gives a failed row (``failed_row``), not an exception.
    """
    return [row for row, _ in _plan_combos(problem, combos, cfg, out, image, stage=False)]


def _plan_combos(problem: Problem, combos: list[tuple[str, str]], cfg: RunConfig, out: dict[tuple[str, str], Path],
                 image: np.ndarray | None, stage: bool) -> list[tuple[dict, Path | None]]:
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
            image = scene_image(spec, gt.world) if image is None and (cfg.record or cfg.model is not None) else image
            laco, condition_time = _condition_laco(problem, image, cfg)
        except Exception as exc:  # noqa: BLE001
            return [(_failed(problem, p, k, exc), None) for p, k in combos]
        for planner_name, kind in combos:
            final = out[(planner_name, kind)] / f"{problem.problem_id}.rrd"
            target = partial_path(final) if stage else final
            try:
                row = _plan_one(problem, planner_name, kind, cfg, robot, gt, laco, condition_time, image, target)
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


def _condition_laco(problem: Problem, image: np.ndarray | None, cfg: RunConfig):
    """LACO conditioned on the scene and prompt (None without a model) and the seconds it took."""
    if cfg.model is None or image is None:
        return None, 0.0
    t0 = time.perf_counter()
    laco = LacoCollision.from_model(_model(cfg.model), image, problem.prompt, threshold=cfg.laco_threshold,
                                    constraint=cfg.laco_constraint)
    return laco, time.perf_counter() - t0


def _plan_one(problem: Problem, planner_name: str, kind: str, cfg: RunConfig, robot: RobotModel,
              gt: GroundTruthCollision, laco, condition_time: float, image: np.ndarray | None,
              recording_path: Path) -> dict:
    """Plan one combination, judge it by the ground truth, write its recording: the result row."""
    spec = problem.scene
    world = gt.world
    if kind == "laco":
        if laco is None:
            raise ValueError("collision function 'laco' needs --model DIR (an exported LACO model)")
        fn = laco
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
        from planning.recording import write_recording

        recording = write_recording(recording_path, problem, result, verdict, image=image, world=world, robot=robot,
                                    gt_flags=gt_flags, gt_distance=gt_dist, laco_prob=laco_prob,
                                    planner=planner_name, collision=kind)
    push = verdict.push or {}
    return dict(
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
        path=np.asarray(result.path).tolist(), iterations=json.dumps(_finite(result.iterations), default=json_default))


@dataclass
class JobResult:
    """One problem, done: its rows per combo (with their staged recordings) and the problem itself."""

    task: str
    index: int
    problem: dict | None
    planned: list[tuple[str, str, dict, Path | None]]
    """(planner, collision, row, staged recording or None)."""


def _job(args) -> JobResult:
    task, index, combos, cfg, out = args
    if cfg.workers > 1 or cfg.torch_threads is not None:
        import torch

        torch.set_num_threads(1 if cfg.workers > 1 else cfg.torch_threads)
    gen = ProblemGenerator(task, cfg.seed, _scene_source(cfg), cfg.problem, cfg.ground_truth)
    try:
        problem = gen.problem(index)
    except Exception as exc:  # noqa: BLE001 - a generation failure is a failed row, not a crash of the run
        log.error("%s problem %d: %s", task, index, failure_reason(exc))
        pid = problem_id(task, cfg.seed, index)
        return JobResult(task, index, None, [(p, k, failed_row(task, p, k, pid, cfg.seed, failure_reason(exc),
                                                              "generation_error"), None) for p, k in combos])
    try:
        image = gen.scenes.image(problem.scene_id)  # a dataset scene's recorded frame (its file may be bad)
    except Exception as exc:  # noqa: BLE001
        failed = [(p, k, _failed(problem, p, k, exc), None) for p, k in combos]
        return JobResult(task, index, problem.to_dict(), failed)
    planned = _plan_combos(problem, combos, cfg, out, image, stage=True)
    return JobResult(task, index, problem.to_dict(),
                     [(row["planner"], row["collision"], row, staged) for row, staged in planned])


# -- many jobs ----------------------------------------------------------------------------------

def combo_dir(out: Path, task: str, planner: str, collision: str, flat: bool) -> Path:
    return out if flat else out / f"{task}-{planner}-{collision}"


def check_run(tasks: list[str], combos: list[tuple[str, str]], cfg: RunConfig) -> None:
    """Refuse what no problem could use, before any file is touched: one clear error, not N failed rows."""
    for task in tasks:
        if task not in TASKS:
            raise PlanningInputError(f"--task {task!r}: expected one of {', '.join(TASKS)}")
    for planner, kind in combos:
        if planner not in PLANNERS:
            raise PlanningInputError(f"--planner {planner!r}: expected one of {', '.join(PLANNERS)}")
        if kind not in COLLISIONS:
            raise PlanningInputError(f"--collision {kind!r}: expected one of {', '.join(COLLISIONS)}")
        if kind == "laco" and cfg.model is None:
            raise PlanningInputError("--collision laco needs --model DIR (an exported LACO model, see `python -m "
                                     "lapp_model export`)")
    if cfg.model is not None:
        if not (Path(cfg.model) / "config.json").exists():
            raise PlanningInputError(f"--model {cfg.model}: no config.json there (not an exported LACO model)")
        _model(cfg.model)  # a broken export is a ModelLoadError now, not a failed row per problem
    if cfg.scenes is not None:
        try:
            _scene_source(cfg)
        except ValueError as exc:
            if isinstance(exc, UserInputError):
                raise
            raise PlanningInputError(f"--scenes {cfg.scenes}: {exc}") from exc


def run_matrix(tasks: list[str], combos: list[tuple[str, str]], cfg: RunConfig, out: Path,
               flat: bool = False, caller_outputs: Sequence[Path] = ()) -> list[dict]:
    """Solve ``cfg.problems`` problems per task with every combo; write results, summaries, recordings.

    ``flat``: one task and combo, everything directly in ``out`` (``planning.run``'s layout);
    otherwise one sub-directory ``<task>-<planner>-<collision>`` per combination, and those of
    combinations this run does not plan are retired (their journals, results and recordings
    removed). Each problem's row is journaled as it finishes and a rerun resumes
    (``planning.journal``); one run at a time per ``out``. ``caller_outputs``: files the caller
    rebuilds from the rows afterwards (``plan_eval``'s metrics), removed when the run starts so a
    killed run leaves none of the previous run's.
    """
    out = Path(out)
    check_run(tasks, combos, cfg)
    out.mkdir(parents=True, exist_ok=True)
    with lock_output(out):
        for path in caller_outputs:
            Path(path).unlink(missing_ok=True)
        if not flat:
            _retire_other_combos(out, {(t, p, k) for t in tasks for p, k in combos})
        journals = _open_journals(tasks, combos, cfg, out, flat)
        jobs = _pending_jobs(tasks, combos, cfg, out, flat, journals)
        t0 = time.perf_counter()
        for done in _finished_jobs(jobs, cfg):
            for planner, kind, row, staged in done.planned:
                journals[(done.task, planner, kind)].append(done.index, row, done.problem, staged)
        log.info("planned %d problems (%d kept from an earlier run) in %.1f s", len(jobs),
                 len(tasks) * cfg.problems - len(jobs), time.perf_counter() - t0)
        rows: list[dict] = []
        for (task, planner, kind), journal in journals.items():
            rows += _write_outputs(journal, cfg, task, planner, kind, flat)
    return rows


def _retire_other_combos(out: Path, planned: set[tuple[str, str, str]]) -> None:
    """Empty the ``<task>-<planner>-<collision>`` folders of combinations not in ``planned``.

    Only what this tool wrote goes (``Journal.resume`` with nothing to keep); a folder is removed
    only when that leaves it empty.
    """
    for d in sorted(p for p in out.iterdir() if p.is_dir()):
        parts = tuple(d.name.split("-"))
        if len(parts) != 3 or parts in planned or parts[0] not in TASKS or parts[1] not in PLANNERS \
                or parts[2] not in COLLISIONS:
            continue
        Journal(d, key="").resume(range(0), record=False)
        if not any(d.iterdir()):
            d.rmdir()


def _open_journals(tasks, combos, cfg: RunConfig, out: Path, flat: bool) -> dict[tuple[str, str, str], Journal]:
    journals = {}
    for task in tasks:
        for planner, kind in combos:
            d = combo_dir(out, task, planner, kind, flat)
            d.mkdir(parents=True, exist_ok=True)
            journal = Journal(d, config_key(cfg, task, planner, kind))
            journal.resume(range(cfg.problems), cfg.record)
            journals[(task, planner, kind)] = journal
    return journals


def _pending_jobs(tasks, combos, cfg: RunConfig, out: Path, flat: bool, journals) -> list[tuple]:
    """One job per problem that some combo has no kept row for, planning only those combos."""
    jobs = []
    for task in tasks:
        dirs = {(p, k): combo_dir(out, task, p, k, flat) for p, k in combos}
        for index in range(cfg.problems):
            missing = [(p, k) for p, k in combos if index not in journals[(task, p, k)].kept]
            if missing:
                jobs.append((task, index, missing, cfg, dirs))
    return jobs


def _finished_jobs(jobs: list[tuple], cfg: RunConfig):
    """Each job's result as soon as it is done (in any order with several workers)."""
    from tqdm import tqdm

    if cfg.workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        import threading

        tqdm.set_lock(threading.RLock())  # tqdm's default multiprocessing lock leaks a semaphore here

        with mp.get_context("spawn").Pool(min(cfg.workers, len(jobs))) as pool:
            yield from tqdm(pool.imap_unordered(_job, jobs), total=len(jobs), desc="planning", unit="problem")
    else:
        for job in tqdm(jobs, desc="planning", unit="problem"):
            yield _job(job)


def _write_outputs(journal: Journal, cfg: RunConfig, task: str, planner: str, kind: str, flat: bool) -> list[dict]:
    """Results, summary, table and config of one combo, rebuilt from its journal."""
    d = journal.folder
    entries = journal.entries()
    rows = [e.row for e in entries]
    write_results(d, rows)
    summary = summarise(rows, task, planner, kind)
    summary["generation_errors"] = [dict(task=task, index=e.index, error=e.row["reason"]) for e in entries
                                    if e.row["status"] == "generation_error"]
    _write_json(d / "summary.json", summary)
    write_text_atomic(d / "success_table.md", success_table([summary]))
    _write_json(d / "config.json", dict(run=config_dict(cfg), task=task, planner=planner, collision=kind,
                                        key=journal.key, versions=versions()))
    if flat:
        _write_json(d / "problems.json", [e.problem for e in entries if e.problem is not None])
    return rows


def write_results(d: Path, rows: list[dict]) -> None:
    """``results.parquet`` (with the paths and iteration logs) and ``results.json`` (the same rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    d.mkdir(parents=True, exist_ok=True)
    _write_json(d / "results.json", rows)
    if rows:
        sink = pa.BufferOutputStream()
        pq.write_table(pa.Table.from_pylist(rows), sink, compression="zstd")
        write_bytes_atomic(d / "results.parquet", sink.getvalue().to_pybytes())


def summarise(rows: list[dict], task: str, planner: str, collision: str) -> dict:
    n = len(rows)
    ok = sum(r["success"] for r in rows)
    times = _finite_times([r["plan_time"] for r in rows])  # a failed row (an exception) has no plan time
    conditioning = _finite_times([r["condition_time"] for r in rows])
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return dict(task=task, planner=planner, collision=collision, problems=n, successes=int(ok),
                success_rate=float(ok / n) if n else float("nan"),
                planner_solved_rate=float(np.mean([r["planner_solved"] for r in rows])) if n else float("nan"),
                median_plan_time=float(np.median(times)) if len(times) else float("nan"),
                mean_plan_time=float(times.mean()) if len(times) else float("nan"),
                p90_plan_time=float(np.percentile(times, 90)) if len(times) else float("nan"),
                max_plan_time=float(times.max()) if len(times) else float("nan"),
                median_condition_time=float(np.median(conditioning)) if len(conditioning) else float("nan"),
                failures=reasons, paper_laco_trajopt=PAPER_SUCCESS.get(task))


def _finite_times(values: list) -> np.ndarray:
    times = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    return times[np.isfinite(times)]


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
    """Strict JSON (NaN becomes null), replaced in one rename."""
    write_text_atomic(path, json.dumps(_finite(data), indent=2, default=json_default, allow_nan=False) + "\n")
