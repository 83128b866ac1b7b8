"""The common interface of image and text token encoders: freezing, fingerprints, preprocessing.

Every encoder carries a ``fingerprint``: sha256 over (kind, model name, the config that
shapes its outputs, a hash of its actual weight tensors). A cache of encoder outputs
(precomputed CLIP tokens for a dataset) is keyed by it, so changing checkpoint, image size,
tokenizer length or any weight invalidates the cache instead of silently serving stale
features. The weight hash is computed once at build time and recomputed only when a
tensor's autograd version counter moved (optimizer steps and ``load_state_dict`` bump it;
writes through ``.data`` do not, so call :meth:`refresh_fingerprint` after those).
"""

from __future__ import annotations

import abc
import hashlib
import json
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def hash_state_dict(module: nn.Module) -> str:
    """sha256 over every state tensor's name, dtype, shape and raw bytes, in key order.

    Hashing the bytes (not e.g. a few sampled values) is what makes the fingerprint trust-
    worthy; it costs about a second for ViT-B/16 (~350 MB) and runs once per build."""
    digest = hashlib.sha256()
    for name, tensor in module.state_dict().items():
        t = tensor.detach()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        if t.numel():
            digest.update(t.cpu().contiguous().reshape(-1).view(torch.uint8).numpy().data)
    return digest.hexdigest()


def _versions(module: nn.Module) -> tuple[int, ...]:
    return tuple(t._version for t in module.state_dict(keep_vars=True).values())


class _TokenEncoder(nn.Module, abc.ABC):
    """Shared plumbing: freezing and the fingerprint. Subclasses set ``self.tower`` (the module
    whose weights define the outputs), ``kind``, ``name`` and ``identity`` (the config that,
    with the weights, determines the outputs) and call :meth:`_finish_build`."""

    kind: str
    name: str
    identity: dict[str, Any]
    trainable: bool

    def _finish_build(self, trainable: bool) -> None:
        self.trainable = trainable
        if not trainable:
            self.requires_grad_(False)
        self.train(trainable)
        self.refresh_fingerprint()

    def train(self, mode: bool = True):
        """A frozen encoder stays in eval mode whatever the caller's ``model.train()`` says:
        dropout/batch statistics in a frozen backbone would make its features (and any cache
        of them) depend on the training phase."""
        return super().train(mode and getattr(self, "trainable", True))

    def refresh_fingerprint(self) -> str:
        """Recompute the weight hash now (needed only after writes that bypass autograd's
        version counters, e.g. ``param.data.copy_(...)``)."""
        self._weights_sha256 = hash_state_dict(self.tower)
        self._hashed_versions = _versions(self.tower)
        # The display name is left out on purpose: the same weights loaded from a tag or from a
        # file path are the same function, so they share a fingerprint (and a feature cache).
        payload = {"kind": self.kind, "config": self.identity, "weights": self._weights_sha256}
        self._fingerprint = hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()
        return self._fingerprint

    @property
    def weights_sha256(self) -> str:
        """sha256 of the weight tensors alone (see :func:`hash_state_dict`)."""
        self._maybe_refresh()
        return self._weights_sha256

    @property
    def fingerprint(self) -> str:
        """64 hex digits identifying this encoder's function (kind, name, config, weights);
        safe as a file name and as a cache key."""
        self._maybe_refresh()
        return self._fingerprint

    def _maybe_refresh(self) -> None:
        if _versions(self.tower) != self._hashed_versions:
            self.refresh_fingerprint()

    def _run(self, fn, *args):
        """Frozen encoders run under ``torch.inference_mode`` (no autograd bookkeeping at all)
        and return a clone made outside it: inference tensors cannot be saved for backward,
        so without the clone a trainable head on top of frozen features would fail."""
        if self.trainable:
            return fn(*args)
        with torch.inference_mode():
            out = fn(*args)
        if torch.is_inference_mode_enabled():
            return out
        return tuple(o.clone() for o in out) if isinstance(out, tuple) else out.clone()

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary (kind, name, shapes, fingerprint) for logs and exported configs."""
        return {"kind": self.kind, "name": self.name, "config": self.identity, "trainable": self.trainable,
                "fingerprint": self.fingerprint, "weights_sha256": self.weights_sha256}


class ImageEncoder(_TokenEncoder):
    """Image -> a fixed number of tokens.

    Attributes:
        token_dim: width D of each token (768 for CLIP ViT-B/16).
        num_tokens: N = (S / patch)^2 + 1 (the CLS token first), 197 for ViT-B/16 at 224.
        image_size: the network's square input side S.
        mean, std: per-channel normalisation the weights were trained with.
        resize_mode: how :meth:`preprocess` maps a non-square image to S x S.
    """

    token_dim: int
    num_tokens: int
    image_size: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    resize_mode: str

    def _device(self) -> torch.device:
        for t in self.tower.parameters():
            return t.device
        return torch.device("cpu")

    def preprocess(self, rgb: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Camera images -> network input ``B x 3 x S x S`` float32 on the encoder's device.

        Args:
            rgb: ``H x W x 3`` or ``B x H x W x 3``; uint8 (0..255) or float in [0, 1].

        Resizes with antialiased bicubic interpolation (CLIP's own resampling), clamps to
        [0, 1] (bicubic overshoots) and normalises with the backbone's mean/std, so the same
        renders feed any backbone.
        """
        x = torch.from_numpy(np.ascontiguousarray(rgb)) if isinstance(rgb, np.ndarray) else rgb
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"preprocess expects a numpy array or torch tensor, got {type(rgb).__name__}.")
        if x.ndim == 3:
            x = x.unsqueeze(0)
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"preprocess expects H x W x 3 or B x H x W x 3 RGB, got shape {tuple(x.shape)}.")
        if x.dtype == torch.uint8:
            x = x.to(self._device()).float().div_(255.0)
        elif x.is_floating_point():
            x = x.to(self._device(), torch.float32)
        else:
            raise ValueError(f"preprocess expects uint8 or float images, got dtype {x.dtype}.")
        x = x.permute(0, 3, 1, 2)
        size = self.image_size
        h, w = x.shape[-2:]
        if self.resize_mode == "center_crop" and h != w:
            scale = size / min(h, w)
            nh, nw = max(size, round(h * scale)), max(size, round(w * scale))
            x = F.interpolate(x, size=(nh, nw), mode="bicubic", antialias=True, align_corners=False)
            top, left = (nh - size) // 2, (nw - size) // 2
            x = x[..., top:top + size, left:left + size]
        elif (h, w) != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bicubic", antialias=True, align_corners=False)
        x = x.clamp(0.0, 1.0)
        mean = torch.tensor(self.mean, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, device=x.device).view(1, 3, 1, 1)
        return ((x - mean) / std).contiguous()

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """``B x 3 x S x S`` (from :meth:`preprocess`) -> tokens ``B x num_tokens x token_dim``."""
        if pixels.ndim != 4 or tuple(pixels.shape[1:]) != (3, self.image_size, self.image_size):
            raise ValueError(f"{self.name}: expected pixels B x 3 x {self.image_size} x {self.image_size} "
                             f"(use .preprocess), got {tuple(pixels.shape)}.")
        return self._run(self._tokens, pixels)

    @abc.abstractmethod
    def _tokens(self, pixels: torch.Tensor) -> torch.Tensor:
        """The tower's forward: pixels -> tokens (each backbone family defines it)."""


class TextEncoder(_TokenEncoder):
    """Prompts -> per-token features and a validity mask.

    Attributes:
        token_dim: width D of each token (512 for CLIP ViT-B/16's text tower, 384 for MiniLM).
        max_tokens: T, the fixed sequence length of every output (padding is masked out).
    """

    token_dim: int
    max_tokens: int

    def forward(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """``prompts`` -> (tokens ``B x T x token_dim``, mask ``B x T`` bool, True = real token).

        The empty prompt ``""`` is valid (LACO's "no object is a non-obstacle" case): it
        still has its start/end (or CLS/SEP) tokens, so every row has a True in its mask.
        Over-long prompts are truncated to T (logged)."""
        if isinstance(prompts, str) or not all(isinstance(p, str) for p in prompts):
            raise TypeError(f"{self.name}: prompts must be a list of str (wrap a single prompt in a list), "
                            f"got {type(prompts).__name__}.")
        if len(prompts) == 0:
            raise ValueError(f"{self.name}: prompts is empty; pass at least one (possibly empty) prompt.")
        return self._run(self._tokens, list(prompts))

    @abc.abstractmethod
    def _tokens(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """The tower's forward: prompts -> (tokens, mask) (each backbone family defines it)."""

    def _device(self) -> torch.device:
        for t in self.tower.parameters():
            return t.device
        return torch.device("cpu")

