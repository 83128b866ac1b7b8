"""Frozen encoders' tokens for every image and prompt of the shards, computed once.

With a frozen encoder the tokens of every image and prompt are computed once, stored on disk
under the encoder's fingerprint (so a changed backbone can never reuse stale features) and
gathered by index; training then pays for the head only.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lapp_data.image_codec import decode_colour
from lapp_model.inputs.shard_index import ShardIndex
from lapp_model.inputs.tensor_cache import cached_tensors


class FeatureBank:
    """Precomputed tokens for every image and prompt of a ShardIndex (frozen encoders only)."""

    def __init__(self, image_tokens: torch.Tensor | None, text_tokens: torch.Tensor | None,
                 text_mask: torch.Tensor | None):
        self.image_tokens, self.text_tokens, self.text_mask = image_tokens, text_tokens, text_mask

    @classmethod
    def build(cls, index: ShardIndex, model, cache_dir: Path, batch_size: int = 64) -> "FeatureBank":
        image_tokens = text_tokens = text_mask = None
        image_encoder = getattr(model, "image_encoder", None)  # an RGB-D model has none
        if image_encoder is not None and not image_encoder.trainable:
            key = hashlib.sha256("".join(index.image_digest).encode()).hexdigest()[:20]
            path = cache_dir / model.image_encoder.fingerprint[:20] / f"images-{key}.pt"

            def images() -> torch.Tensor:
                out = []
                for start in tqdm(range(0, len(index.image_bytes), batch_size), desc="image features", unit="batch"):
                    pixels = np.stack([decode_colour(b) for b in index.image_bytes[start:start + batch_size]])
                    out.append(model.image_encoder(model.image_encoder.preprocess(pixels)).half().cpu())
                return torch.cat(out)

            image_tokens = cached_tensors(path, images)
        if not model.text_encoder.trainable:
            key = hashlib.sha256("\n".join(index.prompts).encode()).hexdigest()[:20]
            path = cache_dir / model.text_encoder.fingerprint[:20] / f"prompts-{key}.pt"

            def prompts() -> dict:
                toks, masks = [], []
                for start in range(0, len(index.prompts), batch_size):
                    t, m = model.text_encoder(index.prompts[start:start + batch_size])
                    toks.append(t.half().cpu())
                    masks.append(m.cpu())
                return {"tokens": torch.cat(toks), "mask": torch.cat(masks)}

            cached = cached_tensors(path, prompts)
            text_tokens, text_mask = cached["tokens"], cached["mask"]
        return cls(image_tokens, text_tokens, text_mask)
