"""``python -m planning.run``: plan the problems of one task with one planner and collision function.

    python -m planning.run --task reach_1lang --planner trajopt --collision ground_truth \
        --problems 10 --seed 0 --out outputs/planning/reach_1lang

writes into ``--out``: ``results.parquet`` and ``results.json`` (one row per problem: success by
the ground truth, the reason of a failure, planner status, timings, the path and TrajOpt's
iteration log), ``summary.json`` and ``success_table.md`` (the success rate beside the paper's),
``config.json`` (every setting and package version), ``problems.json`` (the problems, scenes
included) and one Rerun recording per problem, ``<problem_id>.rrd`` (``rerun FILE`` opens it).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")

from planning.problems import TASKS
from planning.runner import COLLISIONS, PLANNERS, RunConfig, run_matrix, success_table, summarise


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--problems", type=int, default=10, help="problems per task (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--scenes", type=Path, default=None,
                        help="shard directory: use its test-split scenes (default: fresh held-out-class scenes)")
    parser.add_argument("--model", type=Path, default=None, help="exported LACO model directory (lapp_model.load)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--no-rerun", action="store_true", help="do not write .rrd recordings")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for LACO (default 1; 0 = torch's default)")
    parser.add_argument("--d-safe", type=float, default=None, help="ground-truth TrajOpt safety distance (m)")
    parser.add_argument("--substeps", type=int, default=None,
                        help="TrajOpt: constrained states per segment (default 4)")
    parser.add_argument("--laco-substeps", type=int, default=None,
                        help="TrajOpt with LACO: constrained states per segment (default: --substeps)")
    parser.add_argument("--laco-constraint", choices=("prob", "logit"), default="prob",
                        help="LACO's TrajOpt row: C - 0.5 (paper) or logit(C)")
    parser.add_argument("--config", type=Path, default=None,
                        help="JSON with RunConfig overrides: {\"trajopt\": {...}, \"sampling\": {...}, ...}")
    parser.add_argument("-v", "--verbose", action="store_true")


def config_from_args(args) -> RunConfig:
    from lapp_data.specs import SpecError, from_dict

    cfg = RunConfig()
    if args.config is not None:
        try:
            overrides = json.loads(args.config.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"--config {args.config}: {exc}") from exc
        base = json.loads(json.dumps(cfg, default=lambda o: o.__dict__))
        for key, value in overrides.items():
            if key not in base:
                raise SystemExit(f"--config {args.config}: unknown key {key!r}; known: {', '.join(base)}")
            base[key] = {**base[key], **value} if isinstance(value, dict) and isinstance(base[key], dict) else value
        try:
            cfg = from_dict(RunConfig, base, str(args.config))
        except (SpecError, TypeError, ValueError) as exc:
            raise SystemExit(f"--config {args.config}: {exc}") from exc
    trajopt = cfg.trajopt
    if args.substeps is not None:
        trajopt = replace(trajopt, substeps=args.substeps)
    laco_trajopt = cfg.laco_trajopt
    if args.laco_substeps is not None:
        laco_trajopt = replace(laco_trajopt or trajopt, substeps=args.laco_substeps)
    gt = cfg.ground_truth if args.d_safe is None else replace(cfg.ground_truth, d_safe=args.d_safe)
    return replace(cfg, seed=args.seed, problems=args.problems, scenes=str(args.scenes) if args.scenes else None,
                   model=str(args.model) if args.model else None, record=not args.no_rerun, workers=args.workers,
                   torch_threads=args.threads or None,
                   trajopt=trajopt, laco_trajopt=laco_trajopt, ground_truth=gt, laco_constraint=args.laco_constraint)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m planning.run", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--planner", default="trajopt", choices=PLANNERS)
    parser.add_argument("--collision", default="ground_truth", choices=COLLISIONS)
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    cfg = config_from_args(args)
    rows = run_matrix([args.task], [(args.planner, args.collision)], cfg, args.out, flat=True)
    summary = summarise(rows, args.task, args.planner, args.collision)
    sys.stdout.write(success_table([summary]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
