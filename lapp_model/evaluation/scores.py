"""Every table's metrics of one predictor on a shard index's test samples.

A model's probabilities and the point-cloud checker's verdicts are scored by the same
function, so their rows in the tables mean the same thing.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from lapp_data.image_codec import decode_depth_png
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model.checker.point_checker import PointChecker, forbidden_contact
from lapp_model.core.frame import RgbdFrame
from lapp_model.core.metrics import binary_metrics, grouped_metrics
from lapp_model.evaluation.predict import SharedInputs, predict
from lapp_model.inputs.point_bank import index_frame
from lapp_model.inputs.shard_index import ShardIndex


FrameSource = Callable[[int], tuple[RgbdFrame, np.ndarray]]
"""Image row -> (the frame, its segmentation mask): what the point-cloud checker reads."""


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

    rows = index.select(SIM_TEST_SPLITS)
    return scores(index, rows, point_checker_predict(checker or PointChecker(), index, rows, frames))


def shard_frames(index: ShardIndex) -> FrameSource:
    """Each test image's frame and mask, decoded from the shards."""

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
