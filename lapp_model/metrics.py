"""Binary-classification metrics, overall and per group (e.g. per ``n_conditioned``).

Collision labels are imbalanced (most states collide with nothing forbidden), so plain
accuracy flatters a model that always says "free": balanced accuracy and F1 are reported
beside it everywhere.
"""

from __future__ import annotations

import numpy as np


def binary_metrics(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    pred = np.asarray(pred, dtype=bool)
    target = np.asarray(target, dtype=bool)
    n = len(target)
    if n == 0:
        return {"n": 0, "accuracy": float("nan"), "balanced_accuracy": float("nan"), "f1": float("nan"),
                "positive_rate": float("nan")}
    tp = int((pred & target).sum())
    tn = int((~pred & ~target).sum())
    fp = int((pred & ~target).sum())
    fn = int((~pred & target).sum())
    tpr = tp / (tp + fn) if tp + fn else float("nan")
    tnr = tn / (tn + fp) if tn + fp else float("nan")
    rates = [r for r in (tpr, tnr) if not np.isnan(r)]
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else float("nan")
    return {"n": n, "accuracy": (tp + tn) / n, "balanced_accuracy": float(np.mean(rates)) if rates else float("nan"),
            "f1": f1, "positive_rate": float(target.mean())}


def grouped_metrics(pred: np.ndarray, target: np.ndarray, groups: np.ndarray) -> dict[str, dict[str, float]]:
    out = {}
    for g in sorted(set(np.asarray(groups).tolist()), key=str):
        mask = np.asarray(groups) == g
        out[str(g)] = binary_metrics(np.asarray(pred)[mask], np.asarray(target)[mask])
    return out
