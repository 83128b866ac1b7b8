"""Running a matrix of problems: which jobs are left, the workers that solve them, the journals.

``planning.run`` (one task, planner and collision function) and ``planning.plan_eval`` (a matrix
of them, for DVC) are thin command lines over ``run_matrix``. One job is one problem, solved by
``planning.solve`` with every requested combination; jobs run in a process pool when
``workers > 1`` (each worker builds its own worlds and cvxpy subproblems; torch gets one thread
per worker). The settings are ``planning.run_config``'s, the files ``planning.results``'.

Nothing finished is lost: each problem's rows are journaled the moment it is done
(``planning.journal``) and the result files are rebuilt from the journal at the end, so a rerun
after a kill plans only what is missing. A problem that raises is a failed row (its ``reason``
is the exception's type and message), not the end of the run; so is one drawn on a dataset scene
that could not be loaded (``planning.scenes.UnusableScene``, one warning line per scene when the
run starts). Only what no problem could use (a dataset with no usable scene) is refused.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from lapp_data.cli import UserInputError
from planning.journal import Journal, lock_output
from planning.problems import TASKS
from planning.results import write_combo_outputs
from planning.run_config import COLLISIONS, PLANNERS, RunConfig, config_key
from planning.scenes import SceneSourceError
from planning.solve import cached_model, scene_source, solve_job

log = logging.getLogger(__name__)


class PlanningInputError(UserInputError):
    """A task, planner, collision function, model or scene folder that a run cannot use."""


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
        cached_model(cfg.model)  # a broken export is a ModelLoadError now, not a failed row per problem
    if cfg.scenes is not None:
        try:
            source = scene_source(cfg)
        except SceneSourceError as exc:  # names its flag already
            raise PlanningInputError(str(exc)) from exc
        except ValueError as exc:
            if isinstance(exc, UserInputError):
                raise
            raise PlanningInputError(f"--scenes {cfg.scenes}: {exc}") from exc
        for scene_id, why in source.unusable():  # the run goes on: their problems are generation_error rows
            log.warning("scene %s cannot be used, its problems will fail: %s", scene_id, why)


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
            rows += write_combo_outputs(journal, cfg, task, planner, kind, flat)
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
    if cfg.workers > 1 and len(jobs) > 1:
        tqdm.set_lock(threading.RLock())  # tqdm's default multiprocessing lock leaks a semaphore here

        with mp.get_context("spawn").Pool(min(cfg.workers, len(jobs))) as pool:
            yield from tqdm(pool.imap_unordered(solve_job, jobs), total=len(jobs), desc="planning", unit="problem")
    else:
        for job in tqdm(jobs, desc="planning", unit="problem"):
            yield solve_job(job)

