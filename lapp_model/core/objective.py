"""What a model's training objective hands the training loop, whatever the model.

Each model kind owns how a batch becomes logits and which training-only losses it adds
(:mod:`lapp_model.rgb.objective`, :mod:`lapp_model.rgbd.objective`); the training module only
adds the shared collision loss (:func:`lapp_model.core.losses.bce_loss`), logs and steps. So the
loop has no branch on the model kind, and a third model brings its own objective.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from lapp_model.core.predictor import LacoLogits


@dataclass
class ObjectiveStep:
    """One batch through a model: its collision logits, the training-only loss the model adds to the
    collision loss (already weighted; None when it adds none) and the terms to log (unweighted)."""

    logits: LacoLogits
    extra_loss: torch.Tensor | None = None
    logs: dict[str, torch.Tensor] = field(default_factory=dict)


def prompt_tokens(model, bank, prompts: list[str], prompt_ids: torch.Tensor,
                  device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch's prompt tokens and mask: gathered from ``bank`` (a frozen text encoder's cached
    tokens, ``lapp_model.training.feature_bank.FeatureBank``) when it holds them, else encoded now."""
    if bank is not None and bank.text_tokens is not None:
        idx = prompt_ids.cpu()
        return bank.text_tokens[idx].to(device, torch.float32), bank.text_mask[idx].to(device)
    return model.text_encoder([prompts[i] for i in prompt_ids.tolist()])
