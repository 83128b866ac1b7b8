"""Which samples a training batch holds: grouped by image, and split between DDP ranks.

Kept apart from the datasets so a sampler's order (what the seeded training run sees) is
read and tested on its own.
"""

from __future__ import annotations

import numpy as np
import torch


class ImageGroupedBatches(torch.utils.data.Sampler):
    """Batches of ``contexts_per_batch`` contexts, ``per_image`` of them (distinct prompts where
    the image has enough) from each of ``contexts_per_batch / per_image`` images.

    An epoch visits every image once in a seeded random order (so ``len`` is the number of
    images / images per batch); each visit draws the image's contexts afresh, so over epochs
    every context is seen. The order depends only on the seed and the epoch.

    ``split_weights`` (with ``split_of_context``) mixes dataset splits instead: each split's share
    of a batch's images is its weight over the weights' sum, whatever the splits' sizes, so a
    fine-tuning run on a few real scenes keeps seeing twin scenes (and does not forget them). The
    image slots go to the splits by smooth weighted round-robin (each slot to the split furthest
    below its share so far): each split's count so far stays within one image of its share, so with
    two splits every batch holds each split's share to within one image (exactly, when it divides
    the batch); each split's images come in seeded random orders, a new one
    each time that split runs out (a small split repeats within an epoch). An epoch is as long as
    without weights.
    """

    def __init__(self, image_of_context: np.ndarray, contexts_per_batch: int, per_image: int, seed: int,
                 split_of_context: np.ndarray | None = None, split_weights: dict[str, float] | None = None) -> None:
        if contexts_per_batch % per_image:
            raise ValueError(f"contexts_per_batch {contexts_per_batch} is not a multiple of contexts_per_image "
                             f"{per_image}")
        order = np.argsort(image_of_context, kind="stable")
        images, starts = np.unique(image_of_context[order], return_index=True)
        self.contexts_of = np.split(order, starts[1:])
        self.images_per_batch = contexts_per_batch // per_image
        self.per_image, self.seed, self.epoch = per_image, seed, 0
        self.images_of_split: list[np.ndarray] = []
        self.shares = np.zeros(0)
        if split_weights is not None:
            split_of_image = np.asarray(split_of_context)[order[starts]]
            self.images_of_split = [np.flatnonzero(split_of_image == split) for split in split_weights]
            weights = np.asarray(list(split_weights.values()), dtype=np.float64)
            self.shares = weights / weights.sum()

    def __len__(self) -> int:
        return max(len(self.contexts_of) // self.images_per_batch, 1)

    def __iter__(self):
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        images = rng.permutation(len(self.contexts_of)) if not self.images_of_split else self._mixed_images(rng)
        for b in range(len(self)):
            batch = []
            for image in images[b * self.images_per_batch:(b + 1) * self.images_per_batch]:
                own = self.contexts_of[image]
                batch.extend(rng.choice(own, self.per_image, replace=len(own) < self.per_image).tolist())
            yield batch

    def _mixed_images(self, rng: np.random.Generator) -> np.ndarray:
        """An epoch's image slots, filled split by split as ``split_weights`` asks (class docstring)."""
        slots = len(self) * self.images_per_batch
        credit = np.zeros(len(self.shares))
        taken = [0] * len(self.shares)
        orders = [rng.permutation(own) for own in self.images_of_split]
        out = np.empty(slots, dtype=np.int64)
        for slot in range(slots):
            credit += self.shares
            split = int(np.argmax(credit))
            credit[split] -= 1.0
            if taken[split] == len(orders[split]):
                orders[split], taken[split] = rng.permutation(self.images_of_split[split]), 0
            out[slot] = orders[split][taken[split]]
            taken[split] += 1
        return out


class RankShard(torch.utils.data.Sampler):
    """One rank's share of a sampler's pass: the items at positions ``rank``, ``rank + world_size``, ...

    Every rank of a distributed run builds the same sampler from the same seed and draws the same
    passes in the same order (``ImageGroupedBatches``' seed and epoch, a seeded generator), so the
    shares are disjoint and together they are one pass. Lightning cannot inject its
    ``DistributedSampler`` into a custom batch sampler, so the DataModule shards every loader itself
    (``trainer.use_distributed_sampler: false``, the CLI's default).

    ``even`` (training): every rank yields ``len(sampler) // world_size`` items, so all ranks take the
    same number of optimiser steps (a rank waiting for a gradient all-reduce the others never join
    would hang the run); the pass's last ``len % world_size`` items are left out of this epoch (the
    next pass draws anew). A pass shorter than ``world_size`` gives each rank one item, ranks then
    sharing items. Not ``even`` (evaluation): every item once, the ranks' counts differing by one.
    """

    def __init__(self, sampler, rank: int, world_size: int, even: bool) -> None:
        if not 0 <= rank < world_size:
            raise ValueError(f"RankShard: rank {rank} outside 0..{world_size - 1}")
        self.sampler, self.rank, self.world_size, self.even = sampler, rank, world_size, even

    def __len__(self) -> int:
        n = len(self.sampler)
        if not self.even:
            return len(range(self.rank, n, self.world_size))
        return max(n // self.world_size, 1) if n else 0

    def __iter__(self):
        items = iter(self.sampler)  # the whole pass is drawn on every rank: the samplers stay in step
        if self.even and len(self.sampler) < self.world_size:
            drawn = list(items)
            if drawn:
                yield drawn[self.rank % len(drawn)]
            return
        take = len(self)
        for position, item in enumerate(items):
            if position % self.world_size == self.rank and position // self.world_size < take:
                yield item


def rank_and_world(trainer=None) -> tuple[int, int]:
    """This process's rank and the number of ranks: the trainer's, else an initialised
    ``torch.distributed`` group's, else (0, 1)."""
    if trainer is not None:
        return int(trainer.global_rank), int(trainer.world_size)
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1
