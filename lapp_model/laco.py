"""LACO as one object: image encoder + text encoder + network, conditioned in one call.

``LacoModel.condition(image, prompt)`` is what a planner uses: it encodes the image and
the prompt once and returns a predictor whose ``prob(q)`` / ``prob_and_grad(q)`` answer
for any batch of configurations. Training calls ``forward`` on token batches instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from lapp_model.backbones import (ImageEncoderSpec, TextEncoderSpec, build_image_encoder, build_text_encoder)
from lapp_model.network import ConditionedPredictor, LacoLogits, LacoNetwork, LacoNetworkConfig


@dataclass(frozen=True)
class LacoConfig:
    image_encoder: ImageEncoderSpec = field(default_factory=lambda: ImageEncoderSpec(kind="scratch"))
    text_encoder: TextEncoderSpec = field(default_factory=lambda: TextEncoderSpec(kind="sentence_transformers"))
    network: LacoNetworkConfig = field(default_factory=LacoNetworkConfig)


class LacoModel(nn.Module):
    def __init__(self, config: LacoConfig):
        super().__init__()
        self.config = config
        self.image_encoder = build_image_encoder(config.image_encoder)
        self.text_encoder = build_text_encoder(config.text_encoder)
        net = config.network
        if net.image_token_dim != self.image_encoder.token_dim or net.text_token_dim != self.text_encoder.token_dim:
            from dataclasses import replace

            # The token widths are facts of the encoders; the network follows them.
            net = replace(net, image_token_dim=self.image_encoder.token_dim, text_token_dim=self.text_encoder.token_dim)
            self.config = replace(config, network=net)
        self.network = LacoNetwork(net)

    def encode(self, pixels: torch.Tensor, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        image_tokens = self.image_encoder(pixels)
        text_tokens, text_mask = self.text_encoder(prompts)
        return image_tokens, text_tokens, text_mask

    def forward(self, image_tokens, text_tokens, text_mask, q) -> LacoLogits:
        return self.network(image_tokens, text_tokens, text_mask, q)

    @torch.no_grad()
    def condition(self, image: np.ndarray, prompt: str, chunk_size: int | None = None) -> ConditionedPredictor:
        """A predictor for one camera image (H x W x 3 uint8) and one prompt."""
        self.eval()
        pixels = self.image_encoder.preprocess(image)
        image_tokens, text_tokens, text_mask = self.encode(pixels, [prompt])
        return self.network.condition(image_tokens[0], text_tokens[0], text_mask[0], chunk_size=chunk_size)
