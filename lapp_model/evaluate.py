"""Evaluate exported LACO models on a dataset's test splits, in the paper's table form.

    python -m lapp_model.evaluate --model models/laco_quick --shards datasets/shards --out outputs/eval \\
        [--baseline models/laco_nolang] [--blind models/laco_blind] [--rgb-only models/laco_quick_rgb] \\
        [--ablation "from-scratch text=models/laco_scratch"] [--point-checker] \
        [--sim2real-shards datasets/shards_s2r --twin-model models/laco_twin --finetuned-model models/laco_finetune]

Writes ``metrics.json``, ``summary.json`` (the ``--model``'s headline numbers) and ``tables.md``:

1. accuracy per number of conditioned objects (paper Table 1), with a ground-truth row
   (the labels scored against themselves, computed), the unconditioned baseline (the same
   network trained without language: it can only say "collides or not"), the blind network
   (``--blind``: a network trained on the same data that reads the prompt and the state but
   no scene, ``configs/laco_blind.yaml``: what the prompt and the arm alone predict) and the point-cloud
   checker (``lapp_model.point_checker``: the arm's primitives against the frame's depth
   points, the simulator's mask deciding which points the prompt allows; an oracle for
   grounding, so the gap to it is what grounding costs);
2. language generalisation: default / synonym / description / colour (Table 2);
3. unseen objects: seen class & instance / unseen instance / unseen class (Table 3);
4. backbones, accuracy per number of conditioned objects (Table 4): every model given but
   the two baselines, ``--rgb-only`` as "RGB-only LACO (today's quick profile)"; rows that need
   pretrained CLIP weights, which cannot be downloaded here, are listed as not run, with the
   reason;
5. sim to real (``--sim2real-shards DIR`` with ``--twin-model`` and ``--finetuned-model``): the
   general sim model (``--model``), the twin model and the twin model fine-tuned, on the twin test
   scenes and on the held-out proxy-real recordings of one rig, and the twin model's drop between
   them with the share that fine-tuning recovers (``lapp_model.sim2real_table``).

Each table quotes the paper's own row beside ours (``PAPER_TABLE1`` .. ``PAPER_TABLE4``, the
numbers as the paper prints them; they were measured on the paper's data, not this one).

Models of either kind (``network_kind`` ``rgb``: conditioned on the colour image; ``rgbd``:
on the colour, depth, camera pose and capture configuration) are scored the same way:
predictions condition once per (image, prompt) and batch all its states, the way a planner
queries LACO. An RGB-D model needs test images with depth, camera pose and capture joints
(colour-only episodes make shards without them). The point-cloud checker runs whenever every
test image carries those and its mask; ``--point-checker`` makes that a requirement (an
error otherwise).

A model directory given twice (``dvc.yaml`` gives ``models/laco_quick`` as ``--model`` and
again as the "pretrained text (MiniLM)" ablation) is evaluated once and shown once, under its
first name (``--model``, ``--baseline``, ``--blind``, ``--rgb-only``, then the ablations in order), with a
note naming the other.

Every model is loaded before the dataset is read, so a wrong ``--model`` is reported at once;
a bad model or dataset is one line on stderr and exit 1 (``-v``: the traceback).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from lapp_data.cli import UserInputError, user_errors
from lapp_data.files import write_json_atomic, write_text_atomic
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.metrics import binary_metrics, grouped_metrics
from lapp_model.scene_points import RgbdFrame
from lapp_model.shard_index import ShardIndex, decode_image, load_shard_index

log = logging.getLogger("lapp_model.evaluate")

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
BASELINE_ROW = "unconditioned baseline"
BLIND_ROW = "blind network (no image)"
BASELINES = (BASELINE_ROW, BLIND_ROW)
"""Table 1's learned baselines: scored like a model, shown in Table 1 only (not a backbone of Table 4)."""
RGB_ONLY_ROW = "RGB-only LACO (today's quick profile)"
POINT_CHECKER_ROW = "point-cloud checker (oracle masks)"

PROMPT_BATCH = 64
"""Prompts per text-encoder call in :meth:`SharedInputs.encode_prompts`."""

FrameSource = Callable[[int], tuple[RgbdFrame, np.ndarray]]
"""Image row -> (the frame, its segmentation mask): what the point-cloud checker reads."""


class SharedInputs:
    """What the models of one evaluation share, computed once for all of them.

    - A frozen text encoder's tokens of each prompt, for every model with that encoder (by
      fingerprint: the three models of ``dvc.yaml`` all read frozen MiniLM, ~20 ms a prompt,
      1,037 prompts on the default test splits). A trainable encoder's tokens are its model's own.
    - Each image's scene points (the RGB-D front end, :mod:`lapp_model.scene_points`), once per
      front-end config for every RGB-D model with it: a :class:`lapp_model.point_bank.PointBank`
      of the test images, built in ``workers`` processes and kept in the data cache as training
      keeps its own (``LAPP_CACHE_DIR``), so a rerun reads it back.

    Prompts are encoded in batches (``encode_prompts``) and each frame's points are the front
    end's own, so the predictions are the ones that conditioning one (image, prompt) at a time
    gives, to float rounding (a test checks it).
    """

    def __init__(self, index: ShardIndex, cache: Path | None = None, workers: int = 2) -> None:
        self.index, self.cache, self.workers = index, cache, workers
        self._tokens: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._banks: dict[str, object] = {}

    def prompt_tokens(self, model, prompt: int) -> tuple[torch.Tensor, torch.Tensor]:
        key = (self._encoder_key(model), prompt)
        if key not in self._tokens:
            self.encode_prompts(model, [prompt])
        return self._tokens[key]

    def encode_prompts(self, model, prompts, batch: int = PROMPT_BATCH) -> None:
        """Encode the ``prompts`` (ids) not known yet, ``batch`` at a time: MiniLM costs ~12 ms a
        call for one prompt on 2 cores, barely more for 64 (padding is masked, so a prompt's
        tokens are the ones it gets alone, to float rounding)."""
        encoder, key = model.text_encoder, self._encoder_key(model)
        todo = sorted(p for p in {int(p) for p in prompts} if (key, p) not in self._tokens)
        for start in range(0, len(todo), batch):
            chunk = todo[start:start + batch]
            tokens, mask = encoder([self.index.prompts[p] for p in chunk])
            for row, p in enumerate(chunk):
                self._tokens[(key, p)] = (tokens[row], mask[row])

    @staticmethod
    def _encoder_key(model):
        """A frozen encoder's tokens serve every model with that encoder; a trainable one's are its model's."""
        encoder = model.text_encoder
        return encoder.fingerprint if not encoder.trainable else id(model)

    def points(self, model):
        """The test images' points through an RGB-D ``model``'s front end."""
        import json
        from dataclasses import asdict

        from lapp_data.cache import cache_dir
        from lapp_model.point_bank import PointBank

        net = model.config.network
        key = json.dumps([asdict(net.kinematics), asdict(net.points)], sort_keys=True)
        if key not in self._banks:
            root = self.cache if self.cache is not None else cache_dir("features") / "points"
            self._banks[key] = PointBank.build(self.index, net.kinematics, net.points, root, workers=self.workers)
        return self._banks[key]


class _Conditioner:
    """Conditions a model on (image, prompt) pairs visited in image order.

    A model's encoding of the image (an RGB model's image tokens, an RGB-D model's
    :class:`lapp_model.rgbd_network.FrameEncoding`) is kept while its image's prompts are visited;
    prompt tokens and an RGB-D model's points come from the evaluation's :class:`SharedInputs`.
    """

    def __init__(self, model, shared: SharedInputs) -> None:
        self.model, self.shared, self.index = model, shared, shared.index
        self.rgbd = getattr(model, "kind", "rgb") == "rgbd"
        self.points = shared.points(model) if self.rgbd else None
        if self.rgbd:
            model.check_wording()
        self._image: int | None = None
        self._encoded = None

    def _encode_image(self, image: int):
        encoder = self.model.image_encoder
        return encoder(encoder.preprocess(decode_image(self.index.image_bytes[image])))[0]

    def __call__(self, image: int, prompt: int):
        if self.rgbd:  # RgbdLacoModel.condition, with the shared points and tokens
            bank, net = self.points, self.model.network
            if image != self._image:
                self._image = image
                self._encoded = net.encode_frame(bank.xyz[image], bank.rgb[image], bank.valid[image],
                                                 float(bank.table_height[image]))
            tokens, mask = self.shared.prompt_tokens(self.model, prompt) if net.cfg.use_language else (None, None)
            return net.condition_encoded(self._encoded, tokens, mask)
        if image != self._image:
            self._image, self._encoded = image, self._encode_image(image)
        return self.model.network.condition(self._encoded, *self.shared.prompt_tokens(self.model, prompt))


@torch.no_grad()
def predict(model, index: ShardIndex, rows: np.ndarray, batch_states: int = 4096,
            shared: SharedInputs | None = None) -> np.ndarray:
    """P(forbidden collision) for the given sample rows (``shared``: what other models of the same
    evaluation have already computed)."""
    from tqdm import tqdm

    model.eval()
    probs = np.empty(len(rows), dtype=np.float32)
    keys = np.stack([index.sample_image[rows], index.sample_prompt[rows]], axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    groups = np.split(order, np.flatnonzero(np.any(np.diff(keys[order], axis=0) != 0, axis=1)) + 1)
    shared = shared if shared is not None else SharedInputs(index)
    if _reads_prompts(model):
        shared.encode_prompts(model, np.unique(keys[:, 1]))
    condition = _Conditioner(model, shared)
    for group in tqdm(groups, desc="evaluate", unit="group", leave=False):
        predictor = condition(*(int(v) for v in keys[group[0]]))
        q = index.joints[index.sample_state[rows[group]]]
        for start in range(0, len(group), batch_states):
            probs[group[start:start + batch_states]] = predictor.prob(q[start:start + batch_states]).cpu().numpy()
    return probs


def _reads_prompts(model) -> bool:
    """Whether conditioning reads the prompt's tokens (an RGB-D no-language model's does not)."""
    return model.network.cfg.use_language if getattr(model, "kind", "rgb") == "rgbd" else True


def _pct(m: dict, key: str = "accuracy") -> str:
    v = m.get(key, float("nan")) if m else float("nan")
    return "–" if np.isnan(v) else f"{100 * v:.1f}"


def _paper(value: float | None) -> str:
    """A number as the paper prints it (82.9, 77.18)."""
    return "–" if value is None else (f"{value:.1f}" if round(value, 1) == value else f"{value:.2f}")


METRIC_LABELS = (("accuracy", "acc"), ("balanced_accuracy", "bal. acc"), ("f1", "F1"))


def per_n_table(rows: dict[str, tuple[dict, tuple[str, ...]]], paper: dict[str, dict[str, float]]) -> str:
    """Rows ``name -> (metrics by n_conditioned, metric keys to show)``, then the paper's rows."""
    lines = ["| model | " + " | ".join(f"n={n}" for n in N_CONDITIONED) + " |", "|---|" + "---|" * len(N_CONDITIONED)]
    labels = dict(METRIC_LABELS)
    for name, (by_n, keys) in rows.items():
        for key in keys:
            lines.append(f"| {name} ({labels[key]}) | " + " | ".join(_pct(by_n.get(n, {}), key) for n in N_CONDITIONED)
                         + " |")
    for name, by_n in paper.items():
        lines.append(f"| paper {name} (acc, its data) | " + " | ".join(_paper(by_n.get(n)) for n in N_CONDITIONED)
                     + " |")
    return "\n".join(lines)


def simple_table(header: list[str], rows: dict[str, dict[str, dict]], paper: dict[str, float] | None = None) -> str:
    lines = ["| model | " + " | ".join(header) + " |", "|---|" + "---|" * len(header)]
    for name, cols in rows.items():
        cells = [f"{_pct(cols.get(h, {}))} / {_pct(cols.get(h, {}), 'balanced_accuracy')} / "
                 f"{_pct(cols.get(h, {}), 'f1')}" for h in header]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if paper:
        lines.append("| paper LACO (acc only, its data) | " + " | ".join(_paper(paper.get(h)) for h in header) + " |")
    return "\n".join(lines)


def scores(index: ShardIndex, rows: np.ndarray, probs: np.ndarray) -> dict:
    """Every table's metrics of one predictor's P(forbidden collision) on the sample ``rows``."""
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


def evaluate_model(model, index: ShardIndex, shared: SharedInputs | None = None) -> dict:
    rows = index.select(SIM_TEST_SPLITS)
    return scores(index, rows, predict(model, index, rows, shared=shared))


def point_checker_predict(checker, index: ShardIndex, rows: np.ndarray, frames: FrameSource) -> np.ndarray:
    """The point-cloud checker's verdict (0 or 1) for the given sample rows.

    Each image's states are checked once against its objects; a sample's verdict is then
    its state's contacts under its own allowed set (``ShardIndex.sample_allowed``).
    """
    from tqdm import tqdm

    from lapp_model.point_checker import forbidden_contact

    probs = np.empty(len(rows), dtype=np.float32)
    image = index.sample_image[rows]
    order = np.argsort(image, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(image[order])) + 1)
    for group in tqdm(groups, desc="point-cloud checker", unit="image", leave=False):
        check = checker.frame_check(*frames(int(image[group[0]])))
        states, inverse = np.unique(index.sample_state[rows[group]], return_inverse=True)
        objects, table = check.clearances(index.joints[states])
        probs[group] = forbidden_contact(objects[inverse], table[inverse], index.sample_allowed[rows[group]])
    return probs


def evaluate_point_checker(index: ShardIndex, frames: FrameSource, checker=None) -> dict:
    """The point-cloud checker's metrics, in the same form as a model's (``evaluate_model``)."""
    from lapp_model.point_checker import PointChecker

    rows = index.select(SIM_TEST_SPLITS)
    return scores(index, rows, point_checker_predict(checker or PointChecker(), index, rows, frames))


def shard_frames(index: ShardIndex) -> FrameSource:
    """Each test image's frame and mask, decoded from the shards."""
    from lapp_data.image_codec import decode_depth_png
    from lapp_model.point_bank import index_frame

    return lambda i: (index_frame(index, i), decode_depth_png(index.image_segmentation[i]))


def missing_geometry(index: ShardIndex, masks: bool) -> str | None:
    """Why the test images cannot condition an RGB-D model (``masks``: or feed the point-cloud
    checker), or None when every one can."""
    n = len(index.image_depth)
    gaps = {"no depth": sum(d is None for d in index.image_depth),
            "no camera pose": int((~np.isfinite(np.asarray(index.image_camera_to_base).reshape(n, -1)).all(1)).sum()),
            "no capture joints": int((~np.isfinite(np.asarray(index.image_capture_joints)).all(1)).sum())}
    if masks:
        gaps["no segmentation mask"] = sum(m is None for m in index.image_segmentation)
    found = [f"{count} of {n} test images have {what}" for what, count in gaps.items() if count]
    return "; ".join(found) or None


def ground_truth(index: ShardIndex) -> dict:
    rows = index.select(["test"], ["default"])
    y = index.y_l[rows]
    return {"overall": binary_metrics(y, y), "by_n_conditioned": grouped_metrics(y, y, index.n_conditioned[rows])}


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
    """Table 5's loaded models by row (``lapp_model.sim2real_table``): --model as the general sim
    model, then --twin-model and --finetuned-model; empty without --sim2real-shards."""
    from lapp_model.export import load as load_model
    from lapp_model.sim2real_table import FINETUNED_ROW, GENERAL_ROW, TWIN_ROW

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
    seen = ("RGB-D points" if config.get("network_kind", "rgb") == "rgbd"
            else f"image {config['image_encoder']['kind']}")
    return f"{seen}, text {config['text_encoder']['kind']}"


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
    parser.add_argument("--blind", type=Path, metavar="DIR",
                        help=f"a network trained on the same data without the scene (configs/laco_blind.yaml), "
                             f"Table 1's {BLIND_ROW!r} row")
    parser.add_argument("--rgb-only", type=Path, metavar="DIR",
                        help=f"an RGB-only LACO (the quick profile before RGB-D), Table 4's {RGB_ONLY_ROW!r} row")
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
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(max(os.cpu_count() or 1, 1))

    models, aliases = models_to_evaluate(args)
    loaded = {name: load_model(path) for name, path in models.items()}
    sim2real_models = sim2real_rows(args, loaded)
    index = load_shard_index(args.shards, splits=SIM_TEST_SPLITS)
    for name, model in loaded.items():
        why = getattr(model, "kind", "rgb") == "rgbd" and missing_geometry(index, masks=False)
        if why:
            raise UserInputError(f"{models[name]} ({name}) is an RGB-D model, but in {args.shards} {why}")
    results = {}
    shared = SharedInputs(index)
    for name, path in models.items():
        log.info("evaluating %s (%s)", name, path)
        results[name] = evaluate_model(loaded[name], index, shared)
    checker_missing = missing_geometry(index, masks=True)
    if checker_missing and args.point_checker:
        raise UserInputError(f"--point-checker: in {args.shards} {checker_missing}")
    if checker_missing:
        log.info("no point-cloud checker rows: %s", checker_missing)
    else:
        log.info("evaluating the %s", POINT_CHECKER_ROW)
        checker = evaluate_point_checker(index, shard_frames(index))
    gt = ground_truth(index)

    t1 = {"ground truth": (gt["by_n_conditioned"], ("accuracy",))}
    t1.update({name: (results[name]["by_n_conditioned"], tuple(k for k, _ in METRIC_LABELS))
               for name in ("LACO", BASELINE_ROW) if name in results})
    if BLIND_ROW in results:
        t1[BLIND_ROW] = (results[BLIND_ROW]["by_n_conditioned"], ("accuracy", "balanced_accuracy"))
    with_checker = {name: r for name, r in results.items() if name not in BASELINES}
    if not checker_missing:
        t1[POINT_CHECKER_ROW] = (checker["by_n_conditioned"], ("accuracy", "balanced_accuracy"))
        with_checker[POINT_CHECKER_ROW] = checker
    lang = {name: r["by_prompt_kind"] for name, r in with_checker.items() if name in ("LACO", POINT_CHECKER_ROW)}
    unseen = {name: {"seen class, seen instance": r["by_split"].get("test", {}),
                     "seen class, unseen instance": r["by_split"].get("test_unseen_instance", {}),
                     "unseen class": r["by_split"].get("test_unseen_class", {})} for name, r in with_checker.items()}
    backbone = {f"{name}: {_backbone(read_config(models[name]))}": (results[name]["by_n_conditioned"], ("accuracy",))
                for name in results if name not in BASELINES}
    clip_note = ("not run here: needs the pretrained CLIP ViT-B/16 weights, which cannot be downloaded on this "
                 "machine (see lapp_model.backbones: put open_clip_model.safetensors under $LAPP_WEIGHTS_DIR)")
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
    md += [f"| {row} | {clip_note} |" + " |" * (len(N_CONDITIONED) - 1) for row in CLIP_ROWS]
    if not checker_missing:
        md += ["", (f"The {POINT_CHECKER_ROW} reads no language: the mask and each sample's allowed set stand in "
                    "for grounding, so its Table 2 row differs from its Table 1 numbers only by which samples each "
                    "kind has.")]
    if notes:
        md += [""] + notes
    sim2real = None
    if sim2real_models:
        from lapp_model.sim2real_table import SIM2REAL_SPLITS, evaluate_sim2real, table5_markdown

        index5 = load_shard_index(args.sim2real_shards, splits=SIM2REAL_SPLITS)
        why = missing_geometry(index5, masks=False)
        if why:
            raise UserInputError(f"--sim2real-shards {args.sim2real_shards}: {why}")
        log.info("Table 5 on %s", args.sim2real_shards)
        sim2real = evaluate_sim2real(sim2real_models, index5)
        md += ["", "## 5. Sim to real (twin test vs proxy-real test, default prompts)", "",
               table5_markdown(sim2real, str(args.sim2real_shards))]
    args.out.mkdir(parents=True, exist_ok=True)
    metrics = {"ground_truth": gt, "models": results, "clip_rows": {row: clip_note for row in CLIP_ROWS},
               "paper": {"table1": PAPER_TABLE1, "table2": PAPER_TABLE2, "table3": PAPER_TABLE3,
                         "table4": PAPER_TABLE4},
               "same_model_as": {other: name for name, others in aliases.items() for other in others}}
    if not checker_missing:
        metrics["point_checker"] = checker
    if sim2real is not None:
        from dataclasses import asdict

        from lapp_model.sim2real_table import gap

        metrics["sim2real"] = {"shards": str(args.sim2real_shards), "models": sim2real,
                               "gap": asdict(gap(sim2real))}
    write_json_atomic(args.out / "metrics.json", metrics)
    write_text_atomic(args.out / PER_N_CSV, per_n_csv({**{name: r for name, r in results.items()},
                                                       **({POINT_CHECKER_ROW: checker} if not checker_missing else {})}))
    write_text_atomic(args.out / "tables.md", "\n".join(md) + "\n")
    summary = {"test_accuracy": results["LACO"]["overall"]["accuracy"],
               "test_balanced_accuracy": results["LACO"]["overall"]["balanced_accuracy"],
               "test_f1": results["LACO"]["overall"]["f1"],
               "accuracy_by_n_conditioned": {k: v["accuracy"] for k, v in results["LACO"]["by_n_conditioned"].items()}}
    if sim2real is not None:
        from dataclasses import asdict

        from lapp_model.sim2real_table import gap

        summary["sim2real"] = {**asdict(gap(sim2real)), "real_test_accuracy": {
            name: by_split["real_test"]["overall"].get("accuracy") for name, by_split in sim2real.items()}}
    write_json_atomic(args.out / "summary.json", summary)
    if args.write_into_model:
        config = read_config(args.model)
        config["metrics"] = {**config.get("metrics", {}), "evaluation": summary}
        write_config(args.model, config)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
