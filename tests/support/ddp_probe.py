"""A callback that records what one DDP rank trained and validated on (``tests/lapp_model/test_ddp_training.py``).

A module of its own so that the ranks, which import it by class path, load only Lightning and torch.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from lightning.pytorch.callbacks import Callback


class SeenBatches(Callback):
    """What one rank trained and validated on, written to ``out/rank<R>.json`` at the end of fit.

    Training batches as (image, prompt) pairs per step, validation contexts, the validation metrics
    each rank logged, the torch threads it ran with, and a digest of its network's weights."""

    def __init__(self, out: str) -> None:
        self.out = Path(out)
        self.train: list[list[list[int]]] = []
        self.val: list[list[int]] = []
        self.metrics: dict[str, float] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.train.append([[int(i), int(p)] for i, p in zip(batch["image"], batch["prompt"])])

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        if not trainer.sanity_checking:
            self.val.extend([int(i), int(p), int(v)] for i, p, v in zip(batch["image"], batch["prompt"],
                                                                         batch["valid"].sum(dim=1)))

    def on_validation_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self.metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}

    def on_train_end(self, trainer, pl_module) -> None:
        digest = hashlib.sha256()
        for key, value in sorted(pl_module.model.network.state_dict().items()):
            digest.update(key.encode() + value.detach().cpu().numpy().tobytes())
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / f"rank{trainer.global_rank}.json").write_text(json.dumps({
            "rank": trainer.global_rank, "world_size": trainer.world_size, "threads": torch.get_num_threads(),
            "train": self.train, "val": self.val, "metrics": self.metrics, "weights": digest.hexdigest()}))
