"""The three kinds of split, named apart: category, render and dataset.

A word "split" meant three things in this project; each now has its own type, and every
module imports these instead of retyping the strings:

- ``CategorySplit``: which catalog categories a class belongs to (``lapp_sim.catalog``):
  the paper's training classes, the held-out classes, the YCB twins of the real objects.
- ``RenderSplit``: what a scene was made for (``SceneSpec.render_split``). ``sim_render``
  renders the ``SimRenderSplit`` s (train classes, their held-out instances, the held-out
  classes, the real-object twins); ``ingest_real`` records its scenes as ``real``.
- ``DatasetSplit``: where a scene's rows go in the shards (the ``split`` column of the
  ``scenes`` table), assigned by ``lapp_data.shards.assign_split``: held-out renders go to
  their test split, every other scene to train / val / test by a hash of its id, with the
  prefix of its source (``twin_``, ``real_``).
"""

from __future__ import annotations

from typing import Literal, get_args

CategorySplit = Literal["train", "held_out", "real_twin"]
SimRenderSplit = Literal["train", "unseen_instance", "unseen_class", "twin"]
RenderSplit = Literal["train", "unseen_instance", "unseen_class", "twin", "real"]
DatasetSplit = Literal["train", "val", "test", "test_unseen_instance", "test_unseen_class",
                       "twin_train", "twin_val", "twin_test", "real_train", "real_val", "real_test"]

CATEGORY_SPLITS: tuple[CategorySplit, ...] = get_args(CategorySplit)
SIM_RENDER_SPLITS: tuple[SimRenderSplit, ...] = get_args(SimRenderSplit)
RENDER_SPLITS: tuple[RenderSplit, ...] = get_args(RenderSplit)
DATASET_SPLITS: tuple[DatasetSplit, ...] = get_args(DatasetSplit)

HELD_OUT_SPLITS: dict[RenderSplit, DatasetSplit] = {"unseen_instance": "test_unseen_instance",
                                                    "unseen_class": "test_unseen_class"}
"""Render split -> dataset split, for scenes made only for evaluation."""
SIM_TEST_SPLITS: tuple[DatasetSplit, ...] = ("test", "test_unseen_instance", "test_unseen_class")
"""The simulated test splits: the paper's tables are scored on them, planning draws its scenes from them."""
EVAL_SPLITS: tuple[DatasetSplit, ...] = (*SIM_TEST_SPLITS, "twin_test", "real_test")
"""Splits that also get the synonym / description / colour prompt variants."""
CATEGORY_RENDER_SPLIT: dict[CategorySplit, SimRenderSplit] = {"train": "train", "held_out": "unseen_class",
                                                              "real_twin": "twin"}
"""The render split whose scenes draw seen instances of each category split (``pipelines.preview``)."""

__all__ = [
    "CATEGORY_RENDER_SPLIT", "CATEGORY_SPLITS", "DATASET_SPLITS", "EVAL_SPLITS", "HELD_OUT_SPLITS", "RENDER_SPLITS",
    "SIM_RENDER_SPLITS", "SIM_TEST_SPLITS", "CategorySplit", "DatasetSplit", "RenderSplit", "SimRenderSplit",
]
