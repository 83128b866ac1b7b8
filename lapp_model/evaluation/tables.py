"""The paper's tables as markdown and CSV: our rows beside the paper's own numbers.

The row names and the paper's numbers live here once; ``tables.md``, ``accuracy_by_n.csv``,
the metrics files and the notebooks all read them from this module.
"""

from __future__ import annotations

import numpy as np


N_CONDITIONED = ("0", "1", "2", "3", "4")


PAPER_TABLE1 = {"LACO": {"0": 82.9, "1": 78.9, "2": 77.18, "3": 82.6, "4": 72.2},
                "SceneCollisionNet": {"0": 67.0}}
"""Accuracy (%) per number of conditioned objects, the paper's Table 1 (``tab:accuracy``).
SceneCollisionNet (a learned point-cloud checker without language) has n = 0 only."""


PAPER_TABLE2 = {"default": 78.9, "synonym": 63.9, "description": 71.4, "colour": 77.0}
"""LACO's accuracy (%) per prompt kind, the paper's Table 2 (``tab:generalization_language``)."""


PAPER_TABLE3 = {"seen class, seen instance": 78.9, "seen class, unseen instance": 70.6, "unseen class": 54.7}
"""LACO's accuracy (%) on seen and unseen objects, the paper's Table 3 (``tab:generalization_object``)."""


PAPER_TABLE4 = {"frozen CLIP ViT-B/16 (LACO)": {"0": 82.9, "1": 78.9, "2": 77.2, "3": 82.6, "4": 72.2},
                "fine-tuned CLIP ViT-B/16": {"0": 71.5, "1": 64.9, "2": 65.14, "3": 72.9, "4": 68.9},
                "CLIP ViT-B/16 from scratch": {"0": 82.1, "1": 72.7, "2": 77.7, "3": 75.3, "4": 71.1}}
"""Accuracy (%) per number of conditioned objects of the single-view encoders, the paper's
Table 4 (``tab:model_ablation``: LACO, Finetuning, From scratch; its multi-view rows have no
counterpart here). Its LACO row prints 77.2 where Table 1 prints 77.18."""


CLIP_ROWS = ("CLIP ViT-B/16 image + CLIP text, frozen (paper)", "CLIP ViT-B/16 image + CLIP text, fine-tuned")


BASELINE_ROW = "no-language baseline"
"""The same network trained without the prompt; one name in code, configs, tables and docs."""


BLIND_ROW = "blind network (no image)"


BASELINES = (BASELINE_ROW, BLIND_ROW)
"""Table 1's learned baselines: scored like a model, shown in Table 1 only (not a backbone of Table 4)."""


RGB_ONLY_ROW = "RGB-only LACO (colour image)"


POINT_CHECKER_ROW = "point-cloud checker (oracle masks)"


def pct(m: dict, key: str = "accuracy") -> str:
    v = m.get(key, float("nan")) if m else float("nan")
    return "–" if np.isnan(v) else f"{100 * v:.1f}"


def paper_number(value: float | None) -> str:
    """A number as the paper prints it (82.9, 77.18)."""
    return "–" if value is None else (f"{value:.1f}" if round(value, 1) == value else f"{value:.2f}")


METRIC_LABELS = (("accuracy", "acc"), ("balanced_accuracy", "bal. acc"), ("f1", "F1"))


def per_n_table(rows: dict[str, tuple[dict, tuple[str, ...]]], paper: dict[str, dict[str, float]]) -> str:
    """Rows ``name -> (metrics by n_conditioned, metric keys to show)``, then the paper's rows."""
    lines = ["| model | " + " | ".join(f"n={n}" for n in N_CONDITIONED) + " |", "|---|" + "---|" * len(N_CONDITIONED)]
    labels = dict(METRIC_LABELS)
    for name, (by_n, keys) in rows.items():
        for key in keys:
            lines.append(f"| {name} ({labels[key]}) | " + " | ".join(pct(by_n.get(n, {}), key) for n in N_CONDITIONED)
                         + " |")
    for name, by_n in paper.items():
        lines.append(f"| paper {name} (acc, its data) | " + " | ".join(paper_number(by_n.get(n)) for n in N_CONDITIONED)
                     + " |")
    return "\n".join(lines)


def simple_table(header: list[str], rows: dict[str, dict[str, dict]], paper: dict[str, float] | None = None) -> str:
    lines = ["| model | " + " | ".join(header) + " |", "|---|" + "---|" * len(header)]
    for name, cols in rows.items():
        cells = [f"{pct(cols.get(h, {}))} / {pct(cols.get(h, {}), 'balanced_accuracy')} / "
                 f"{pct(cols.get(h, {}), 'f1')}" for h in header]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if paper:
        lines.append("| paper LACO (acc only, its data) | " + " | ".join(paper_number(paper.get(h)) for h in header) + " |")
    return "\n".join(lines)


PER_N_CSV = "accuracy_by_n.csv"
"""Table 1 as a DVC plot (``dvc plots show``, dvc.yaml's top-level ``plots``): one row per n, one
accuracy and one balanced-accuracy column per model, named by ``plot_column``."""


def plot_column(row: str) -> str:
    """A table row's name as a plot column: lower case, words joined by underscores."""
    return "_".join("".join(c if c.isalnum() else " " for c in row.lower()).split())


def per_n_csv(rows: dict[str, dict]) -> str:
    header = ["n"] + [f"{plot_column(name)}_{key}" for name in rows for key in ("accuracy", "balanced_accuracy")]
    lines = [",".join(header)]
    for n in N_CONDITIONED:
        cells = [n] + [f"{rows[name]['by_n_conditioned'].get(n, {}).get(key, float('nan')):.4f}"
                       for name in rows for key in ("accuracy", "balanced_accuracy")]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"
