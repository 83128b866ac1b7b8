"""``python -m planning.run``: plan the problems of one task with one planner and collision function.

    python -m planning.run --task reach_1lang --planner trajopt --collision ground_truth \
        --problems 10 --seed 0 --out outputs/planning/reach_1lang

writes into ``--out``: ``results.parquet`` and ``results.json`` (one row per problem: success by
the ground truth, the reason of a failure, planner status, the path and TrajOpt's iteration log),
``summary.json`` and ``success_table.md`` (the success rate beside the paper's), ``timings.run.json``
(each problem's wall-clock seconds, kept apart: ``planning.results``),
``config.json`` (every setting and package version), ``problems.json`` (the problems, scenes
included) and one Rerun recording per problem, ``<problem_id>.rrd`` (``rerun FILE`` opens it).

Each problem's row goes to ``journal.run.jsonl`` as soon as it is planned; a rerun with the same
settings plans only the problems it lacks, and one with other settings starts over, removing the
results and recordings of the old ones (``planning.journal``). A problem that raises is a failed
row. Settings: built-in defaults, then ``--config FILE``, then the flags given, checked as one.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")

from lapp_data.cli import setup_logging, user_errors
from lapp_data.specs import SpecError, from_dict, read_json, to_dict
from lapp_sim.depth_noise import DEPTH_NOISE_PRESETS
from planning.collision import LACO_CONSTRAINTS
from planning.problems import TASK_SUMMARIES, TASKS
from planning.results import success_table, summarise
from planning.run_config import COLLISIONS, PLANNERS, RunConfig
from planning.runner import run_matrix

CLI_FIELDS = (
    # (argparse dest, RunConfig field, flag): a flag overrides the --config file only when given
    ("seed", "seed", "--seed"),
    ("problems", "problems", "--problems"),
    ("scenes", "scenes", "--scenes"),
    ("truth", "truth", "--truth"),
    ("model", "model", "--model"),
    ("workers", "workers", "--workers"),
    ("no_rerun", "record", "--no-rerun"),
    ("threads", "torch_threads", "--threads"),
    ("d_safe", "ground_truth.d_safe", "--d-safe"),
    ("substeps", "trajopt.substeps", "--substeps"),
    ("laco_substeps", "laco_trajopt.substeps", "--laco-substeps"),
    ("laco_constraint", "laco_constraint", "--laco-constraint"),
    ("depth_noise", "depth_noise", "--depth-noise"),
    ("support_plane_margin", "support_plane_margin", "--support-plane-margin"),
    ("allow_unknown", "allow_unknown", "--allow-unknown"),
)
CONFIG_LABEL = "RunConfig"
"""The root of the field paths in a settings error (``RunConfig.ground_truth.d_safe: ...``)."""
INHERITS = {"laco_trajopt": "trajopt"}
"""``RunConfig`` fields whose None means "another field's settings": a mapping given for one (in
the file or by a flag) changes that field's settings, as merged so far, instead of the defaults."""


NO_SUPPORT_PLANE = "none"
DESCRIPTION = ("Plan the problems of one task with one planner and collision function; judge every plan by the "
               "ground truth and write results, a success table and recordings to --out.")
"""``planning.run``'s description in ``--help`` (plain text: the module docstring is reStructuredText)."""


def tasks_help() -> str:
    """What each task is, for a ``--task`` / ``--tasks`` help: ``reach_nolang = reach with no object allowed, ...``."""
    return ", ".join(f"{task} = {TASK_SUMMARIES[task]}" for task in TASKS)


def _margin_or_none(text: str):
    """``--support-plane-margin``'s value: metres, or ``none`` (kept as the string until the flags
    are read, since an absent flag is None too)."""
    return NO_SUPPORT_PLANE if text.strip().lower() == NO_SUPPORT_PLANE else float(text)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = RunConfig()
    # Every settings flag defaults to None ("not given"): built-in defaults < --config file < flags.
    parser.add_argument("--problems", type=int, default=None, help=f"problems per task (default {defaults.problems})")
    parser.add_argument("--seed", type=int, default=None, help=f"problem seed (default {defaults.seed})")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--scenes", type=Path, default=None,
                        help="shard directory: use its test-split scenes (default: fresh held-out-class scenes)")
    parser.add_argument("--truth", type=Path, default=None,
                        help="with --scenes: a folder of true scenes of its recordings (make_proxy_real's "
                             "NAME.truth.json): plan on the held-out recordings (real_test), judged by their true "
                             "scenes")
    parser.add_argument("--model", type=Path, default=None, help="exported LACO model directory (lapp_model.load)")
    parser.add_argument("--workers", type=int, default=None, help=f"worker processes (default {defaults.workers})")
    parser.add_argument("--no-rerun", action="store_true", default=None, help="do not write .rrd recordings")
    parser.add_argument("--threads", type=int, default=None,
                        help=f"torch threads for LACO (default {defaults.torch_threads}; 0 = torch's default)")
    parser.add_argument("--d-safe", type=float, default=None,
                        help=f"ground-truth TrajOpt safety distance (m, default {defaults.ground_truth.d_safe})")
    parser.add_argument("--substeps", type=int, default=None,
                        help=f"TrajOpt: constrained states per segment (default {defaults.trajopt.substeps})")
    parser.add_argument("--laco-substeps", type=int, default=None,
                        help="TrajOpt with LACO: constrained states per segment (default: --substeps)")
    parser.add_argument("--laco-constraint", choices=LACO_CONSTRAINTS, default=None,
                        help=f"LACO's TrajOpt row: C - 0.5 (paper) or logit(C) (default {defaults.laco_constraint})")
    parser.add_argument("--support-plane-margin", type=_margin_or_none, default=None, metavar="M|none",
                        help="LACO with an RGB-D model: keep the arm M metres above the table plane the model "
                             f"measured (planning.support_plane; default {defaults.support_plane_margin}); "
                             "none = LACO alone")
    parser.add_argument("--allow-unknown", action="store_true", default=None,
                        help="LACO: plan a phrase that matches no trained name as given (default: a push naming one "
                             "is refused as unknown_name, another task plans as if it named nothing)")
    parser.add_argument("--depth-noise", choices=DEPTH_NOISE_PRESETS, default=None,
                        help="an RGB-D model on sampled scenes: depth noise of the rendered frame "
                             f"(default {defaults.depth_noise})")
    parser.add_argument("--config", type=Path, default=None,
                        help="JSON with RunConfig overrides: {\"trajopt\": {...}, \"sampling\": {...}, ...}; "
                             "flags given on the command line override it")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress; tracebacks with errors")


def config_from_args(args) -> RunConfig:
    """The run's settings: built-in defaults, then the ``--config`` file, then the flags given.

    Each layer is a (partial, nested) mapping of ``RunConfig`` fields merged by ``merge_settings``,
    so a flag for one nested field (``--substeps``) keeps the file's others (``trajopt.mu0``).
    Everything is checked once, on the final ``RunConfig`` (``from_dict``'s types and finiteness,
    each config's ``__post_init__`` ranges), so a value is refused the same way whether it came
    from the file or a flag; the error names the field and where its value came from.
    """
    data = to_dict(RunConfig())
    if args.config is not None:
        data = merge_settings(data, _read_config_file(args.config))
    given = _cli_overrides(args)
    _check_flag_parents(data, given, args.config)
    data = merge_settings(data, _nested(given))
    try:
        return from_dict(RunConfig, data, CONFIG_LABEL)
    except SpecError as exc:
        raise SpecError(_name_the_source(str(exc), given, args.config)) from exc


def _read_config_file(path: Path) -> dict:
    overrides = read_json(path, "the settings file", name=f"--config {path}")  # size and nesting bounded
    if not isinstance(overrides, dict):
        raise SpecError(f"--config {path}: expected a JSON object of RunConfig fields, got {type(overrides).__name__}")
    return overrides


def merge_settings(settings: dict, overrides: dict) -> dict:
    """``overrides`` over ``settings`` (both ``RunConfig``-shaped mappings, partial at any depth).

    A mapping goes into a mapping key by key (``{"trajopt": {"substeps": 2}}`` keeps trajopt's
    other fields); a mapping for an unset ``INHERITS`` field starts from the field it stands for,
    as merged with these overrides. Anything else replaces what was there.
    """
    merged = _merge(settings, overrides)
    for field_name, source in INHERITS.items():
        if settings.get(field_name) is None and isinstance(overrides.get(field_name), dict) \
                and isinstance(merged.get(source), dict):
            merged[field_name] = _merge(merged[source], overrides[field_name])
    return merged


def _merge(base: dict, overrides: dict) -> dict:
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _cli_overrides(args) -> dict:
    """RunConfig field (dotted) -> value, for the flags given on the command line only."""
    given = {}
    for dest, dotted, _ in CLI_FIELDS:
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest == "no_rerun":
            value = not value
        elif dest == "threads":
            value = None if value == 0 else value  # 0 = torch's default
        elif dest == "support_plane_margin" and value == NO_SUPPORT_PLANE:
            value = None
        elif isinstance(value, Path):
            value = str(value)
        given[dotted] = value
    return given


def _check_flag_parents(data: dict, given: dict, config_file: Path | None) -> None:
    """A flag for a nested field needs settings (a mapping) above it: a file value that is not one
    (``"trajopt": 5``) is the file's error, refused here rather than replaced by the flag's mapping."""
    for dotted in given:
        node, path = data, []
        for name in dotted.split(".")[:-1]:
            path.append(name)
            node = node.get(name)
            if node is None and name in INHERITS:
                break
            if not isinstance(node, dict):
                raise SpecError(f"--config {config_file}: {'.'.join(path)}: expected a mapping of settings, "
                                f"got {json.dumps(node)}")


def _nested(dotted_values: dict) -> dict:
    """``{"trajopt.substeps": 2}`` -> ``{"trajopt": {"substeps": 2}}``."""
    nested: dict = {}
    for dotted, value in dotted_values.items():
        *parents, leaf = dotted.split(".")
        node = nested
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return nested


def _name_the_source(message: str, given: dict, config_file: Path | None) -> str:
    """``RunConfig.ground_truth.d_safe: ...`` -> ``--d-safe: ground_truth.d_safe: ...`` (or ``--config FILE: ...``)."""
    rest = message.removeprefix(CONFIG_LABEL).removeprefix(".").removeprefix(": ")
    field_path = rest.split(":", 1)[0] if message.startswith(CONFIG_LABEL + ".") else ""
    flags = {flag for _, dotted, flag in CLI_FIELDS if dotted in given and _names(field_path, dotted, rest)}
    if flags:
        return f"{', '.join(sorted(flags))}: {rest}"
    if config_file is not None:
        return f"--config {config_file}: {rest}"
    return f"settings: {rest}"


def _names(field_path: str, dotted: str, message: str) -> bool:
    """Whether an error about ``field_path`` is about the field ``dotted``."""
    if not field_path:
        return False
    if field_path == dotted or field_path.startswith(dotted + "."):
        return True
    # a nested config's own check names its class and field: "trajopt: TrajOptConfig.substeps must be ..."
    return dotted.startswith(field_path + ".") and dotted.rsplit(".", 1)[1] in message


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m planning.run", description=DESCRIPTION)
    parser.add_argument("--task", required=True, choices=TASKS, help=f"the task: {tasks_help()}")
    parser.add_argument("--planner", default="trajopt", choices=PLANNERS,
                        help="trajopt (LAPP-TrajOpt) or an OMPL sampling planner (default trajopt)")
    parser.add_argument("--collision", default="ground_truth", choices=COLLISIONS,
                        help="collision function: ground_truth (the simulator's) or laco (needs --model; "
                             "default ground_truth)")
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.verbose, level=logging.WARNING, verbose_level=logging.INFO, timestamps=False)
    cfg = config_from_args(args)
    rows = run_matrix([args.task], [(args.planner, args.collision)], cfg, args.out, flat=True)
    summary = summarise(rows, args.task, args.planner, args.collision)
    sys.stdout.write(success_table([summary]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
