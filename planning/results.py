"""What a run writes from its rows: result files, the summary, the success table, package versions.

Its own module because two writers share it: ``planning.runner`` rebuilds each combination's
files from its journal, and ``planning.plan_eval`` writes the matrix's metrics and table from
the same summaries. Every JSON file is strict (NaN and inf become null): DVC reads the metrics.

Wall-clock times (``TIMING_FIELDS`` of a row, each TrajOpt iteration's ``solve_time`` and the
figures made of them) depend on the machine and its load, so they never enter the files DVC
hashes: they go to ``timings.run.json`` (``TIMINGS_NAME``) beside the results, and the same commit
and seed give byte-identical results, summaries and tables on any machine.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lapp_data.files import write_bytes_atomic, write_text_atomic
from lapp_data.splits import RENDER_SPLITS
from planning.journal import TIMINGS_NAME, Journal, json_default
from planning.run_config import RunConfig, config_dict

TIMING_FIELDS = ("plan_time", "condition_time", "judge_time")
"""A row's wall-clock seconds: the planner, LACO's conditioning on the frame, the judge."""
ITERATION_TIMING_FIELDS = ("solve_time", "eval_time")
"""Wall-clock seconds in each entry of a row's ``iterations`` log (a JSON list, TrajOpt's): the
convex solve and the evaluation of its candidate."""
TIME_FIGURES = ("median_plan_time", "mean_plan_time", "p90_plan_time", "max_plan_time", "median_condition_time")
"""The summary's figures made of wall-clock times."""

PAPER_SUCCESS = {"reach_nolang": "7/10", "reach_1lang": "8/10", "push_1lang": "9/10", "push_seen_class": "9/10"}
"""LAPP-TrajOpt with LACO in the paper (table "success rates of LAPP-TrajOpt")."""


def write_combo_outputs(journal: Journal, cfg: RunConfig, task: str, planner: str, kind: str, flat: bool) -> list[dict]:
    """Results, summary, table and config of one combo, rebuilt from its journal."""
    d = journal.folder
    entries = journal.entries()
    rows = [e.row for e in entries]
    summary = summarise(rows, task, planner, kind)
    summary["generation_errors"] = [dict(task=task, index=e.index, error=e.row["reason"]) for e in entries
                                    if e.row["status"] == "generation_error"]
    timed = split_times(summary)
    write_results(d, rows, timed.times)
    write_json_strict(d / "summary.json", timed.rest)
    write_text_atomic(d / "success_table.md", success_table([summary], with_times=False))
    write_json_strict(d / "config.json", dict(run=config_dict(cfg), task=task, planner=planner, collision=kind,
                                             key=journal.key, versions=versions()))
    if flat:
        write_json_strict(d / "problems.json", [e.problem for e in entries if e.problem is not None])
    return rows


@dataclass(frozen=True)
class Timed:
    """A record split in two: ``rest`` for the hashed files, ``times`` for ``timings.run.json``."""

    rest: dict
    times: dict


def split_row(row: dict) -> Timed:
    """A row without its wall-clock seconds, and those seconds (the iterations' as a list)."""
    rest = {k: v for k, v in row.items() if k not in TIMING_FIELDS}
    times = {k: row[k] for k in TIMING_FIELDS if k in row}
    iterations = row.get("iterations")
    if isinstance(iterations, str) and iterations.startswith("["):
        log = json.loads(iterations)
        if all(isinstance(step, dict) for step in log):
            for field in ITERATION_TIMING_FIELDS:
                times[f"iteration_{field}s"] = [step.get(field) for step in log]
            rest["iterations"] = json.dumps([{k: v for k, v in step.items() if k not in ITERATION_TIMING_FIELDS}
                                             for step in log])
    return Timed(rest, times)


def split_times(summary: dict) -> Timed:
    """A summary without its time figures, and those figures."""
    return Timed({k: v for k, v in summary.items() if k not in TIME_FIGURES},
                 {k: summary[k] for k in TIME_FIGURES if k in summary})


def write_results(d: Path, rows: list[dict], time_figures: dict | None = None) -> None:
    """``results.parquet`` (with the paths and iteration logs) and ``results.json`` (the same rows),
    without wall-clock times; those go to ``timings.run.json`` (per problem, and ``time_figures``)."""
    d.mkdir(parents=True, exist_ok=True)
    split = [split_row(r) for r in rows]
    kept = [s.rest for s in split]
    write_json_strict(d / "results.json", kept)
    if rows:
        sink = pa.BufferOutputStream()
        pq.write_table(pa.Table.from_pylist(kept), sink, compression="zstd")
        write_bytes_atomic(d / "results.parquet", sink.getvalue().to_pybytes())
    write_json_strict(d / TIMINGS_NAME, {"summary": time_figures or {},
                                         "problems": {str(r.get("problem_id")): s.times for r, s in zip(rows, split)}})


def summarise(rows: list[dict], task: str, planner: str, collision: str) -> dict:
    """One combination's numbers. Success is over every problem (a problem that raised failed);
    ``violation_rate`` and ``accepted_through_target_rate`` are over the plans (rows with a path).

    ``accepted_violation_rate``: the share of the accepted plans (``planner_solved``) that violate.
    TrajOpt hands back its last iterate when it stops at the penalty limit, and that path is judged
    and counted in ``violation_rate``; a robot runs only what the planner accepts, so this is the
    rate that reaches it. ``violation_rate`` stays the headline (the stricter of the two).

    ``accepted_through_target_rate``: the share of plans that the planner accepted (``planner_solved``)
    although their dense path penetrates the target; going around or reporting failure does not count.
    In ``reach_1lang_wrong`` the target is the forbidden blocking object: the wrong-prompt control.

    ``refusals``: problems LACO refused to plan (a push naming what the model was never trained on,
    ``planning.unknown_names``); ``failed``: the others that did not succeed. Both count in ``problems``.

    ``success_by_render_split``: successes and problems per render split of the problems' scenes
    (a dataset's test scenes mix seen instances, unseen instances and held-out classes, and a LACO
    that cannot ground a held-out class's name fails there alone); a problem that never got a
    scene (a generation error) counts in the totals only.
    """
    n = len(rows)
    ok = sum(r["success"] for r in rows)
    plans = [r for r in rows if r["n_waypoints"] > 0]
    violations = sum(r["violation"] for r in plans)
    accepted_through = sum(r["planner_solved"] and r["through_target"] for r in plans)
    accepted = [r for r in plans if r["planner_solved"]]
    accepted_violations = sum(r["violation"] for r in accepted)
    times = _finite_times([r["plan_time"] for r in rows])  # a failed row (an exception) has no plan time
    conditioning = _finite_times([r["condition_time"] for r in rows])
    refused = [r for r in rows if r.get("refused")]
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["success"] and not r.get("refused"):
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return dict(task=task, planner=planner, collision=collision, problems=n, successes=int(ok),
                success_rate=float(ok / n) if n else float("nan"),
                refusals=len(refused), failed=int(n - ok - len(refused)),
                plans=len(plans), violations=int(violations),
                violation_rate=float(violations / len(plans)) if plans else float("nan"),
                accepted_plans=len(accepted), accepted_violations=int(accepted_violations),
                accepted_violation_rate=float(accepted_violations / len(accepted)) if accepted else float("nan"),
                accepted_through_target=int(accepted_through),
                accepted_through_target_rate=float(accepted_through / len(plans)) if plans else float("nan"),
                planner_solved_rate=float(np.mean([r["planner_solved"] for r in rows])) if n else float("nan"),
                median_plan_time=float(np.median(times)) if len(times) else float("nan"),
                mean_plan_time=float(times.mean()) if len(times) else float("nan"),
                p90_plan_time=float(np.percentile(times, 90)) if len(times) else float("nan"),
                max_plan_time=float(times.max()) if len(times) else float("nan"),
                median_condition_time=float(np.median(conditioning)) if len(conditioning) else float("nan"),
                success_by_render_split=success_by_render_split(rows),
                failures=reasons, paper_laco_trajopt=PAPER_SUCCESS.get(task))


def success_by_render_split(rows: list[dict]) -> dict[str, dict[str, int]]:
    """``{render split: {"successes": k, "problems": n}}`` over the rows that have a scene, in
    ``RENDER_SPLITS`` order."""
    counts: dict[str, dict[str, int]] = {}
    for split in RENDER_SPLITS:
        mine = [r for r in rows if r["render_split"] == split]
        if mine:
            counts[split] = dict(successes=int(sum(r["success"] for r in mine)), problems=len(mine))
    return counts


def _finite_times(values: list) -> np.ndarray:
    times = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    return times[np.isfinite(times)]


def success_table(summaries: list[dict], with_times: bool = True) -> str:
    """Success beside the two controls: plans that violate the prompt (of all plans, and of those the
    planner accepted), and (the wrong-prompt control's number) plans accepted through the target.

    ``with_times=False`` leaves out the plan-time columns: the table written to a file that DVC
    hashes must not change with the machine (the terminal's copy has them)."""
    times = "median plan time (s) | p90 (s) | " if with_times else ""
    lines = [("| task | planner | collision | success | rate | refused | failed | by render split | violations | "
              f"accepted plans violating | accepted through target | {times}paper (LACO, TrajOpt) |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if with_times else "")]
    for s in summaries:
        by_split = ", ".join(f"{split} {c['successes']}/{c['problems']}" for split, c in
                             s["success_by_render_split"].items()) or "-"
        lines.append(f"| {s['task']} | {s['planner']} | {s['collision']} | {s['successes']}/{s['problems']} | "
                     f"{s['success_rate']:.0%} | {s['refusals']} | {s['failed']} | {by_split} | {s['violations']}/{s['plans']} ({s['violation_rate']:.0%}) | "
                     f"{s['accepted_violations']}/{s['accepted_plans']} ({s['accepted_violation_rate']:.0%}) | "
                     f"{s['accepted_through_target']}/{s['plans']} ({s['accepted_through_target_rate']:.0%}) | "
                     + (f"{s['median_plan_time']:.3f} | {s['p90_plan_time']:.3f} | " if with_times else "")
                     + f"{s['paper_laco_trajopt'] or '-'} |")
    return "\n".join(lines) + "\n"


def versions() -> dict:
    out = {}
    for pkg in ("cvxpy", "ecos", "rerun-sdk", "ompl", "pybullet", "torch", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def nan_to_null(o):
    """NaN/inf -> None, recursively: the files stay strict JSON (DVC reads the metrics)."""
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: nan_to_null(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [nan_to_null(v) for v in o]
    return o


def write_json_strict(path: Path, data) -> None:
    """Strict JSON (NaN becomes null), replaced in one rename."""
    write_text_atomic(path, json.dumps(nan_to_null(data), indent=2, default=json_default, allow_nan=False) + "\n")
