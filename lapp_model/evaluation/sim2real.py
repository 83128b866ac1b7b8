"""Table 5: what a real sensor costs LACO, and what fine-tuning on a few recordings wins back.

Three models are scored on the same sim-to-real dataset (twin scenes of a rig and recordings of
that rig, ``build_shards --episodes datasets/sim_twin datasets/real``), default prompts:

- the general sim model (the LACO of Tables 1-4), which never saw the rig's objects, table or camera;
- the twin model (``configs/laco_twin.yaml``), trained on the rig's twin scenes;
- the twin model fine-tuned on the recordings (``configs/laco_finetune.yaml``).

Each on the twin test scenes and on the held-out recordings (``real_test``) side by side: the twin
model's drop from one to the other is the domain gap (the paper's reason for fine-tuning), and the
fine-tuned model's share of that drop recovered, against what it costs on twin test, is what
fine-tuning buys. Here the recordings are make_proxy_real's proxy (``datasets/README.md``): every
table and summary says "proxy-real".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_model.core.metrics import binary_metrics, grouped_metrics
from lapp_model.evaluation.predict import SharedInputs, predict
from lapp_model.evaluation.tables import pct, per_n_table
from lapp_model.inputs.shard_index import ShardIndex

SIM2REAL_SPLITS = ("twin_test", "real_test")
"""The dataset splits Table 5 scores: twin test scenes and held-out recordings."""
SPLIT_LABELS = {"twin_test": "twin test", "real_test": "proxy-real test"}
GENERAL_ROW, TWIN_ROW, FINETUNED_ROW = "general sim model", "twin model", "twin + fine-tuned"
TABLE5_ROWS = (GENERAL_ROW, TWIN_ROW, FINETUNED_ROW)


def split_scores(index: ShardIndex, probs_of, split: str) -> dict:
    """Overall and per-n metrics of one model on ``split``'s default prompts (``probs_of(rows)``:
    the model's P(forbidden collision) for those sample rows)."""
    rows = index.select([split], ["default"])
    if not len(rows):
        return {"overall": {}, "by_n_conditioned": {}}
    pred = probs_of(rows) > 0.5
    target = index.y_l[rows]
    return {"overall": binary_metrics(pred, target),
            "by_n_conditioned": grouped_metrics(pred, target, index.n_conditioned[rows])}


def evaluate_sim2real(models: dict, index: ShardIndex, shared=None) -> dict:
    """``{row: {split: split_scores}}`` for each loaded model (``lapp_model.evaluation.cli``'s predictor)."""
    shared = shared or SharedInputs(index)
    return {name: {split: split_scores(index, lambda rows, m=model: predict(m, index, rows, shared=shared), split)
                   for split in SIM2REAL_SPLITS} for name, model in models.items()}


@dataclass(frozen=True)
class Gap:
    """The headline of Table 5, in accuracy points (None where a row is missing)."""

    twin_gap: float | None
    """The twin model's accuracy on twin test minus on proxy-real test."""
    recovered: float | None
    """The share of ``twin_gap`` the fine-tuned model wins back on proxy-real test."""
    twin_test_cost: float | None
    """What fine-tuning costs on twin test (twin model minus fine-tuned)."""


def gap(results: dict) -> Gap:
    def acc(row: str, split: str) -> float | None:
        value = results.get(row, {}).get(split, {}).get("overall", {}).get("accuracy")
        return None if value is None else 100 * value

    twin_sim, twin_real = acc(TWIN_ROW, "twin_test"), acc(TWIN_ROW, "real_test")
    ft_sim, ft_real = acc(FINETUNED_ROW, "twin_test"), acc(FINETUNED_ROW, "real_test")
    twin_gap = None if None in (twin_sim, twin_real) else twin_sim - twin_real
    recovered = None if twin_gap is None or ft_real is None or twin_gap <= 0 else (ft_real - twin_real) / twin_gap
    cost = None if None in (twin_sim, ft_sim) else twin_sim - ft_sim
    return Gap(twin_gap, recovered, cost)


def table5_markdown(results: dict, shards: str) -> str:
    rows = {f"{name}, {SPLIT_LABELS[split]}": (scores["by_n_conditioned"], ("accuracy", "balanced_accuracy"))
            for name, by_split in results.items() for split, scores in by_split.items()}
    lines = [per_n_table(rows, {}), "",
             "| model | twin test acc | proxy-real test acc | drop (points) |", "|---|---|---|---|"]
    for name, by_split in results.items():
        sim, real = (by_split[s]["overall"].get("accuracy", np.nan) for s in SIM2REAL_SPLITS)
        drop = "–" if np.isnan(sim) or np.isnan(real) else f"{100 * (sim - real):.1f}"
        lines.append(f"| {name} | {pct(by_split['twin_test']['overall'])} | "
                     f"{pct(by_split['real_test']['overall'])} | {drop} |")
    g = gap(results)
    if g.twin_gap is not None:
        said = f"The twin model loses {g.twin_gap:.1f} points of accuracy from twin test to proxy-real test"
        if g.recovered is not None:
            said += f"; fine-tuning recovers {100 * g.recovered:.0f} % of that"
        if g.twin_test_cost is not None:
            said += (f" and costs {g.twin_test_cost:.1f} points on twin test" if g.twin_test_cost >= 0.05 else
                     f" at no cost on twin test ({-g.twin_test_cost:+.1f} points there)")
        lines += ["", said + "."]
    lines += ["", (f"Dataset `{shards}`: its twin test scenes and its held-out proxy-real recordings (a proxy for "
                   "RealSense recordings, not real data: `datasets/README.md`), default prompts; n is the number "
                   "of objects the prompt names.")]
    return "\n".join(lines)


__all__ = ["FINETUNED_ROW", "GENERAL_ROW", "SIM2REAL_SPLITS", "SPLIT_LABELS", "TABLE5_ROWS", "TWIN_ROW", "Gap",
           "evaluate_sim2real", "gap", "split_scores", "table5_markdown"]
