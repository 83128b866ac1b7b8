"""LACO's training (the LightningModule): the optimiser schedule, the shared collision loss and
the per-``n_conditioned`` metrics around either model kind.

Loss: BCE(``y_l``) + ``aux_weight`` * BCE(``y``) (:func:`lapp_model.core.losses.bce_loss`), the
auxiliary unconditioned label helping the network learn geometry independent of language, plus
what the model's own objective adds (:mod:`lapp_model.rgb.objective`: per-patch objectness;
:mod:`lapp_model.rgbd.objective`: grounding against the simulator's masks, category and colour
alignment, augmentation). AdamW with a cosine decay to ``lr_min`` (the paper: 3e-5 -> 1e-7,
weight decay 0.1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch

from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
from lapp_model.core.losses import bce_loss
from lapp_model.core.metrics import confusion_counts, metrics_from_counts
from lapp_model.core.predictor import LacoLogits
from lapp_model.rgb.model import LacoConfig, LacoModel
from lapp_model.rgb.network import LacoNetworkConfig
from lapp_model.rgb.objective import RgbObjective
from lapp_model.rgbd.augmentation import PointAugmentation
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd.network import RgbdNetworkConfig
from lapp_model.rgbd.objective import RgbdObjective
from lapp_model.training.checkpoint_paths import make_paths_relative, resolve_relative_paths
from lapp_model.training.warm_start import freeze_parts, start_from_export

OBJECTIVES = {RgbObjective.kind: RgbObjective, RgbdObjective.kind: RgbdObjective}
"""Each model kind's training objective (``lapp_model.core.predictor.MODEL_KINDS``)."""

DEFAULT_IMAGE_ENCODER = ImageEncoderSpec(kind="scratch")


class LacoTrainingModule(L.LightningModule):
    """How a LACO model (``self.model``, what export writes) is trained and validated.

    LightningCLI builds it from the ``model:`` section of ``configs/*.yaml``; the keys are the
    exported ``config.json``'s (``image_encoder``/``text_encoder``/``network`` for the RGB model,
    ``text_encoder``/``rgbd_network`` for the RGB-D one). A checkpoint stores only its
    hyper-parameters (no class path), so checkpoints from before it was renamed from
    ``LacoModule`` load and export unchanged.
    """

    def __init__(self, image_encoder: ImageEncoderSpec | None = None,
                 text_encoder: TextEncoderSpec = TextEncoderSpec(kind="sentence_transformers"),
                 network: LacoNetworkConfig | None = None, lr: float = 3e-5, lr_min: float = 1e-7,
                 weight_decay: float = 0.1, aux_weight: float = 1.0, warmup_steps: int = 0,
                 image_objectness_weight: float = 0.0, rgbd_network: RgbdNetworkConfig | None = None,
                 point_weight: float = 1.0, category_weight: float = 0.0, init_from: str | None = None,
                 freeze: Sequence[str] = (), augmentation: PointAugmentation = PointAugmentation(),
                 colour_weight: float = 0.0):
        """``rgbd_network`` set: the RGB-D LACO (:mod:`lapp_model.rgbd.network`), trained with its
        objective's weights ``point_weight``, ``category_weight``, ``colour_weight`` and
        ``augmentation`` (:mod:`lapp_model.rgbd.objective` says what each does); ``image_encoder``
        and ``network`` belong to the RGB model and are refused beside it. Otherwise the RGB LACO
        (defaults: a from-scratch image tower, ``LacoNetworkConfig()``), with
        ``image_objectness_weight`` (:mod:`lapp_model.rgb.objective`).

        ``init_from``: fine-tune, starting from the exported model in that directory (``models/NAME``;
        :func:`start_from_export` says what must match). Its ``y_l`` head holds the calibrated logit
        (the export folded the sampling prior in), so ``attach_data`` takes the prior out again: training
        resumes at the optimum of its own weighted loss and validation reports the export's
        probabilities before the first step. Its anchor phrases stay and the fine-tuning data's are
        added (:func:`lapp_model.rgbd.vocabulary.anchor_union`). ``freeze``: parts of the network kept
        at their weights (:func:`freeze_parts`), e.g. ``[point_in, edges]``, the RGB-D point encoder."""
        super().__init__()
        self.save_hyperparameters()
        if rgbd_network is not None:
            for name, given, default in (("image_encoder", image_encoder, DEFAULT_IMAGE_ENCODER),
                                         ("network", network, LacoNetworkConfig())):
                if given is not None and given != default:
                    raise ValueError(f"LacoTrainingModule.{name} is the RGB model's; rgbd_network is set, so it "
                                     f"would be ignored: remove one of the two")
            self.model = RgbdLacoModel(RgbdLacoConfig(text_encoder=text_encoder, network=rgbd_network))
        else:
            self.model = LacoModel(LacoConfig(image_encoder=image_encoder or DEFAULT_IMAGE_ENCODER,
                                              text_encoder=text_encoder, network=network or LacoNetworkConfig()))
        freeze_parts(self.model.network, freeze)
        inherited: tuple[str, ...] = ()
        if init_from is not None:
            inherited = start_from_export(self.model, Path(init_from))
        self._prior_folded_in = init_from is not None
        self.objective = OBJECTIVES[self.model.kind].from_hparams(self.model, self.hparams, inherited)
        self.index = None
        self.collision_weight = 1.0
        self._eval_outputs: list[dict] = []
        # Drawing colliding samples w times as often multiplies the odds the network learns
        # by w; adding -log(w) to the y_l logit gives calibrated probabilities again (used
        # in validation, and folded into the head's bias on export).
        self.register_buffer("y_l_logit_offset", torch.zeros(()))

    def attach_data(self, index, bank, collision_weight: float = 1.0, points=None,
                    train_splits: tuple[str, ...] = ("train",)) -> None:
        """Called by the DataModule: the prompts, (when frozen) the precomputed tokens, the
        oversampling of colliding samples to correct for, (RGB-D) every image's points and the
        splits it trains on (whose categories are the only names the model is taught)."""
        self.index = index
        self.objective.attach(self.model, index, bank, points, train_splits)
        self.collision_weight = collision_weight
        self.y_l_logit_offset.fill_(-math.log(collision_weight) if collision_weight > 0 else 0.0)
        if self._prior_folded_in:  # an export's head: take the sampling prior out again (see __init__)
            self.model.shift_collision_logit(-float(self.y_l_logit_offset))
            self._prior_folded_in = False

    def forward(self, batch: dict) -> LacoLogits:
        return self.objective.step(self.model, batch, train=False).logits

    # -- steps -------------------------------------------------------------------------
    def training_step(self, batch: dict, batch_idx: int):
        step = self.objective.step(self.model, batch, train=True)
        if "valid" in batch:  # grouped: (G contexts, K states each), see ContextDataset
            # colliding states weighted as the per-sample loader would oversample them
            weight = batch["valid"] * torch.where(batch["y_l"] > 0.5, self.collision_weight, 1.0)
            loss = bce_loss(step.logits, batch["y_l"], batch["y"], self.hparams.aux_weight, weight=weight)
            n = int(batch["valid"].sum())
        else:
            loss = bce_loss(step.logits, batch["y_l"], batch["y"], self.hparams.aux_weight)
            n = len(batch["q"])
        for name, value in step.logs.items():
            self.log(f"train/{name}", value, batch_size=len(batch["image"]), sync_dist=True)
        if step.extra_loss is not None:
            loss = loss + step.extra_loss
        self.log("train/loss", loss, prog_bar=True, batch_size=n, sync_dist=True)  # the mean over ranks
        return loss

    def _eval_step(self, batch: dict) -> None:
        logits = self(batch)
        if "valid" in batch:  # whole contexts (see LacoDataModule._eval_loader): keep the real states
            valid = batch["valid"]
            logits = LacoLogits(y_l=logits.y_l[valid], y=logits.y[valid])
            y_l, y, n = batch["y_l"][valid], batch["y"][valid], batch["n_conditioned"][valid]
        else:
            y_l, y, n = batch["y_l"], batch["y"], batch["n_conditioned"]
        loss = bce_loss(logits, y_l, y, self.hparams.aux_weight)
        p = torch.sigmoid(logits.y_l + self.y_l_logit_offset)
        self._eval_outputs.append({"p": p.float().cpu().numpy(), "y_l": y_l.cpu().numpy() > 0.5,
                                   "n": n.cpu().numpy(), "loss": float(loss) * len(y_l)})

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch)

    def _eval_epoch_end(self, prefix: str) -> None:
        """The epoch's metrics over the whole evaluation set. Under DDP each rank scored its own shard
        (``LacoDataModule._eval_loader``): the ranks sum their confusion counts and losses
        (:func:`_eval_totals`), so every rank logs the same numbers, the ones one process would, and
        ``ModelCheckpoint`` on every rank sees the same ``val/loss``. Logged with ``sync_dist``: the mean
        of the ranks' equal values, Lightning's own contract for epoch-level metrics."""
        totals = self._eval_totals()
        if totals is None:
            return
        loss, counts = totals
        overall = metrics_from_counts(counts[0])
        self.log(f"{prefix}/loss", loss, sync_dist=True)
        for key in ("accuracy", "balanced_accuracy", "f1"):
            self.log(f"{prefix}/{key}", overall[key], prog_bar=key == "accuracy", sync_dist=True)
        for group, row in enumerate(counts[1:]):
            m = metrics_from_counts(row)
            for key in ("accuracy", "balanced_accuracy", "f1"):
                if not math.isnan(m[key]):
                    self.log(f"{prefix}/n{group}/{key}", m[key], sync_dist=True)

    def _eval_totals(self) -> tuple[float, np.ndarray] | None:
        """The epoch's mean loss and confusion counts (row 0 overall, row 1 + g for ``n_conditioned`` g),
        summed over the ranks of a distributed run; None when no rank scored a sample."""
        outputs, self._eval_outputs = self._eval_outputs, []
        distributed = self._trainer is not None and self.trainer.world_size > 1
        if not outputs and not distributed:
            return None

        def column(key: str, dtype) -> np.ndarray:
            return np.concatenate([o[key] for o in outputs] or [np.zeros(0, dtype)])

        p, y, n = column("p", np.float32), column("y_l", bool), column("n", np.int64).astype(np.int64)
        # every rank must count the same groups: the dataset's, not its shard's
        groups = int(self.index.n_conditioned.max()) + 1 if self.index is not None else int(n.max(initial=-1)) + 1
        counts = np.concatenate([confusion_counts(p > 0.5, y), confusion_counts(p > 0.5, y, n, groups)])
        loss_sum, count = sum(o["loss"] for o in outputs), len(p)
        if distributed:
            totals = torch.tensor([loss_sum, count, *counts.ravel().tolist()], dtype=torch.float64, device=self.device)
            totals = self.trainer.strategy.reduce(totals, reduce_op="sum").cpu()
            loss_sum, count = float(totals[0]), int(totals[1])
            counts = totals[2:].round().long().numpy().reshape(counts.shape)
        return (loss_sum / count, counts) if count else None

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        # The export's config.json reports the validation metrics of the weights it holds.
        checkpoint["lapp_val_metrics"] = {k: float(v) for k, v in self.trainer.callback_metrics.items()
                                          if k.startswith("val/")}
        checkpoint.update(self.objective.checkpoint_extras(self.model))
        make_paths_relative(checkpoint)  # the same bytes from any clone's folder

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        resolve_relative_paths(checkpoint)  # before ModelCheckpoint compares its dirpath
        self.objective.restore(self.model, checkpoint)
        # checkpoints from before the objectives kept their training-only heads on the module itself
        state = checkpoint.get("state_dict", {})
        for key in [k for k in state if k.startswith(("category_head.", "objectness."))]:
            state[f"objective.{key}"] = state.pop(key)

    # -- optimiser ---------------------------------------------------------------------
    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        decay = [p for p in params if p.ndim >= 2]
        no_decay = [p for p in params if p.ndim < 2]
        optimiser = torch.optim.AdamW([{"params": decay, "weight_decay": self.hparams.weight_decay},
                                       {"params": no_decay, "weight_decay": 0.0}], lr=self.hparams.lr)
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        warmup, lr, lr_min = self.hparams.warmup_steps, self.hparams.lr, self.hparams.lr_min

        def factor(step: int) -> float:
            if step < warmup:
                return (step + 1) / warmup
            t = min((step - warmup) / max(total - warmup, 1), 1.0)
            return (lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * t))) / lr

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, factor)
        return {"optimizer": optimiser, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
