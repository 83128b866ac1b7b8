"""Evaluate exported LACO models on a dataset's test splits, in the paper's table form.

    python -m lapp_model.evaluate --model models/laco_quick --shards datasets/shards --out outputs/eval \\
        [--baseline models/laco_nolang] [--ablation "from-scratch text=models/laco_scratch"]

Writes ``metrics.json`` and ``tables.md``:

1. accuracy per number of conditioned objects (paper Table 1), with a ground-truth row
   (the labels scored against themselves, computed) and the unconditioned baseline (the
   same network trained without language: it can only say "collides or not");
2. language generalisation: default / synonym / description / colour (Table 2);
3. unseen objects: seen class & instance / unseen instance / unseen class (Table 3);
4. backbone ablation rows for the models given (Table 4); rows that need pretrained CLIP
   weights, which cannot be downloaded here, are listed as not run, with the reason.

Predictions condition once per (image, prompt) and batch all its states, the way a planner
queries LACO. Every model is loaded before the dataset is read, so a wrong ``--model`` is
reported at once; a bad model or dataset is one line on stderr and exit 1 (``-v``: the
traceback).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch

from lapp_data.cli import UserInputError, user_errors
from lapp_data.files import write_json_atomic, write_text_atomic
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.metrics import binary_metrics, grouped_metrics
from lapp_model.shard_index import ShardIndex, decode_image, load_shard_index

log = logging.getLogger("lapp_model.evaluate")

PAPER_TABLE1 = {"0": 82.9, "1": 79.5, "2": 76.9, "3": 72.2, "4": 74.8}
"""LACO's accuracy (%) per number of conditioned objects in the paper's Table 1."""
CLIP_ROWS = ("CLIP ViT-B/16 image + CLIP text, frozen (paper)", "CLIP ViT-B/16 image + CLIP text, fine-tuned")


class _Conditioner:
    """Conditions a model on (image, prompt) pairs visited in image order.

    One image's encoding (an RGB model's image tokens, an RGB-D model's frame and points) is
    kept while its prompts are visited; prompt tokens are kept for the whole run.
    """

    def __init__(self, model, index: ShardIndex) -> None:
        self.model, self.index = model, index
        self.rgbd = getattr(model, "kind", "rgb") == "rgbd"
        self._image: int | None = None
        self._encoded = None
        self._text: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def _encode_image(self, image: int):
        if self.rgbd:
            from lapp_model.point_bank import index_frame

            frame = index_frame(self.index, image)
            return frame, self.model.frame_points(frame)
        encoder = self.model.image_encoder
        return encoder(encoder.preprocess(decode_image(self.index.image_bytes[image])))[0]

    def __call__(self, image: int, prompt: int):
        if image != self._image:
            self._image, self._encoded = image, self._encode_image(image)
        if self.rgbd:
            frame, points = self._encoded
            return self.model.condition(frame, self.index.prompts[prompt], points=points)
        if prompt not in self._text:
            tokens, mask = self.model.text_encoder([self.index.prompts[prompt]])
            self._text[prompt] = (tokens[0], mask[0])
        return self.model.network.condition(self._encoded, *self._text[prompt])


@torch.no_grad()
def predict(model, index: ShardIndex, rows: np.ndarray, batch_states: int = 4096) -> np.ndarray:
    """P(forbidden collision) for the given sample rows."""
    from tqdm import tqdm

    model.eval()
    probs = np.empty(len(rows), dtype=np.float32)
    keys = np.stack([index.sample_image[rows], index.sample_prompt[rows]], axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    groups = np.split(order, np.flatnonzero(np.any(np.diff(keys[order], axis=0) != 0, axis=1)) + 1)
    condition = _Conditioner(model, index)
    for group in tqdm(groups, desc="evaluate", unit="group", leave=False):
        predictor = condition(*(int(v) for v in keys[group[0]]))
        q = index.joints[index.sample_state[rows[group]]]
        for start in range(0, len(group), batch_states):
            probs[group[start:start + batch_states]] = predictor.prob(q[start:start + batch_states]).cpu().numpy()
    return probs


def _pct(m: dict, key: str = "accuracy") -> str:
    v = m.get(key, float("nan")) if m else float("nan")
    return "–" if v != v else f"{100 * v:.1f}"


def table1(results: dict) -> str:
    ns = ["0", "1", "2", "3", "4"]
    lines = ["| model | " + " | ".join(f"n={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for name, res in results.items():
        by_n = res["by_n_conditioned"]
        for key, label in (("accuracy", "acc"), ("balanced_accuracy", "bal. acc"), ("f1", "F1")):
            if name == "ground truth" and key != "accuracy":
                continue
            lines.append(f"| {name} ({label}) | " + " | ".join(_pct(by_n.get(n, {}), key) for n in ns) + " |")
    lines.append("| paper LACO (acc, its data) | " + " | ".join(f"{PAPER_TABLE1[n]:.1f}" for n in ns) + " |")
    return "\n".join(lines)


def simple_table(header: list[str], rows: dict[str, dict[str, dict]]) -> str:
    lines = ["| model | " + " | ".join(header) + " |", "|---|" + "---|" * len(header)]
    for name, cols in rows.items():
        cells = [f"{_pct(cols.get(h, {}))} / {_pct(cols.get(h, {}), 'balanced_accuracy')} / "
                 f"{_pct(cols.get(h, {}), 'f1')}" for h in header]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def evaluate_model(model, index: ShardIndex) -> dict:
    rows = index.select(SIM_TEST_SPLITS)
    probs = predict(model, index, rows)
    pred = probs > 0.5
    target = index.y_l[rows]
    split, kind, n = index.split[rows], index.prompt_kind[rows], index.n_conditioned[rows]
    default = kind == "default"
    seen = (split == "test") & default
    kinds = np.where(np.isin(kind, ["colour_true", "colour_false"]), "colour", kind)
    return {
        "overall": binary_metrics(pred[seen], target[seen]),
        "by_n_conditioned": grouped_metrics(pred[seen], target[seen], n[seen]),
        "by_prompt_kind": grouped_metrics(pred[split == "test"], target[split == "test"], kinds[split == "test"]),
        "by_colour_kind": grouped_metrics(pred[split == "test"], target[split == "test"], kind[split == "test"]),
        "by_split": grouped_metrics(pred[default], target[default], split[default]),
    }


def ground_truth(index: ShardIndex) -> dict:
    rows = index.select(["test"], ["default"])
    y = index.y_l[rows]
    return {"overall": binary_metrics(y, y), "by_n_conditioned": grouped_metrics(y, y, index.n_conditioned[rows])}


def _models_to_evaluate(args: argparse.Namespace) -> dict[str, Path]:
    """Table name -> exported model directory, from --model, --baseline and --ablation NAME=DIR."""
    models = {"LACO": args.model}
    if args.baseline:
        models["unconditioned baseline"] = args.baseline
    for item in args.ablation:
        name, _, path = item.partition("=")
        if not name or not path:
            raise UserInputError(f"--ablation {item!r}: expected NAME=DIR")
        models[name] = Path(path)
    return models


@user_errors
def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lapp_model.export import load as load_model
    from lapp_model.export import read_config, write_config

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--baseline", type=Path, help="the same network trained without language")
    parser.add_argument("--ablation", action="append", default=[], metavar="NAME=DIR",
                        help="more exported models for the backbone table")
    parser.add_argument("--write-into-model", action="store_true",
                        help="also record the summary in the model's config.json (not in DVC: that dir is an output "
                             "of the export stage)")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of an error")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(max(os.cpu_count() or 1, 1))

    models = _models_to_evaluate(args)
    loaded = {name: load_model(path) for name, path in models.items()}
    index = load_shard_index(args.shards, splits=SIM_TEST_SPLITS)
    results = {}
    for name, path in models.items():
        log.info("evaluating %s (%s)", name, path)
        results[name] = evaluate_model(loaded[name], index)
    gt = ground_truth(index)

    t1 = {"ground truth": gt, **{k: results[k] for k in results if k in ("LACO", "unconditioned baseline")}}
    lang = {"LACO": {k: v for k, v in results["LACO"]["by_prompt_kind"].items()}}
    unseen = {name: {"seen class, seen instance": r["by_split"].get("test", {}),
                     "seen class, unseen instance": r["by_split"].get("test_unseen_instance", {}),
                     "unseen class": r["by_split"].get("test_unseen_class", {})} for name, r in results.items()
              if name != "unconditioned baseline"}
    backbone = {}
    for name, path in models.items():
        if name == "unconditioned baseline":
            continue
        cfg = read_config(path)
        label = f"{name}: image {cfg['image_encoder']['kind']}, text {cfg['text_encoder']['kind']}"
        backbone[label] = {"test": results[name]["overall"]}
    clip_note = ("not run here: needs the pretrained CLIP ViT-B/16 weights, which cannot be downloaded on this "
                 "machine (see lapp_model.backbones: put open_clip_model.safetensors under $LAPP_WEIGHTS_DIR)")
    md = ["# LACO evaluation", "", f"Model: `{args.model}`; dataset: `{args.shards}`.",
          "Accuracy / balanced accuracy / F1 in %, predictions thresholded at 0.5.", "",
          "## 1. Accuracy per number of conditioned objects (test split, default prompts)", "", table1(t1), "",
          "## 2. Language generalisation (test split)", "",
          simple_table(["default", "synonym", "description", "colour"], lang), "",
          "## 3. Unseen objects (default prompts)", "",
          simple_table(["seen class, seen instance", "seen class, unseen instance", "unseen class"], unseen), "",
          "## 4. Backbones (test split, default prompts)", "", simple_table(["test"], backbone)]
    md += [f"| {row} | {clip_note} |" for row in CLIP_ROWS]
    args.out.mkdir(parents=True, exist_ok=True)
    metrics = {"ground_truth": gt, "models": results, "clip_rows": {row: clip_note for row in CLIP_ROWS}}
    write_json_atomic(args.out / "metrics.json", metrics)
    write_text_atomic(args.out / "tables.md", "\n".join(md) + "\n")
    summary = {"test_accuracy": results["LACO"]["overall"]["accuracy"],
               "test_balanced_accuracy": results["LACO"]["overall"]["balanced_accuracy"],
               "test_f1": results["LACO"]["overall"]["f1"],
               "accuracy_by_n_conditioned": {k: v["accuracy"] for k, v in results["LACO"]["by_n_conditioned"].items()}}
    write_json_atomic(args.out / "summary.json", summary)
    if args.write_into_model:
        config = read_config(args.model)
        config["metrics"] = {**config.get("metrics", {}), "evaluation": summary}
        write_config(args.model, config)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
