"""``python -m pipelines.summary``: what ``make run`` made, in a few lines.

    python -m pipelines.summary [--root DIR]

Reads the pipeline's outputs under ``--root`` (default: the current folder, a checkout after
``dvc repro``) and prints the headline numbers and the files to open:

- Table 1 of the default LACO (``outputs/eval/metrics.json``: accuracy and balanced accuracy
  per number of objects the prompt names, test split, default prompts; else the same columns
  of ``outputs/eval/accuracy_by_n.csv``, else ``outputs/eval/summary.json``), the other
  models' balanced accuracy beside it, and Table 5's accuracies when they were computed;
- planning success per task and planner / collision function, from every
  ``outputs/plan_eval*.json`` (``planning.plan_eval``'s metrics: per task, per
  ``planner-collision`` combination, ``successes`` of ``problems``);
- the files to open: the tables, the success tables, the notebooks' HTML pages, the preview
  grid, the Rerun recordings (``.rrd``), the validation reports.

It reads JSON, CSV and Markdown only (no model, no planner is imported). Whatever is missing
or unreadable is named with the stage that writes it, and the exit status is 0 all the same:
``make run`` calls this after ``dvc repro``, and a summary must not fail the run.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

N_CONDITIONED = ("0", "1", "2", "3", "4")
DEFAULT_ROW = "LACO"
"""The default model's row in ``outputs/eval/metrics.json``'s ``models`` (``--model``)."""
EVAL = Path("outputs/eval")
PLOTS_NOTE = ("`dvc plots show` writes dvc_plots/index.html, which loads Vega from a CDN: offline it stays "
              "blank. The notebooks' HTML pages hold the same curves as static plots.")


def _pct(value) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
        return "–"
    return f"{100 * value:.1f}"


def _read_json(path: Path):
    # The evaluation's metrics.json may hold NaN (a metric of an empty group): json reads it.
    return json.loads(path.read_text(encoding="utf-8"))


def _per_n(by_n: dict, key: str) -> str:
    return " ".join(f"{_pct((by_n.get(n) or {}).get(key)):>5}" for n in N_CONDITIONED)


class Summary:
    """Collects the printed lines and the outputs that were not found."""

    def __init__(self, root: Path):
        self.root = root
        self.lines: list[str] = []
        self.missing: list[str] = []

    def out(self, line: str = "") -> None:
        self.lines.append(line)

    def lack(self, path: Path | str, stage: str) -> None:
        self.missing.append(f"{path} (stage {stage})")

    def rel(self, path: Path) -> str:
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)

    # --- Table 1 and Table 5 -------------------------------------------------------------
    def table1(self) -> None:
        self.out("Table 1 (outputs/eval, test split, default prompts; %, n = objects the prompt names; "
                 "LACO = the default model)")
        metrics = self.root / EVAL / "metrics.json"
        csv_path = self.root / EVAL / "accuracy_by_n.csv"
        summary = self.root / EVAL / "summary.json"
        if metrics.is_file():
            try:
                data = _read_json(metrics)
                models = data.get("models", {})
                laco = models.get(DEFAULT_ROW, {}).get("by_n_conditioned")
                if laco is None:
                    raise ValueError(f"no {DEFAULT_ROW!r} model in it")
                rows = [("LACO accuracy", laco, "accuracy"), ("LACO balanced accuracy", laco, "balanced_accuracy")]
                rows += [(f"{name}, bal. acc.", m.get("by_n_conditioned", {}), "balanced_accuracy")
                         for name, m in models.items() if name != DEFAULT_ROW]
                if isinstance(data.get("point_checker"), dict):
                    rows.append(("point-cloud checker (oracle masks), bal. acc.",
                                 data["point_checker"].get("by_n_conditioned", {}), "balanced_accuracy"))
                self.per_n_rows(rows)
                self.table5(data.get("sim2real"))
                return
            except (OSError, ValueError, AttributeError, TypeError) as error:
                self.out(f"  could not read {self.rel(metrics)}: {error}")
        else:
            self.lack(self.rel(metrics), "evaluate")
        if csv_path.is_file():
            try:
                with csv_path.open(newline="", encoding="utf-8") as stream:
                    rows = {row["n"]: row for row in csv.DictReader(stream)}
                by_n = {n: {k: float(r[f"laco_{k}"]) for k in ("accuracy", "balanced_accuracy")}
                        for n, r in rows.items()}
                self.per_n_rows([("LACO accuracy", by_n, "accuracy"),
                                 ("LACO balanced accuracy", by_n, "balanced_accuracy")])
                return
            except (OSError, KeyError, ValueError) as error:
                self.out(f"  could not read {self.rel(csv_path)}: {error}")
        if summary.is_file():
            try:
                by_n = {n: {"accuracy": a} for n, a in _read_json(summary)["accuracy_by_n_conditioned"].items()}
                self.per_n_rows([("LACO accuracy", by_n, "accuracy")])
                return
            except (OSError, KeyError, ValueError, AttributeError) as error:
                self.out(f"  could not read {self.rel(summary)}: {error}")
        self.out("  (no evaluation output: run `dvc repro evaluate`)")

    def per_n_rows(self, rows: list[tuple[str, dict, str]]) -> None:
        width = max(len(label) for label, _, _ in rows) + 2
        self.out("  " + " " * width + " ".join(f"{'n=' + n:>5}" for n in N_CONDITIONED))
        for label, by_n, key in rows:
            self.out(f"  {label:{width}}" + _per_n(by_n if isinstance(by_n, dict) else {}, key))

    def table5(self, sim2real) -> None:
        if not isinstance(sim2real, dict) or not isinstance(sim2real.get("models"), dict):
            return
        cells = []
        for name, by_split in sim2real["models"].items():
            twin, real = (_pct(by_split.get(s, {}).get("overall", {}).get("accuracy")) for s in ("twin_test", "real_test"))
            cells.append(f"{name} {twin} / {real}")
        self.out("Table 5, accuracy % on twin test / proxy-real test: " + "; ".join(cells))

    # --- planning ------------------------------------------------------------------------
    def planning(self) -> None:
        outputs = self.root / "outputs"
        files = sorted(outputs.glob("plan_eval*.json"), key=lambda p: (p.stem != "plan_eval", p.name))
        if not files:
            self.out("Planning: no outputs/plan_eval*.json")
            self.lack("outputs/plan_eval.json", "plan_eval")
            return
        for path in files:
            where = "the held-out proxy-real recordings" if any(w in path.stem for w in ("proxy", "real")) \
                else "the dataset's test scenes"
            try:
                data = _read_json(path)
                per_task = {t: c for t, c in data.items() if isinstance(c, dict)}
                problems = data.get("problems_per_task", "?")
                self.out(f"Planning success on {where} ({self.rel(path)}, {problems} problems per task)")
                for task, combos in per_task.items():
                    cells = []
                    for combo, m in combos.items():
                        cell = f"{combo} {m.get('successes', '?')}/{m.get('problems', '?')}"
                        if m.get("refusals"):
                            cell += f" ({m['refusals']} refused: unknown name)"
                        if task.endswith("_wrong") and m.get("accepted_through_target_rate") is not None:
                            cell += f" ({_pct(m['accepted_through_target_rate'])} % through the target)"
                        cells.append(cell)
                    self.out(f"  {task:18} " + ", ".join(cells))
            except (OSError, ValueError, AttributeError, TypeError) as error:
                self.out(f"  could not read {self.rel(path)}: {error}")

    # --- files to open -------------------------------------------------------------------
    def files(self) -> None:
        outputs = self.root / "outputs"
        wanted = [(outputs / "eval" / "tables.md", "evaluate", "Tables 1-5 beside the paper's rows")]
        tables = sorted(outputs.glob("plan_eval*/success_table.md"))
        if not tables:
            wanted.append((outputs / "plan_eval" / "success_table.md", "plan_eval", "planning success table"))
        wanted += [(t, "plan_eval", "planning success table") for t in tables]
        pages = sorted((outputs / "notebooks").glob("*.html"))
        if not pages:
            wanted.append((outputs / "notebooks" / "*.html", "notebooks", "notebook pages"))
        wanted += [(p, "notebooks", "notebook page (static plots, offline)") for p in pages]
        wanted.append((outputs / "preview" / "preview.png", "preview", "sampled scenes: colour, depth, mask"))
        self.out("Files to open")
        for path, stage, what in wanted:
            if path.is_file():
                self.out(f"  {self.rel(path):44} {what}")
            else:
                self.lack(self.rel(path), stage)
        recordings = sorted(outputs.rglob("*.rrd")) if outputs.is_dir() else []
        if recordings:
            folders = sorted({self.rel(r.parent) for r in recordings})
            self.out(f"  {len(recordings)} Rerun recordings (.rrd) in {len(folders)} "
                     f"folder{'s' if len(folders) > 1 else ''} (one per problem), e.g. "
                     f"`rerun {self.rel(recordings[0])}`")
        else:
            self.lack("outputs/plan_eval/*/*.rrd", "plan_eval")
        for report in sorted(outputs.glob("validation*.json")):
            try:
                data = _read_json(report)
                verdict = "valid" if data.get("valid") else f"NOT valid, {data.get('violations', '?')} violation(s)"
                self.out(f"  {self.rel(report):44} dataset check: {verdict}")
            except (OSError, ValueError, AttributeError) as error:
                self.out(f"  could not read {self.rel(report)}: {error}")
        self.out(f"  {PLOTS_NOTE}")

    def text(self) -> str:
        self.out(f"LAPP: what the pipeline made (under {self.root})")
        self.out()
        for section in (self.table1, self.planning, self.files):
            try:
                section()
            except Exception as error:  # a summary never fails the run
                self.out(f"  ({section.__name__}: could not summarise: {type(error).__name__}: {error})")
            self.out()
        if self.missing:
            self.out("Not found (the stage that writes it): " + "; ".join(self.missing))
        else:
            self.out("Every expected output is there.")
        return "\n".join(self.lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipelines.summary", description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("."), help="the checkout whose outputs to read (default .)")
    args = parser.parse_args(argv)
    try:
        sys.stdout.write(Summary(args.root).text())
    except Exception as error:  # never fail `make run` over its summary
        sys.stdout.write(f"pipelines.summary: could not summarise {args.root}: {type(error).__name__}: {error}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
