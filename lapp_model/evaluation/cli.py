"""Evaluate exported LACO models on a dataset's test splits, in the paper's table form.

    python -m lapp_model.evaluation --model models/laco_rgbd_quick --shards datasets/shards --out outputs/eval

Optional rows: ``--baseline models/laco_rgbd_nolang``, ``--blind models/laco_blind``,
``--rgb-only models/laco_rgb_quick``, ``--ablation NAME=DIR`` (more backbones), ``--point-checker``;
Table 5: ``--sim2real-shards datasets/shards_s2r --twin-model models/laco_twin
--finetuned-model models/laco_finetune`` (the DVC stage ``evaluate`` passes all but ``--ablation``).

Writes ``metrics.json``, ``summary.json`` (the ``--model``'s headline numbers) and ``tables.md``:

1. accuracy per number of conditioned objects (paper Table 1), with a ground-truth row
   (the labels scored against themselves, computed), the no-language baseline (the same
   network trained without language: it can only say "collides or not"), the blind network
   (``--blind``: a network trained on the same data that reads the prompt and the state but
   no scene, ``configs/laco_blind.yaml``: what the prompt and the arm alone predict) and the point-cloud
   checker (``lapp_model.checker.point_checker``: the arm's primitives against the frame's depth
   points, the simulator's mask deciding which points the prompt allows; an oracle for
   grounding, so the gap to it is what grounding costs);
2. language generalisation: default / synonym / description / colour (Table 2);
3. unseen objects: seen class & instance / unseen instance / unseen class (Table 3);
4. backbones, accuracy per number of conditioned objects (Table 4): every model given but
   the two baselines, ``--rgb-only`` as ``RGB_ONLY_ROW``; rows that need
   pretrained CLIP weights, which cannot be downloaded here, are listed as not run, with the
   reason;
5. sim to real (``--sim2real-shards DIR`` with ``--twin-model`` and ``--finetuned-model``): the
   general sim model (``--model``), the twin model and the twin model fine-tuned, on the twin test
   scenes and on the held-out proxy-real recordings of one rig, and the twin model's drop between
   them with the share that fine-tuning recovers (``lapp_model.evaluation.sim2real``).

Each table quotes the paper's own row beside ours (``PAPER_TABLE1`` .. ``PAPER_TABLE4``, the
numbers as the paper prints them; they were measured on the paper's data, not this one).

Models of either kind (``kind`` ``rgb``: conditioned on the colour image; ``rgbd``:
on the colour, depth, camera pose and capture configuration) are scored the same way:
predictions condition once per (image, prompt) and batch all its states, the way a planner
queries LACO. An RGB-D model needs test images with depth, camera pose and capture joints
(colour-only episodes make shards without them). The point-cloud checker runs whenever every
test image carries those and its mask; ``--point-checker`` makes that a requirement (an
error otherwise).

A model directory given twice (say as ``--model`` and again as an ``--ablation``) is evaluated
once and shown once, under its first name (``--model``, ``--baseline``, ``--blind``, ``--rgb-only``, then the ablations in order), with a
note naming the other.

Every model is loaded before the dataset is read, so a wrong ``--model`` is reported at once;
a bad model or dataset is one line on stderr and exit 1 (``-v``: the traceback).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.cli import UserInputError, command_parser, setup_logging, user_errors
from lapp_data.files import write_json_atomic, write_text_atomic
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.evaluation.predict import SharedInputs
from lapp_model.evaluation.scores import (evaluate_model, evaluate_point_checker, ground_truth, missing_geometry,
                                          shard_frames)
from lapp_model.evaluation.sim2real import (FINETUNED_ROW, GENERAL_ROW, SIM2REAL_SPLITS, TWIN_ROW, evaluate_sim2real, gap,
                                            table5_markdown)
from lapp_model.evaluation.tables import (BASELINE_ROW, BASELINES, BLIND_ROW, CLIP_ROWS, METRIC_LABELS, N_CONDITIONED,
                                          PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3, PAPER_TABLE4, PER_N_CSV,
                                          POINT_CHECKER_ROW, RGB_ONLY_ROW, per_n_csv, per_n_table, simple_table)
from lapp_model.export import load as load_model
from lapp_model.export import read_config, write_config
from lapp_model.inputs.shard_index import load_shard_index

log = logging.getLogger("lapp_model.evaluation.cli")

CLIP_NOTE = ("not run here: needs the pretrained CLIP ViT-B/16 weights, which cannot be downloaded on this "
             "machine (see lapp_model.backbones: put open_clip_model.safetensors under $LAPP_WEIGHTS_DIR)")
"""Why Table 4's CLIP rows are empty on this machine."""


def models_to_evaluate(args: argparse.Namespace) -> tuple[dict[str, Path], dict[str, list[str]]]:
    """Row name -> exported model directory (from --model, --baseline, --blind, --rgb-only and
    --ablation NAME=DIR), and for each row the other names its directory was given under.

    A directory given twice is one model: it keeps its first name (in the order above) and
    is evaluated once.
    """
    given = [("LACO", args.model)]
    if args.baseline:
        given.append((BASELINE_ROW, args.baseline))
    if args.blind:
        given.append((BLIND_ROW, args.blind))
    if args.rgb_only:
        given.append((RGB_ONLY_ROW, args.rgb_only))
    for item in args.ablation:
        name, _, path = item.partition("=")
        if not name or not path:
            raise UserInputError(f"--ablation {item!r}: expected NAME=DIR")
        given.append((name, Path(path)))
    models: dict[str, Path] = {}
    aliases: dict[str, list[str]] = {}
    first_name: dict[Path, str] = {}
    given_as: dict[str, Path] = {}
    for name, path in given:
        if name in given_as:
            raise UserInputError(f"--ablation {name}={path}: the row name {name!r} is already {given_as[name]}")
        given_as[name] = Path(path)
        key = Path(path).resolve()
        if key in first_name:
            aliases[first_name[key]].append(name)
            log.info("%s is %s (%s): evaluated once, shown as %s", name, first_name[key], path, first_name[key])
            continue
        first_name[key], models[name], aliases[name] = name, Path(path), []
    return models, aliases


def sim2real_rows(args: argparse.Namespace, loaded: dict) -> dict:
    """Table 5's loaded models by row (``lapp_model.evaluation.sim2real``): --model as the general sim
    model, then --twin-model and --finetuned-model; empty without --sim2real-shards."""
    if args.sim2real_shards is None:
        for flag in ("twin_model", "finetuned_model"):
            if getattr(args, flag) is not None:
                raise UserInputError(f"--{flag.replace('_', '-')}: needs --sim2real-shards (Table 5's dataset)")
        return {}
    rows = {GENERAL_ROW: loaded["LACO"]}
    for row, path in ((TWIN_ROW, args.twin_model), (FINETUNED_ROW, args.finetuned_model)):
        if path is not None:
            rows[row] = load_model(path)
    return rows


def _backbone(config: dict) -> str:
    """What a model sees, from its export config."""
    seen = ("RGB-D points" if config["kind"] == "rgbd"
            else f"image {config['image_encoder']['kind']}")
    return f"{seen}, text {config['text_encoder']['kind']}"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = command_parser("lapp_model.evaluation", __doc__, details="lapp_model.evaluation.cli")
    parser.add_argument("--model", type=Path, required=True, metavar="DIR", help="the exported model, the LACO row")
    parser.add_argument("--shards", type=Path, required=True, metavar="DIR", help="the dataset (its test splits)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="where tables.md, metrics.json, summary.json and accuracy_by_n.csv go")
    parser.add_argument("--baseline", type=Path, metavar="DIR",
                        help=f"the same network trained without the prompt, Table 1's {BASELINE_ROW!r} row")
    parser.add_argument("--blind", type=Path, metavar="DIR",
                        help=f"a network trained on the same data without the scene (configs/laco_blind.yaml), "
                             f"Table 1's {BLIND_ROW!r} row")
    parser.add_argument("--rgb-only", type=Path, metavar="DIR",
                        help=f"an RGB-only LACO (configs/laco_rgb_quick.yaml), Table 4's {RGB_ONLY_ROW!r} row")
    parser.add_argument("--ablation", action="append", default=[], metavar="NAME=DIR",
                        help="more exported models for the backbone table")
    parser.add_argument("--point-checker", action="store_true",
                        help="require the point-cloud checker's rows (an error if the test images lack depth, mask, "
                             "camera pose or capture joints; without this flag the rows are added when they can be)")
    parser.add_argument("--sim2real-shards", type=Path, metavar="DIR",
                        help="Table 5: a sim-to-real dataset (twin scenes and recordings of one rig, with twin_test "
                             "and real_test splits) on which --model, --twin-model and --finetuned-model are scored")
    parser.add_argument("--twin-model", type=Path, metavar="DIR", help="Table 5's twin model (configs/laco_twin.yaml)")
    parser.add_argument("--finetuned-model", type=Path, metavar="DIR",
                        help="Table 5's twin model fine-tuned on recordings (configs/laco_finetune.yaml)")
    parser.add_argument("--write-into-model", action="store_true",
                        help="also record the summary in the model's config.json (not in DVC: that dir is an output "
                             "of the export stage)")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of an error")
    return parser.parse_args(argv)


def tables_1_to_4(args: argparse.Namespace, models: dict[str, Path], aliases: dict[str, list[str]], results: dict,
                  checker: dict | None, gt: dict) -> list[str]:
    """``tables.md`` up to Table 4: each table's rows (ours, then the paper's) and the notes
    (``checker`` None: the frames lack what the point-cloud checker needs, no rows for it)."""
    t1 = {"ground truth": (gt["by_n_conditioned"], ("accuracy",))}
    t1.update({name: (results[name]["by_n_conditioned"], tuple(k for k, _ in METRIC_LABELS))
               for name in ("LACO", BASELINE_ROW) if name in results})
    if BLIND_ROW in results:
        t1[BLIND_ROW] = (results[BLIND_ROW]["by_n_conditioned"], ("accuracy", "balanced_accuracy"))
    with_checker = {name: r for name, r in results.items() if name not in BASELINES}
    if checker is not None:
        t1[POINT_CHECKER_ROW] = (checker["by_n_conditioned"], ("accuracy", "balanced_accuracy"))
        with_checker[POINT_CHECKER_ROW] = checker
    lang = {name: r["by_prompt_kind"] for name, r in with_checker.items() if name in ("LACO", POINT_CHECKER_ROW)}
    unseen = {name: {"seen class, seen instance": r["by_split"].get("test", {}),
                     "seen class, unseen instance": r["by_split"].get("test_unseen_instance", {}),
                     "unseen class": r["by_split"].get("test_unseen_class", {})} for name, r in with_checker.items()}
    backbone = {f"{name}: {_backbone(read_config(models[name]))}": (results[name]["by_n_conditioned"], ("accuracy",))
                for name in results if name not in BASELINES}
    notes = [f"`{other}` is the same model as `{name}` (`{models[name]}`): evaluated once, shown as {name}."
             for name, others in aliases.items() for other in others]
    md = ["# LACO evaluation", "", f"Model: `{args.model}`; dataset: `{args.shards}`.",
          ("Accuracy / balanced accuracy / F1 in %, predictions thresholded at 0.5. The paper's rows are its own "
           "numbers on its data (its Tables 1 to 4), quoted for reference."), "",
          "## 1. Accuracy per number of conditioned objects (test split, default prompts)", "",
          per_n_table(t1, PAPER_TABLE1), "",
          "## 2. Language generalisation (test split)", "",
          simple_table(["default", "synonym", "description", "colour"], lang, PAPER_TABLE2), "",
          "## 3. Unseen objects (default prompts)", "",
          simple_table(["seen class, seen instance", "seen class, unseen instance", "unseen class"], unseen,
                       PAPER_TABLE3), "",
          "## 4. Backbones (test split, default prompts, accuracy)", "", per_n_table(backbone, PAPER_TABLE4)]
    md += [f"| {row} | {CLIP_NOTE} |" + " |" * (len(N_CONDITIONED) - 1) for row in CLIP_ROWS]
    if checker is not None:
        md += ["", (f"The {POINT_CHECKER_ROW} reads no language: the mask and each sample's allowed set stand in "
                    "for grounding, so its Table 2 row differs from its Table 1 numbers only by which samples each "
                    "kind has.")]
    if notes:
        md += [""] + notes
    return md


def table_5(args: argparse.Namespace, sim2real_models: dict) -> tuple[dict | None, list[str]]:
    """Table 5 (``--sim2real-shards``): the results per model and split, and its markdown lines."""
    md: list[str] = []
    sim2real = None
    if sim2real_models:
        index5 = load_shard_index(args.sim2real_shards, splits=SIM2REAL_SPLITS)
        why = missing_geometry(index5, masks=False)
        if why:
            raise UserInputError(f"--sim2real-shards {args.sim2real_shards}: {why}")
        log.info("Table 5 on %s", args.sim2real_shards)
        sim2real = evaluate_sim2real(sim2real_models, index5)
        md += ["", "## 5. Sim to real (twin test vs proxy-real test, default prompts)", "",
               table5_markdown(sim2real, str(args.sim2real_shards))]
    return sim2real, md


def write_outputs(args: argparse.Namespace, md: list[str], results: dict, checker: dict | None, gt: dict,
                  aliases: dict[str, list[str]], sim2real: dict | None) -> None:
    """``metrics.json`` (every figure), ``accuracy_by_n.csv`` (the DVC plot), ``tables.md`` and
    ``summary.json`` (the headline figures, the DVC metrics)."""
    args.out.mkdir(parents=True, exist_ok=True)
    metrics = {"ground_truth": gt, "models": results, "clip_rows": {row: CLIP_NOTE for row in CLIP_ROWS},
               "paper": {"table1": PAPER_TABLE1, "table2": PAPER_TABLE2, "table3": PAPER_TABLE3,
                         "table4": PAPER_TABLE4},
               "same_model_as": {other: name for name, others in aliases.items() for other in others}}
    if checker is not None:
        metrics["point_checker"] = checker
    if sim2real is not None:
        metrics["sim2real"] = {"shards": str(args.sim2real_shards), "models": sim2real,
                               "gap": asdict(gap(sim2real))}
    write_json_atomic(args.out / "metrics.json", metrics)
    write_text_atomic(args.out / PER_N_CSV, per_n_csv({**{name: r for name, r in results.items()},
                                                       **({POINT_CHECKER_ROW: checker} if checker is not None else {})}))
    write_text_atomic(args.out / "tables.md", "\n".join(md) + "\n")
    summary = {"test_accuracy": results["LACO"]["overall"]["accuracy"],
               "test_balanced_accuracy": results["LACO"]["overall"]["balanced_accuracy"],
               "test_f1": results["LACO"]["overall"]["f1"],
               "accuracy_by_n_conditioned": {k: v["accuracy"] for k, v in results["LACO"]["by_n_conditioned"].items()}}
    if sim2real is not None:
        summary["sim2real"] = {**asdict(gap(sim2real)), "real_test_accuracy": {
            name: by_split["real_test"]["overall"].get("accuracy") for name, by_split in sim2real.items()}}
    write_json_atomic(args.out / "summary.json", summary)
    if args.write_into_model:
        config = read_config(args.model)
        config["metrics"] = {**config.get("metrics", {}), "evaluation": summary}
        write_config(args.model, config)


@user_errors
def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    args = parse_args(argv)
    setup_logging(timestamps=False)
    torch.set_num_threads(max(os.cpu_count() or 1, 1))

    models, aliases = models_to_evaluate(args)
    loaded = {name: load_model(path) for name, path in models.items()}
    sim2real_models = sim2real_rows(args, loaded)
    index = load_shard_index(args.shards, splits=SIM_TEST_SPLITS)
    for name, model in loaded.items():
        why = model.kind == "rgbd" and missing_geometry(index, masks=False)
        if why:
            raise UserInputError(f"{models[name]} ({name}) is an RGB-D model, but in {args.shards} {why}")
    results = {}
    shared = SharedInputs(index)
    for name, path in models.items():
        log.info("evaluating %s (%s)", name, path)
        results[name] = evaluate_model(loaded[name], index, shared)
    checker, checker_missing = None, missing_geometry(index, masks=True)
    if checker_missing and args.point_checker:
        raise UserInputError(f"--point-checker: in {args.shards} {checker_missing}")
    if checker_missing:
        log.info("no point-cloud checker rows: %s", checker_missing)
    else:
        log.info("evaluating the %s", POINT_CHECKER_ROW)
        checker = evaluate_point_checker(index, shard_frames(index))
    gt = ground_truth(index)

    md = tables_1_to_4(args, models, aliases, results, checker, gt)
    sim2real, table5_md = table_5(args, sim2real_models)
    md += table5_md
    write_outputs(args, md, results, checker, gt, aliases, sim2real)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
