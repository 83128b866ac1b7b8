"""``python -m planning.plan_eval``: the planning evaluation matrix, for the DVC stage ``plan_eval``.

    python -m planning.plan_eval --problems 10 --seed 0 --workers 2 --out outputs/plan_eval \
        [--model models/laco_rgb_quick] [--scenes datasets/shards]

Every task (``reach_nolang``, ``reach_1lang``, ``push_1lang`` and the wrong-prompt control
``reach_1lang_wrong``) is planned by every combination of ``--planners`` (default
``trajopt,rrtconnect``) with the ground truth, and with LAPP-TrajOpt on LACO when ``--model`` is
given (an RGB or an RGB-D model), on the same seeded problems. Writes ``<out>/metrics.json`` (per
task and combination: success rate, violation rate, the share of plans accepted through the
target, which for ``reach_1lang_wrong`` is the wrong-prompt control; with ``--metrics FILE`` the
headline ones also go to FILE, the DVC metrics), ``<out>/success_table.md`` and one
``planning.run``-style directory per combination, ``<out>/<task>-<planner>-<collision>/`` (results,
summary, config and the Rerun recordings). Plan times and the run's wall time go to
``<out>/metrics.run.json`` and each combination's ``timings.run.json``: run records, which DVC does
not hash, so the hashed outputs of one commit and seed are the same bytes on every machine.

Reruns resume like ``planning.run``: each combination keeps its finished rows of the same
settings and plans the rest; the folders of combinations no longer asked for are emptied of what
this tool wrote there, and the metrics exist only once a run has finished.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.cli import setup_logging, user_errors
from lapp_data.files import run_record_path, write_text_atomic
from planning.problems import TASKS
from planning.results import split_times, success_table, summarise, versions, write_json_strict
from planning.run import add_common_arguments, config_from_args, tasks_help
from planning.run_config import PLANNERS
from planning.runner import run_matrix

DESCRIPTION = ("The planning evaluation matrix (the DVC stage plan_eval): every task planned by every planner with "
               "the ground truth, and with LACO given --model, on the same seeded problems; writes metrics, a "
               "success table and, per combination, a folder as planning.run writes it to --out.")
"""``plan_eval``'s description in ``--help`` (plain text: the module docstring is reStructuredText)."""


METRIC_FIELDS = ("problems", "successes", "success_rate", "refusals", "failed", "plans", "violations", "violation_rate",
                 "accepted_violation_rate", "accepted_through_target_rate", "planner_solved_rate")
"""``<out>/metrics.json`` per task and combination. The plan times (``planning.results.TIME_FIGURES``)
and the run's wall time go to ``<out>/metrics.run.json``: they change with the machine, so DVC does
not hash them."""

HEADLINE_FIELDS = ("problems", "successes", "refusals", "accepted_violation_rate")
"""What ``--metrics`` keeps per task and combination (``dvc metrics show`` compares these across
experiments; the other rates stay in ``<out>/metrics.json``, the plan times in ``<out>/metrics.run.json``)."""


def headline_metrics(metrics: dict) -> dict:
    """The figures worth comparing across runs: per task and combination the successes out of the
    problems and the share of accepted plans that collide (a wrong-prompt task also the share that
    went through its target), and the problem count and seed."""
    out = {}
    for task, combos in metrics.items():
        if not isinstance(combos, dict):
            continue
        fields = HEADLINE_FIELDS + (("accepted_through_target_rate",) if task.endswith("_wrong") else ())
        out[task] = {combo: {key: m[key] for key in fields} for combo, m in combos.items()}
    return {**out, "problems_per_task": metrics["problems_per_task"], "seed": metrics["seed"]}


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m planning.plan_eval", description=DESCRIPTION)
    parser.add_argument("--tasks", default=",".join(TASKS),
                        help=f"comma-separated tasks (default: all): {tasks_help()}")
    parser.add_argument("--planners", default="trajopt,rrtconnect",
                        help=f"comma-separated planners with the ground truth (from {', '.join(PLANNERS)}; "
                             "default trajopt,rrtconnect)")
    parser.add_argument("--laco-planners", default="trajopt",
                        help="comma-separated planners with LACO (only with --model; default trajopt)")
    parser.add_argument("--metrics", type=Path, default=None, help="also write the headline figures (per task and combination: successes, problems, accepted violation rate) to this JSON, the DVC metrics; <out>/metrics.json always holds every figure")
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.verbose, level=logging.WARNING, verbose_level=logging.INFO, timestamps=False)
    cfg = config_from_args(args)
    tasks = [t for t in args.tasks.split(",") if t]
    combos = [(p, "ground_truth") for p in args.planners.split(",") if p]
    if args.model is not None:
        combos += [(p, "laco") for p in args.laco_planners.split(",") if p]
    t0 = time.perf_counter()
    metrics_path = args.metrics or args.out / "metrics.json"
    outputs = (metrics_path, args.out / "metrics.json", args.out / "success_table.md", args.out / "run.json")
    rows = run_matrix(tasks, combos, cfg, args.out, caller_outputs=outputs)
    wall = time.perf_counter() - t0
    summaries = [summarise([r for r in rows if r["task"] == t and r["planner"] == p and r["collision"] == k], t, p, k)
                 for t in tasks for p, k in combos]
    metrics = {t: {f"{s['planner']}-{s['collision']}": {key: s[key] for key in METRIC_FIELDS}
                   for s in summaries if s["task"] == t} for t in tasks}
    metrics["problems_per_task"] = cfg.problems
    metrics["seed"] = cfg.seed
    write_json_strict(args.out / "metrics.json", metrics)
    times = {t: {f"{s['planner']}-{s['collision']}": split_times(s).times for s in summaries if s["task"] == t}
             for t in tasks}
    write_json_strict(run_record_path(args.out / "metrics.json"), {**times, "wall_time_s": wall})
    if metrics_path != args.out / "metrics.json":
        write_json_strict(metrics_path, headline_metrics(metrics))
    write_text_atomic(args.out / "success_table.md", success_table(summaries, with_times=False))
    write_json_strict(args.out / "run.json", dict(argv=sys.argv[1:] if argv is None else argv, versions=versions()))
    sys.stdout.write(success_table(summaries))
    sys.stdout.write(f"wall time {wall:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
