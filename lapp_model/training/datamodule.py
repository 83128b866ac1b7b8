"""The DataModule over LAPP shards: datasets of samples or contexts, and their loaders.

Batches carry indices (which image, which prompt) plus the state and labels; the module
turns indices into tokens. With a frozen encoder the tokens of every image and prompt are
computed once, stored on disk under the encoder's fingerprint (so a changed backbone can
never reuse stale features) and gathered by index; training then pays for the head only.
With a trainable encoder the batch carries decoded pixels instead, decoded in the loader's
worker processes.

Colliding samples are drawn more often (3x in the public code) because forbidden
collisions are the minority class the planner most needs right. With grouped batches
(``contexts_per_batch``: every state of an (image, prompt) context at once) they are
weighted 3x in the loss instead, which has the same optimum.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler, SequentialSampler, WeightedRandomSampler

from lapp_data.bounds import MAX_BATCH_SIZE, MAX_EVAL_SAMPLES, MAX_STATES_PER_SCENE, MAX_WORKERS
from lapp_data.cache import cache_dir
from lapp_data.cli import UserInputError
from lapp_data.image_codec import decode_colour
from lapp_model.inputs.point_bank import PointBank
from lapp_model.inputs.shard_index import ShardIndex, load_shard_index
from lapp_model.training.feature_bank import FeatureBank
from lapp_model.training.samplers import ImageGroupedBatches, RankShard, rank_and_world

log = logging.getLogger(__name__)


DECODED_IMAGE_CACHE = 2048
"""Decoded images kept per loader worker: a scene's image is paired with ~400 samples, so
decoding it once instead of per sample removes most of the PNG work."""


class DataConfigError(UserInputError, ValueError):
    """A ``data:`` setting that cannot apply to this dataset or this way of batching."""


DATA_COUNT_BOUNDS = (("batch_size", MAX_BATCH_SIZE), ("contexts_per_batch", MAX_BATCH_SIZE),
                     ("contexts_per_image", MAX_BATCH_SIZE), ("states_per_context", MAX_STATES_PER_SCENE),
                     ("max_val_samples", MAX_EVAL_SAMPLES), ("num_workers", MAX_WORKERS))
"""The ``data:`` counts a training config sets, and their bounds (``lapp_data.bounds``): batches,
index draws and loader processes are sized by them."""


def check_data_counts(settings: dict) -> None:
    """Refuse a ``data:`` count over its bound (None: unset), before any dataset or loader is built."""
    for name, bound in DATA_COUNT_BOUNDS:
        value = settings.get(name)
        if value is not None:
            bound.check(value, f"data.{name}", DataConfigError)


class DecodedImages:
    """The dataset's images decoded on first use and kept (up to ``DECODED_IMAGE_CACHE``)."""

    def __init__(self, index: ShardIndex) -> None:
        self.index = index
        self._decoded: dict[int, np.ndarray] = {}

    def __getitem__(self, i: int) -> np.ndarray:
        image = self._decoded.get(i)
        if image is None:
            if len(self._decoded) >= DECODED_IMAGE_CACHE:
                self._decoded.pop(next(iter(self._decoded)))
            image = self._decoded[i] = decode_colour(self.index.image_bytes[i])
        return image


class SampleDataset(Dataset):
    """One item = one sample: (image, prompt, state) and its labels."""

    def __init__(self, index: ShardIndex, rows: np.ndarray, with_pixels: bool):
        self.index, self.rows, self.with_pixels = index, rows, with_pixels
        self.images = DecodedImages(index)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        r = int(self.rows[i])
        ix = self.index
        item = {"q": torch.from_numpy(ix.joints[ix.sample_state[r]]), "y_l": torch.tensor(float(ix.y_l[r])),
                "y": torch.tensor(float(ix.y[r])), "n_conditioned": torch.tensor(int(ix.n_conditioned[r])),
                "image": torch.tensor(int(ix.sample_image[r])), "prompt": torch.tensor(int(ix.sample_prompt[r])),
                "row": torch.tensor(r)}
        if self.with_pixels:
            item["pixels"] = torch.from_numpy(self.images[int(ix.sample_image[r])].copy())
        return item


class ContextDataset(Dataset):
    """One item = one (image, prompt) context with all of its states (grouped training).

    A scene's ~40 states are paired with each of its ~10 prompts, so grouping by context
    lets a ``context_cached`` network encode the image and run the context once for ~40
    labels (``LacoNetwork.forward_grouped``): an order of magnitude more labels per second
    of training than one context per sample.
    """

    def __init__(self, index: ShardIndex, rows: np.ndarray, with_pixels: bool, max_states: int | None = None):
        """``max_states``: draw at most this many of a context's states (a fresh random subset
        each time it is drawn), bounding the cost of a batch when scenes hold many states."""
        self.index, self.with_pixels, self.max_states = index, with_pixels, max_states
        self.images = DecodedImages(index)
        key = index.sample_image[rows] * max(len(index.prompts), 1) + index.sample_prompt[rows]
        order = np.argsort(key, kind="stable")
        self.rows = rows[order]
        _, starts = np.unique(key[order], return_index=True)
        self.bounds = np.append(starts, len(self.rows))

    def __len__(self) -> int:
        return len(self.bounds) - 1

    def image_of_context(self) -> np.ndarray:
        """Each context's image row."""
        return self.index.sample_image[self.rows[self.bounds[:-1]]]

    def split_of_context(self) -> np.ndarray:
        """Each context's dataset split (a scene's, so every context of an image has the same)."""
        return self.index.split[self.rows[self.bounds[:-1]]]

    def __getitem__(self, i: int) -> dict:
        ix = self.index
        rows = self.rows[self.bounds[i]:self.bounds[i + 1]]
        if self.max_states is not None and len(rows) > self.max_states:
            rows = rows[np.sort(torch.randperm(len(rows))[:self.max_states].numpy())]
        image = int(ix.sample_image[rows[0]])
        item = {"q": torch.from_numpy(ix.joints[ix.sample_state[rows]]), "y_l": torch.from_numpy(ix.y_l[rows]),
                "y": torch.from_numpy(ix.y[rows]), "n_conditioned": torch.from_numpy(ix.n_conditioned[rows]),
                "image": torch.tensor(image),
                "prompt": torch.tensor(int(ix.sample_prompt[rows[0]])),
                "allowed": torch.tensor(int(ix.sample_allowed[rows[0]]))}
        if self.with_pixels:
            item["pixels"] = torch.from_numpy(self.images[image].copy())
        return item


def collate_contexts(items: list[dict]) -> dict:
    """Contexts -> a batch padded to the longest: ``q (G, K, 7)``, labels and ``n_conditioned``
    ``(G, K)`` and ``valid (G, K)`` marking real states (padding states are zeros and carry no loss)."""
    k = max(len(it["q"]) for it in items)
    g = len(items)
    q = torch.zeros(g, k, items[0]["q"].shape[-1], dtype=items[0]["q"].dtype)
    y_l = torch.zeros(g, k)
    y = torch.zeros(g, k)
    n_conditioned = torch.zeros(g, k, dtype=torch.long)
    valid = torch.zeros(g, k, dtype=torch.bool)
    for i, it in enumerate(items):
        n = len(it["q"])
        q[i, :n], y_l[i, :n], y[i, :n], valid[i, :n] = it["q"], it["y_l"].float(), it["y"].float(), True
        n_conditioned[i, :n] = it["n_conditioned"]
    batch = {"q": q, "y_l": y_l, "y": y, "valid": valid, "n_conditioned": n_conditioned,
             "image": torch.stack([it["image"] for it in items]),
             "prompt": torch.stack([it["prompt"] for it in items]),
             "allowed": torch.stack([it["allowed"] for it in items])}
    if "pixels" in items[0]:
        batch["pixels"] = torch.stack([it["pixels"] for it in items])
    return batch


class LacoDataModule(L.LightningDataModule):
    """Train / val / test loaders over a shard directory (``datasets/shards`` by default)."""

    def __init__(self, shards: str = "datasets/shards", batch_size: int = 32, num_workers: int = 0,
                 collision_weight: float = 3.0, train_splits: Sequence[str] = ("train",),
                 val_splits: Sequence[str] = ("val",), test_splits: Sequence[str] = ("test",),
                 feature_cache_dir: str | None = None, max_val_samples: int | None = 20000, seed: int = 0,
                 contexts_per_batch: int | None = None, states_per_context: int | None = None,
                 contexts_per_image: int = 1, split_weights: dict[str, float] | None = None):
        """``contexts_per_batch``: when set, training batches are that many (image, prompt)
        contexts with all of their states (``ContextDataset``; ``context_cached`` networks),
        or a random ``states_per_context`` of them, and ``batch_size`` applies to validation
        and testing only. ``contexts_per_image`` > 1 fills each batch with that many prompts
        of each image drawn (``ImageGroupedBatches``): a model that encodes each distinct
        image of a batch once (the RGB-D network) then does less work per batch."""
        super().__init__()
        check_data_counts({"batch_size": batch_size, "contexts_per_batch": contexts_per_batch,
                           "contexts_per_image": contexts_per_image, "states_per_context": states_per_context,
                           "max_val_samples": max_val_samples, "num_workers": num_workers})
        self.save_hyperparameters()
        self.index: ShardIndex | None = None
        self.bank: FeatureBank | None = None
        self.rgbd = False

    def setup(self, stage: str | None = None) -> None:
        self._check_distributed()
        if self.index is not None:
            return
        hp = self.hparams
        splits = {*hp.train_splits, *hp.val_splits, *hp.test_splits}
        self.index = load_shard_index(hp.shards, splits=sorted(splits))
        if hp.split_weights is not None:
            self._check_split_weights()
        model = self.trainer.lightning_module.model if self.trainer is not None else None
        if model is not None:
            root = Path(hp.feature_cache_dir) if hp.feature_cache_dir else cache_dir("features")
            self.bank = FeatureBank.build(self.index, model, root)
            points = None
            self.rgbd = model.kind == "rgbd"
            if self.rgbd:
                if not hp.contexts_per_batch:
                    raise ValueError("LacoDataModule: an RGB-D model trains on whole contexts; set "
                                     "data.contexts_per_batch (and states_per_context)")
                net = model.config.network
                points = PointBank.build(self.index, net.kinematics, net.points, root / "points",
                                         workers=max(hp.num_workers, min(2, os.cpu_count() or 1)))
                # (the bank is built once, before any loader runs: its processes take no core from training)
            self.trainer.lightning_module.attach_data(self.index, self.bank, hp.collision_weight, points,
                                                      tuple(hp.train_splits))
        log.info("dataset %s: %d samples in %s", hp.shards, len(self.index), sorted(splits))

    def _check_distributed(self) -> None:
        """Under DDP this module shards its loaders itself (``RankShard``); Lightning's own sampler
        injection would shard them again (or fail on the image-grouped batch sampler)."""
        connector = getattr(self.trainer, "_accelerator_connector", None)
        if rank_and_world(self.trainer)[1] > 1 and getattr(connector, "use_distributed_sampler", False):
            raise DataConfigError("trainer.use_distributed_sampler is true, but LacoDataModule shards its loaders "
                                  "by rank itself: set trainer.use_distributed_sampler: false (the default of "
                                  "python -m lapp_model)")

    def _shard(self, sampler, even: bool):
        """``sampler`` as it is in one process; under DDP this rank's share of it (``RankShard``)."""
        rank, world = rank_and_world(self.trainer)
        return sampler if world == 1 else RankShard(sampler, rank, world, even)

    def _check_split_weights(self) -> None:
        hp = self.hparams
        weights, splits = dict(hp.split_weights), list(hp.train_splits)
        if not hp.contexts_per_batch:
            raise DataConfigError("data.split_weights mixes batches of whole contexts; set data.contexts_per_batch")
        if set(weights) != set(splits):
            raise DataConfigError(f"data.split_weights: weights for {sorted(weights)}, but data.train_splits is "
                                  f"{splits}: give each training split one weight")
        for split, weight in weights.items():
            if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight > 0):
                raise DataConfigError(f"data.split_weights.{split}: {weight!r} is not a positive number")
            if not len(self.index.select([split])):
                raise DataConfigError(f"data.split_weights.{split}: {hp.shards} holds no samples of split {split}")

    def _dataset(self, splits, limit: int | None = None) -> SampleDataset:
        rows = self.index.select(splits)
        if limit is not None and len(rows) > limit:
            rows = np.sort(np.random.default_rng(self.hparams.seed).choice(rows, size=limit, replace=False))
        with_pixels = not self.rgbd and (self.bank is None or self.bank.image_tokens is None)
        return SampleDataset(self.index, rows, with_pixels)

    def train_dataloader(self) -> DataLoader:
        """Training batches; under DDP each rank takes every ``world_size``-th batch (or sample) of the
        same seeded pass, the same number on every rank (``RankShard``)."""
        hp = self.hparams
        ds = self._dataset(hp.train_splits)
        if hp.contexts_per_batch:
            contexts = ContextDataset(self.index, ds.rows, ds.with_pixels, hp.states_per_context)
            if hp.contexts_per_image > 1 or hp.split_weights is not None:
                weights = None if hp.split_weights is None else {s: float(hp.split_weights[s]) for s in hp.train_splits}
                batches = ImageGroupedBatches(contexts.image_of_context(), hp.contexts_per_batch,
                                              hp.contexts_per_image, hp.seed, contexts.split_of_context(), weights)
                return DataLoader(contexts, batch_sampler=self._shard(batches, even=True), collate_fn=collate_contexts,
                                  num_workers=hp.num_workers, persistent_workers=hp.num_workers > 0)
            # shuffle=True with this generator, written out so that DDP can shard the sampler
            generator = torch.Generator().manual_seed(hp.seed)
            order = self._shard(RandomSampler(contexts, generator=generator), even=True)
            # a partial last batch is dropped unless it is the only one (tiny datasets)
            return DataLoader(contexts, batch_size=hp.contexts_per_batch, sampler=order,
                              drop_last=len(order) > hp.contexts_per_batch,
                              collate_fn=collate_contexts, num_workers=hp.num_workers,
                              persistent_workers=hp.num_workers > 0, generator=generator)
        weights = np.where(self.index.y_l[ds.rows], self.hparams.collision_weight, 1.0)
        sampler = WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.double), num_samples=len(ds),
                                        replacement=True, generator=torch.Generator().manual_seed(self.hparams.seed))
        return DataLoader(ds, batch_size=self.hparams.batch_size, sampler=self._shard(sampler, even=True),
                          num_workers=self.hparams.num_workers, persistent_workers=self.hparams.num_workers > 0,
                          drop_last=True)

    def _eval_loader(self, splits, limit: int | None) -> DataLoader:
        """Per-sample batches, or with ``contexts_per_batch`` the same samples (the same
        seeded ``limit`` of them) grouped by context: the image and context then run once
        per context instead of once per sample, and the metrics are unchanged.

        Under DDP each rank scores every ``world_size``-th item, each item once (the module sums
        the ranks' counts: ``LacoTrainingModule._eval_totals``); every rank needs at least one."""
        hp = self.hparams
        ds = self._dataset(splits, limit)
        items = ds if not hp.contexts_per_batch else ContextDataset(self.index, ds.rows, ds.with_pixels)
        order = self._shard(SequentialSampler(items), even=False)
        if len(items) and not len(order):
            raise DataConfigError(f"{hp.shards}: splits {list(splits)} hold {len(items)} evaluation items for "
                                  f"{rank_and_world(self.trainer)[1]} ranks; each rank needs at least one "
                                  "(use fewer devices or more evaluation data)")
        if not hp.contexts_per_batch:
            return DataLoader(ds, batch_size=max(hp.batch_size, 256), sampler=order, num_workers=hp.num_workers)
        return DataLoader(items, batch_size=hp.contexts_per_batch, sampler=order, collate_fn=collate_contexts,
                          num_workers=hp.num_workers)

    def val_dataloader(self) -> DataLoader:
        return self._eval_loader(self.hparams.val_splits, self.hparams.max_val_samples)

    def test_dataloader(self) -> DataLoader:
        return self._eval_loader(self.hparams.test_splits, None)
