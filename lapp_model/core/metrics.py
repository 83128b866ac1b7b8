"""Binary-classification metrics, overall and per group (e.g. per ``n_conditioned``).

Collision labels are imbalanced (most states collide with nothing forbidden), so plain
accuracy flatters a model that always says "free": balanced accuracy and F1 are reported
beside it everywhere.

Every metric here is a function of the confusion counts (``confusion_counts``): counts add up
across the shards of a dataset, so the ranks of a distributed run sum theirs and each computes
the metrics of the whole set (``metrics_from_counts``), equal on every rank.
"""

from __future__ import annotations

import numpy as np

CONFUSION_CELLS = ("tp", "tn", "fp", "fn")
"""The order of a confusion-count row."""


def confusion_counts(pred: np.ndarray, target: np.ndarray, groups: np.ndarray | None = None,
                     n_groups: int = 1) -> np.ndarray:
    """``(n_groups, 4)`` int64 counts of ``CONFUSION_CELLS`` per group (``groups``: ints in
    ``0..n_groups-1``; None: one group, all rows)."""
    pred = np.asarray(pred, dtype=bool)
    target = np.asarray(target, dtype=bool)
    # the cell of each row: tp 0, tn 1, fp 2, fn 3
    cell = np.where(pred, np.where(target, 0, 2), np.where(target, 3, 1))
    group = np.zeros(len(cell), np.int64) if groups is None else np.asarray(groups, dtype=np.int64)
    if len(group) and (group.min() < 0 or group.max() >= n_groups):
        raise ValueError(f"confusion_counts: groups outside 0..{n_groups - 1}")
    return np.bincount(group * 4 + cell, minlength=4 * n_groups).reshape(n_groups, 4).astype(np.int64)


def metrics_from_counts(counts) -> dict[str, float]:
    """The metrics of one confusion-count row ``(tp, tn, fp, fn)``."""
    tp, tn, fp, fn = (int(c) for c in counts)
    n = tp + tn + fp + fn
    if n == 0:
        return {"n": 0, "accuracy": float("nan"), "balanced_accuracy": float("nan"), "f1": float("nan"),
                "positive_rate": float("nan")}
    tpr = tp / (tp + fn) if tp + fn else float("nan")
    tnr = tn / (tn + fp) if tn + fp else float("nan")
    rates = [r for r in (tpr, tnr) if not np.isnan(r)]
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else float("nan")
    return {"n": n, "accuracy": (tp + tn) / n, "balanced_accuracy": float(np.mean(rates)) if rates else float("nan"),
            "f1": f1, "positive_rate": (tp + fn) / n}


def binary_metrics(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    return metrics_from_counts(confusion_counts(pred, target)[0])


def grouped_metrics(pred: np.ndarray, target: np.ndarray, groups: np.ndarray) -> dict[str, dict[str, float]]:
    out = {}
    for g in sorted(set(np.asarray(groups).tolist()), key=str):
        mask = np.asarray(groups) == g
        out[str(g)] = binary_metrics(np.asarray(pred)[mask], np.asarray(target)[mask])
    return out
