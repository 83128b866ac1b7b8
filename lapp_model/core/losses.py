"""The collision loss both models train with (each adds its own auxiliary terms)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lapp_model.core.predictor import LacoLogits

__all__ = ["bce_loss"]


def bce_loss(logits: LacoLogits, y_l: torch.Tensor, y: torch.Tensor, aux_weight: float = 1.0,
             weight: torch.Tensor | None = None) -> torch.Tensor:
    """``BCE(y_l) + aux_weight * BCE(y)``, means over the batch (the paper: weight 1).

    Labels may be bool or float in ``[0, 1]``, any shape matching the logits. ``weight``
    (same shape, >= 0) makes both means weighted: zero for padding, ``w`` for a sample that
    stands for ``w`` draws.
    """
    for name, target, pred in (("y_l", y_l, logits.y_l), ("y", y, logits.y)):
        if target.shape != pred.shape:
            raise ValueError(f"bce_loss: label {name} has shape {tuple(target.shape)}, logits have "
                             f"{tuple(pred.shape)}")
    if weight is None:
        lang = F.binary_cross_entropy_with_logits(logits.y_l, y_l.to(logits.y_l.dtype))
        aux = F.binary_cross_entropy_with_logits(logits.y, y.to(logits.y.dtype))
        return lang + aux_weight * aux
    if weight.shape != logits.y_l.shape:
        raise ValueError(f"bce_loss: weight has shape {tuple(weight.shape)}, logits have {tuple(logits.y_l.shape)}")
    w = weight.to(logits.y_l.dtype)
    lang = F.binary_cross_entropy_with_logits(logits.y_l, y_l.to(logits.y_l.dtype), reduction="none")
    aux = F.binary_cross_entropy_with_logits(logits.y, y.to(logits.y.dtype), reduction="none")
    return ((lang + aux_weight * aux) * w).sum() / w.sum().clamp_min(1e-12)
