"""The RGB-D LACO as one object: text encoder + RGB-D network, conditioned in one call.

``RgbdLacoModel.condition(frame, prompt)`` is the same contract as
:meth:`lapp_model.rgb.model.LacoModel.condition`: the frame and the prompt are encoded once and
the returned predictor answers ``prob(q)`` / ``prob_and_grad(q)`` for any batch. The frame
is an :class:`RgbdFrame` (colour, aligned depth, the camera with its pose in the robot base
frame, and the arm's configuration at capture); a bare colour image is refused with a
message, never read as a frame without depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import torch
from torch import nn

from lapp_data.language import prompt_phrases
from lapp_model.backbones import TextEncoderSpec, build_text_encoder
from lapp_model.core.frame import RgbdFrame
from lapp_model.rgbd.network import RgbdLacoNetwork, RgbdNetworkConfig, RgbdPredictor
from lapp_model.rgbd.scene_points import ScenePoints, ScenePointsError, scene_points

__all__ = ["RgbdLacoConfig", "RgbdLacoModel"]

PROMPT_CACHE_SIZE = 1024


@dataclass(frozen=True)
class RgbdLacoConfig:
    text_encoder: TextEncoderSpec = field(
        default_factory=lambda: TextEncoderSpec(kind="sentence_transformers", granularity="phrases"))
    network: RgbdNetworkConfig = field(default_factory=RgbdNetworkConfig)

    network_key: ClassVar[str] = "rgbd_network"
    """The network config's key, the same in a training YAML's ``model:`` section and an export's
    ``config.json``."""

    def __post_init__(self) -> None:
        net, text = self.network, self.text_encoder
        if net.use_language and net.grounding == "phrase_similarity" and text.granularity != "phrases":
            raise ValueError("RgbdLacoConfig: rgbd_network.grounding 'phrase_similarity' compares points with phrase "
                             "embeddings; set text_encoder.granularity: phrases (or grounding: cross_attention)")


class RgbdLacoModel(nn.Module):
    kind = "rgbd"
    """The model kind (``lapp_model.core.predictor.MODEL_KINDS``), written into an export."""
    encoder_names = ("text_encoder",)
    """The encoders the model has: colour reaches it through the points, with no image tower."""

    def __init__(self, config: RgbdLacoConfig):
        super().__init__()
        self.text_encoder = build_text_encoder(config.text_encoder)
        if config.network.text_token_dim != self.text_encoder.token_dim:
            # the token width is a fact of the encoder; the network follows it
            config = replace(config, network=replace(config.network, text_token_dim=self.text_encoder.token_dim))
        self.config = config
        self.network = RgbdLacoNetwork(config.network)
        self._prompt_cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        if config.network.anchor_phrases:
            self.set_anchor_phrases(config.network.anchor_phrases)

    def set_anchor_phrases(self, phrases: tuple[str, ...]) -> None:
        """Fix the anchor vocabulary (``RgbdNetworkConfig.anchor_phrases``) and its embeddings."""
        if phrases and not self.network.by_similarity:
            raise ValueError("RgbdLacoModel.set_anchor_phrases: anchors need rgbd_network.grounding "
                             "phrase_similarity with language")
        if phrases and self.text_encoder.trainable:
            raise ValueError("RgbdLacoModel.set_anchor_phrases: anchors need a frozen text encoder (their "
                             "embeddings are not weights)")
        phrases = tuple(phrases)
        self.config = replace(self.config, network=replace(self.config.network, anchor_phrases=phrases))
        self.network.cfg = self.config.network
        if self.network.by_similarity:
            if not phrases:
                self.network.set_anchors(self.network.anchors[:0])
                return
            parts = [prompt_phrases(p) for p in phrases]
            if any(len(part) != 1 for part in parts):
                raise ValueError("RgbdLacoModel.set_anchor_phrases: each anchor must be one phrase (non-empty, no "
                                 "comma)")
            words = [part[0] for part in parts]  # normalised as a prompt's phrases are
            template = self.text_encoder.phrase_template
            self.network.set_anchors(self.point_space_embeddings(words),
                                     self.text_encoder.embed_phrases(words, template) if template != "{}" else None)

    def shift_collision_logit(self, offset: float) -> None:
        """Add a constant to the ``y_l`` logit (the sampling prior, see the training module): the head's
        ``y_l`` is a log-sum-exp over link points of its first output, so the constant goes to that
        output's bias."""
        last = [m for m in self.network.head.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.bias[0] += offset

    def point_space_embeddings(self, phrases) -> torch.Tensor:
        """(P, D) the bare phrases' unit embeddings: the space the points are aligned to and a
        prompt's phrase is snapped into (the encoder's ``phrase_template`` words only the
        comparison with the anchors, :meth:`RgbdLacoNetwork.snap`)."""
        return self.text_encoder.embed_phrases(list(phrases))

    def check_wording(self) -> None:
        """A template needs the anchors: without them a worded phrase is compared with the points as is."""
        if self.network.by_similarity and self.text_encoder.phrase_template != "{}" \
                and self.network.anchors.shape[0] == 0:
            raise ValueError(f"RgbdLacoModel: the text encoder words phrases as "
                             f"{self.text_encoder.phrase_template!r}, which only the anchor phrases (set by "
                             f"training, kept by export) translate into the points' space; this model has none")

    def prompt_tokens(self, prompt: str) -> tuple[torch.Tensor, torch.Tensor]:
        """The prompt's text tokens and mask; a frozen encoder's are kept (a planner asks for the
        same few prompts over and over, and MiniLM costs ~25 ms a call on 2 cores)."""
        cached = self._prompt_cache.get(prompt)
        if cached is None:
            tokens, mask = self.text_encoder([prompt])
            cached = (tokens[0], mask[0])
            if not self.text_encoder.trainable:
                if len(self._prompt_cache) >= PROMPT_CACHE_SIZE:
                    self._prompt_cache.pop(next(iter(self._prompt_cache)))
                self._prompt_cache[prompt] = cached
        return cached

    def frame_points(self, frame: RgbdFrame) -> ScenePoints:
        """The frame's obstacle points (the non-learned front end, :mod:`lapp_model.rgbd.scene_points`)."""
        if not isinstance(frame, RgbdFrame):
            raise ScenePointsError(f"an RGB-D LACO model is conditioned on an RgbdFrame (colour, depth, camera pose, "
                                   f"capture joints); got {type(frame).__name__}. A colour image alone has no depth")
        return scene_points(frame.colour, frame.depth_mm, frame.camera, frame.capture_joints,
                            self.config.network.kinematics, self.config.network.points)

    @torch.no_grad()
    def condition(self, frame: RgbdFrame, prompt: str, chunk_size: int | None = None,
                  points: ScenePoints | None = None) -> RgbdPredictor:
        """A predictor for one frame and one prompt (``points``: the frame's, when already computed)."""
        self.eval()
        self.check_wording()
        points = self.frame_points(frame) if points is None else points
        tokens, mask = self.prompt_tokens(prompt) if self.config.network.use_language else (None, None)
        return self.network.condition(torch.from_numpy(points.xyz), torch.from_numpy(points.rgb),
                                      torch.from_numpy(points.valid), float(points.table_height), tokens, mask,
                                      chunk_size=chunk_size)
