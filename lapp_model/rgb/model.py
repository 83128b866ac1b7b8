"""The RGB LACO (the paper's): image encoder + text encoder + network, conditioned in one call.

``LacoModel.condition(frame, prompt)`` is what a planner uses: it encodes the frame's colour
image and the prompt once and returns a :class:`lapp_model.core.predictor.LacoPredictor` whose
``prob(q)`` / ``prob_and_grad(q)`` answer for any batch of configurations (the same contract
as :class:`lapp_model.rgbd.model.RgbdLacoModel`). Training calls ``forward`` on token batches.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec, build_image_encoder, build_text_encoder
from lapp_model.core.frame import RgbdFrame
from lapp_model.core.predictor import LacoLogits, LacoPredictor
from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig


@dataclass(frozen=True)
class LacoConfig:
    image_encoder: ImageEncoderSpec = field(default_factory=lambda: ImageEncoderSpec(kind="scratch"))
    text_encoder: TextEncoderSpec = field(default_factory=lambda: TextEncoderSpec(kind="sentence_transformers"))
    network: LacoNetworkConfig = field(default_factory=LacoNetworkConfig)

    network_key: ClassVar[str] = "network"
    """The network config's key, the same in a training YAML's ``model:`` section and an export's
    ``config.json``."""


class LacoModel(nn.Module):
    kind = "rgb"
    """The model kind (``lapp_model.core.predictor.MODEL_KINDS``), written into an export."""
    encoder_names = ("image_encoder", "text_encoder")
    """The encoders the model has, each with its spec in the config and the export."""

    def __init__(self, config: LacoConfig):
        super().__init__()
        self.config = config
        self.image_encoder = build_image_encoder(config.image_encoder)
        self.text_encoder = build_text_encoder(config.text_encoder)
        net = config.network
        if net.image_token_dim != self.image_encoder.token_dim or net.text_token_dim != self.text_encoder.token_dim:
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

    def shift_collision_logit(self, offset: float) -> None:
        """Add a constant to the ``y_l`` logit (the sampling prior, see the training module)."""
        last = [m for m in self.network.head_l.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.bias += offset

    @torch.no_grad()
    def condition(self, frame: RgbdFrame | np.ndarray, prompt: str, chunk_size: int | None = None) -> LacoPredictor:
        """A predictor for one frame (its colour is what this model sees; an H x W x 3 uint8
        image alone is accepted too) and one prompt."""
        image = frame.colour if isinstance(frame, RgbdFrame) else frame
        self.eval()
        pixels = self.image_encoder.preprocess(image)
        image_tokens, text_tokens, text_mask = self.encode(pixels, [prompt])
        return self.network.condition(image_tokens[0], text_tokens[0], text_mask[0], chunk_size=chunk_size)
