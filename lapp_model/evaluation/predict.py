"""Predictions of exported models over a shard index's samples, conditioned as a planner would.

Each (image, prompt) is conditioned once and all its states are batched. What several models
of one evaluation share (a frozen text encoder's prompt tokens, the RGB-D front end's points)
is computed once for all of them.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lapp_data.cache import cache_dir
from lapp_data.image_codec import decode_colour
from lapp_model.inputs.point_bank import PointBank
from lapp_model.inputs.shard_index import ShardIndex


PROMPT_BATCH = 64
"""Prompts per text-encoder call in :meth:`SharedInputs.encode_prompts`."""


class SharedInputs:
    """What the models of one evaluation share, computed once for all of them.

    - A frozen text encoder's tokens of each prompt, for every model with that encoder (by
      fingerprint: the three models of ``dvc.yaml`` all read frozen MiniLM, ~20 ms a prompt,
      1,037 prompts on the default test splits). A trainable encoder's tokens are its model's own.
    - Each image's scene points (the RGB-D front end, :mod:`lapp_model.rgbd.scene_points`), once per
      front-end config for every RGB-D model with it: a :class:`lapp_model.inputs.point_bank.PointBank`
      of the test images, built in ``workers`` processes and kept in the data cache as training
      keeps its own (``LAPP_CACHE_DIR``), so a rerun reads it back.

    Prompts are encoded in batches (``encode_prompts``) and each frame's points are the front
    end's own, so the predictions are the ones that conditioning one (image, prompt) at a time
    gives, to float rounding (a test checks it).
    """

    def __init__(self, index: ShardIndex, cache: Path | None = None, workers: int = 2) -> None:
        self.index, self.cache, self.workers = index, cache, workers
        self._tokens: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._banks: dict[str, object] = {}

    def prompt_tokens(self, model, prompt: int) -> tuple[torch.Tensor, torch.Tensor]:
        key = (self._encoder_key(model), prompt)
        if key not in self._tokens:
            self.encode_prompts(model, [prompt])
        return self._tokens[key]

    def encode_prompts(self, model, prompts, batch: int = PROMPT_BATCH) -> None:
        """Encode the ``prompts`` (ids) not known yet, ``batch`` at a time: MiniLM costs ~12 ms a
        call for one prompt on 2 cores, barely more for 64 (padding is masked, so a prompt's
        tokens are the ones it gets alone, to float rounding)."""
        encoder, key = model.text_encoder, self._encoder_key(model)
        todo = sorted(p for p in {int(p) for p in prompts} if (key, p) not in self._tokens)
        for start in range(0, len(todo), batch):
            chunk = todo[start:start + batch]
            tokens, mask = encoder([self.index.prompts[p] for p in chunk])
            for row, p in enumerate(chunk):
                self._tokens[(key, p)] = (tokens[row], mask[row])

    @staticmethod
    def _encoder_key(model):
        """A frozen encoder's tokens serve every model with that encoder; a trainable one's are its model's."""
        encoder = model.text_encoder
        return encoder.fingerprint if not encoder.trainable else id(model)

    def points(self, model):
        """The test images' points through an RGB-D ``model``'s front end."""


        net = model.config.network
        key = json.dumps([asdict(net.kinematics), asdict(net.points)], sort_keys=True)
        if key not in self._banks:
            root = self.cache if self.cache is not None else cache_dir("features") / "points"
            self._banks[key] = PointBank.build(self.index, net.kinematics, net.points, root, workers=self.workers)
        return self._banks[key]


class _Conditioner:
    """Conditions a model on (image, prompt) pairs visited in image order.

    A model's encoding of the image (an RGB model's image tokens, an RGB-D model's
    :class:`lapp_model.rgbd.network.FrameEncoding`) is kept while its image's prompts are visited;
    prompt tokens and an RGB-D model's points come from the evaluation's :class:`SharedInputs`.
    """

    def __init__(self, model, shared: SharedInputs) -> None:
        self.model, self.shared, self.index = model, shared, shared.index
        self.rgbd = model.kind == "rgbd"
        self.points = shared.points(model) if self.rgbd else None
        if self.rgbd:
            model.check_wording()
        self._image: int | None = None
        self._encoded = None

    def _encode_image(self, image: int):
        encoder = self.model.image_encoder
        return encoder(encoder.preprocess(decode_colour(self.index.image_bytes[image])))[0]

    def __call__(self, image: int, prompt: int):
        if self.rgbd:  # RgbdLacoModel.condition, with the shared points and tokens
            bank, net = self.points, self.model.network
            if image != self._image:
                self._image = image
                self._encoded = net.encode_frame(bank.xyz[image], bank.rgb[image], bank.valid[image],
                                                 float(bank.table_height[image]))
            tokens, mask = self.shared.prompt_tokens(self.model, prompt) if net.cfg.use_language else (None, None)
            return net.condition_encoded(self._encoded, tokens, mask)
        if image != self._image:
            self._image, self._encoded = image, self._encode_image(image)
        return self.model.network.condition(self._encoded, *self.shared.prompt_tokens(self.model, prompt))


@torch.no_grad()
def predict(model, index: ShardIndex, rows: np.ndarray, batch_states: int = 4096,
            shared: SharedInputs | None = None) -> np.ndarray:
    """P(forbidden collision) for the given sample rows (``shared``: what other models of the same
    evaluation have already computed)."""
    model.eval()
    probs = np.empty(len(rows), dtype=np.float32)
    keys = np.stack([index.sample_image[rows], index.sample_prompt[rows]], axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    groups = np.split(order, np.flatnonzero(np.any(np.diff(keys[order], axis=0) != 0, axis=1)) + 1)
    shared = shared if shared is not None else SharedInputs(index)
    if _reads_prompts(model):
        shared.encode_prompts(model, np.unique(keys[:, 1]))
    condition = _Conditioner(model, shared)
    for group in tqdm(groups, desc="evaluate", unit="group", leave=False):
        predictor = condition(*(int(v) for v in keys[group[0]]))
        q = index.joints[index.sample_state[rows[group]]]
        for start in range(0, len(group), batch_states):
            probs[group[start:start + batch_states]] = predictor.prob(q[start:start + batch_states]).cpu().numpy()
    return probs


def _reads_prompts(model) -> bool:
    """Whether conditioning reads the prompt's tokens (an RGB-D no-language model's does not)."""
    return model.network.cfg.use_language if model.kind == "rgbd" else True
