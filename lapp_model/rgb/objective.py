"""How the RGB LACO is trained: its logits for a batch, and its one training-only loss.

The collision loss is the shared one (``lapp_model.core.losses``); what this model adds is the
optional per-patch "object centre here" loss on a trainable ViT image tower
(``image_objectness_weight``; :mod:`lapp_model.rgb.image_targets` says why it helps).
"""

from __future__ import annotations

import torch

from lapp_model.core.objective import ObjectiveStep, prompt_tokens
from lapp_model.rgb.image_targets import image_patch_targets
from lapp_model.rgb.model import LacoModel


class RgbObjective(torch.nn.Module):
    """The RGB model's batch -> logits and its objectness head (a training-only part, not exported)."""

    kind = "rgb"

    def __init__(self, model: LacoModel, image_objectness_weight: float = 0.0):
        super().__init__()
        self.image_objectness_weight = image_objectness_weight
        self.objectness = None
        if image_objectness_weight > 0:
            encoder = model.image_encoder
            if not encoder.trainable:
                raise ValueError("LacoTrainingModule.image_objectness_weight > 0 needs a trainable image encoder "
                                 "(a frozen one cannot learn from it)")
            self.objectness = torch.nn.Linear(encoder.token_dim, 1)
        self.image_targets = None
        self.index = None
        self.bank = None

    @classmethod
    def from_hparams(cls, model: LacoModel, hparams, inherited_anchor_phrases=()) -> "RgbObjective":
        """The objective a training config asks for; the RGB-D model's weights are refused, not ignored
        (an RGB model has no anchor phrases to inherit)."""
        for name in ("category_weight", "colour_weight"):
            if hparams.get(name, 0.0) > 0:
                raise ValueError(f"LacoTrainingModule.{name} > 0 needs rgbd_network (per-point targets)")
        return cls(model, hparams.get("image_objectness_weight", 0.0))

    def attach(self, model: LacoModel, index, bank, points=None, train_splits=("train",)) -> None:
        """The prompts, (frozen encoders) the precomputed tokens and, for the objectness loss, each
        image's patch targets."""
        self.index, self.bank = index, bank
        if self.objectness is not None:
            grid = round((model.image_encoder.num_tokens - 1) ** 0.5)
            if grid * grid + 1 != model.image_encoder.num_tokens:
                raise ValueError("image_objectness_weight needs a ViT tower (CLS + a square grid of patch tokens)")
            self.image_targets = tuple(torch.from_numpy(a) for a in
                                       image_patch_targets(index.scene_json, index.image_scene, grid))

    def _tokens(self, model: LacoModel, batch: dict):
        bank, device = self.bank, batch["q"].device
        if bank is not None and bank.image_tokens is not None:
            image_tokens = bank.image_tokens[batch["image"].cpu()].to(device, torch.float32)
        else:
            image_tokens = model.image_encoder(model.image_encoder.preprocess(batch["pixels"]))
        return (image_tokens, *prompt_tokens(model, bank, self.index.prompts, batch["prompt"], device))

    def step(self, model: LacoModel, batch: dict, train: bool) -> ObjectiveStep:
        """Grouped batches (``valid`` present: ``(G, K)`` logits of whole contexts) or per-sample ones
        (``(B,)`` logits); the objectness loss only on grouped training batches."""
        image_tokens, text_tokens, text_mask = self._tokens(model, batch)
        if "valid" not in batch:
            return ObjectiveStep(model(image_tokens, text_tokens, text_mask, batch["q"].float()))
        logits = model.network.forward_grouped(image_tokens, text_tokens, text_mask, batch["q"].float())
        if not (train and self.objectness is not None):
            return ObjectiveStep(logits)
        objectness = self._objectness_loss(image_tokens, batch)
        return ObjectiveStep(logits, self.image_objectness_weight * objectness, {"objectness_loss": objectness})

    def _objectness_loss(self, image_tokens: torch.Tensor, batch: dict) -> torch.Tensor:
        targets, has = self.image_targets
        idx = batch["image"].cpu()
        logits = self.objectness(image_tokens[:, 1:]).squeeze(-1)
        per = torch.nn.functional.binary_cross_entropy_with_logits(
            logits, targets[idx].to(logits), reduction="none").mean(-1)
        w = has[idx].to(logits)
        return (per * w).sum() / w.sum().clamp_min(1.0)

    def checkpoint_extras(self, model: LacoModel) -> dict:
        """Nothing data-derived beyond the weights."""
        return {}

    def restore(self, model: LacoModel, checkpoint: dict) -> None:
        """Nothing to restore beyond the weights."""
