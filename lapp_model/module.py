"""LACO's training (the LightningModule): the loss, the optimiser schedule and the
per-``n_conditioned`` metrics around a :class:`lapp_model.laco.LacoModel`.

Loss: BCE(``y_l``) + ``aux_weight`` * BCE(``y``), the auxiliary unconditioned label helping
the network learn geometry independent of language. AdamW with a cosine decay to
``lr_min`` (the paper: 3e-5 -> 1e-7, weight decay 0.1).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import lightning as L
import numpy as np
import torch

from lapp_data.cli import UserInputError
from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec
from lapp_model.export import (CONFIG_FILE, ModelLoadError, config_from_export, fold_logit_offset, load_weights,
                               read_config)
from lapp_model.laco import LacoConfig, LacoModel
from lapp_model.metrics import confusion_counts, metrics_from_counts
from lapp_model.network import LacoLogits, LacoNetworkConfig, bce_loss
from lapp_model.point_augmentation import PointAugmentation
from lapp_model.rgbd_laco import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd_network import RgbdNetworkConfig, point_loss


MAX_CATEGORIES = 64
"""Width of the category head: the vocabulary's categories, by their sorted position (24 today)."""
MAX_OBJECT_SLOTS = 16
ALIGNMENT_SCALE = 1.0 / 0.07
"""Inverse temperature of the point-to-name alignment (CLIP's initial one)."""


def image_object_categories(index) -> torch.Tensor:
    """(images, MAX_OBJECT_SLOTS): each image's objects as positions in the sorted vocabulary, -1 beyond."""
    vocabulary = sorted(index.manifest.vocabulary)
    if len(vocabulary) > MAX_CATEGORIES:
        raise ValueError(f"{index.root}: {len(vocabulary)} categories; the category head holds {MAX_CATEGORIES}")
    table = torch.full((len(index.image_scene), MAX_OBJECT_SLOTS), -1, dtype=torch.long)
    position = {name: i for i, name in enumerate(vocabulary)}
    for i, scene in enumerate(index.image_scene):
        objects = json.loads(index.scene_json[scene])["objects"][:MAX_OBJECT_SLOTS]
        table[i, :len(objects)] = torch.tensor([position.get(o["category"], -1) for o in objects], dtype=torch.long)
    return table


def training_categories(index, train_splits) -> list[str]:
    """The categories of the index's scenes in ``train_splits``, sorted."""
    images = np.unique(index.sample_image[index.select(train_splits)])
    return sorted({o["category"] for scene in {index.image_scene[i] for i in images}
                   for o in json.loads(index.scene_json[scene])["objects"]})


def vocabulary_phrases(index, train_splits) -> list[tuple[str, str]]:
    """Each phrase of :func:`training_vocabulary` with the category it names, in its order."""
    vocabulary = index.manifest.vocabulary
    return [(phrase, name) for name in training_categories(index, train_splits)
            for phrase in (name, *(f"{colour} {name}" for colour in vocabulary[name].palette))]


def training_vocabulary(index, train_splits) -> tuple[str, ...]:
    """The phrases a training run's prompts are made of: each training category by name, alone and
    with each colour of its palette (``lapp_data.prompts``'s default and augmented prompts), in a
    fixed order. These are the RGB-D network's anchor phrases."""
    return tuple(phrase for phrase, _ in vocabulary_phrases(index, train_splits))


class FreezeError(UserInputError, ValueError):
    """``model.freeze`` names something that is not a part of the network."""


def anchor_union(inherited: Sequence[str], vocabulary: Sequence[str]) -> tuple[str, ...]:
    """A fine-tuned model's anchor phrases: the export's (in their order), then the fine-tuning
    data's phrases it lacked. The model keeps every name it was trained to ground and gains the
    new data's (a twin rig's YCB objects); without an export this is ``vocabulary`` itself."""
    known = set(inherited)
    return (*inherited, *(phrase for phrase in vocabulary if phrase not in known))


def freeze_parts(network: torch.nn.Module, names: Sequence[str]) -> None:
    """Keep the named parts of ``network`` at their weights: a part is a sub-module or parameter as the
    network names it (``point_in``, ``edges``, ``edges.0``, ``head``, ``link_embed``; for the RGB-D network's
    point encoder, ``point_in`` and ``edges``). The optimiser takes only trainable parameters, so a frozen
    part gets neither steps nor weight decay. An unknown name is an error, listing the parts there are."""
    parameters = dict(network.named_parameters())
    parts = sorted({key.split(".", 1)[0] for key in parameters})
    for name in names:
        chosen = [p for key, p in parameters.items() if key == name or key.startswith(f"{name}.")]
        if not chosen:
            raise FreezeError(f"model.freeze: {name!r} is not a part of the network; its parts are "
                              f"{', '.join(parts)}")
        for parameter in chosen:
            parameter.requires_grad_(False)


def _comparable(config: LacoConfig | RgbdLacoConfig) -> dict:
    """A model config as nested plain data, without the RGB-D anchor phrases (data-derived, see
    :func:`anchor_union`): what a fine-tuning config must share with its export."""
    data = json.loads(json.dumps(asdict(config)))  # tuples -> lists, as the export's JSON holds them
    data["network"].pop("anchor_phrases", None)
    return data


def _first_difference(export: dict, own: dict, where: str = "") -> tuple[str, object, object] | None:
    """The first field (dotted path, in the export's order) whose value differs, or None."""
    for key in {**export, **own}:
        a, b = export.get(key), own.get(key)
        path = f"{where}.{key}" if where else key
        if isinstance(a, dict) and isinstance(b, dict):
            found = _first_difference(a, b, path)
            if found:
                return found
        elif a != b:
            return path, a, b
    return None


def start_from_export(model: LacoModel | RgbdLacoModel, path: Path) -> tuple[str, ...]:
    """Load the exported model at ``path`` into ``model`` (built from the fine-tuning config) and return
    its anchor phrases (() for an RGB model), which ``model`` then holds too.

    The configs must agree in every field but the anchors, else it is refused naming the first field
    that differs: loading weights into another shape of network would fail half-way, and into the same
    shape with other settings (radii, a text encoder) would silently mean something else. The weights
    are then checked as ``lapp_model.load`` checks them (all tensors, shapes, dtypes, finite,
    encoder fingerprints)."""
    path = Path(path)
    where = path / CONFIG_FILE
    config = read_config(path)
    kind = config.get("network_kind", "rgb")
    asks = "rgbd" if isinstance(model, RgbdLacoModel) else "rgb"
    if kind != asks:
        raise ModelLoadError(f"{where}: network_kind is {json.dumps(kind)}, the config asks {json.dumps(asks)} "
                             f"({'model.rgbd_network is set' if asks == 'rgbd' else 'no model.rgbd_network'})")
    exported = config_from_export(path, config)
    difference = _first_difference(_comparable(exported), _comparable(model.config))
    if difference:
        field, theirs, ours = difference
        raise ModelLoadError(f"{where}: {field} is {json.dumps(theirs)}, the config asks {json.dumps(ours)}")
    load_weights(model, path, config)
    anchors = exported.network.anchor_phrases if isinstance(exported, RgbdLacoConfig) else ()
    if anchors:
        model.set_anchor_phrases(anchors)
    return tuple(anchors)


class LacoTrainingModule(L.LightningModule):
    """How a :class:`LacoModel` (``self.model``, what export writes) is trained and validated.

    LightningCLI builds it from the ``model:`` section of ``configs/*.yaml``. A checkpoint
    stores only its hyper-parameters (no class path), so checkpoints from before it was
    renamed from ``LacoModule`` load and export unchanged.
    """

    def __init__(self, image_encoder: ImageEncoderSpec = ImageEncoderSpec(kind="scratch"),
                 text_encoder: TextEncoderSpec = TextEncoderSpec(kind="sentence_transformers"),
                 network: LacoNetworkConfig = LacoNetworkConfig(), lr: float = 3e-5, lr_min: float = 1e-7,
                 weight_decay: float = 0.1, aux_weight: float = 1.0, warmup_steps: int = 0,
                 image_objectness_weight: float = 0.0, rgbd_network: RgbdNetworkConfig | None = None,
                 point_weight: float = 1.0, category_weight: float = 0.0, init_from: str | None = None,
                 freeze: Sequence[str] = (), augmentation: PointAugmentation = PointAugmentation(),
                 colour_weight: float = 0.0):
        """``image_objectness_weight`` > 0 adds a training-only per-patch "object centre here"
        loss on a trainable ViT image tower (:mod:`lapp_model.image_targets` says why).

        ``rgbd_network`` set: the RGB-D LACO (:mod:`lapp_model.rgbd_network`) instead of the
        RGB one (``image_encoder`` and ``network`` are then unused), trained with
        ``point_weight`` times its grounding loss against the simulator's masks and
        ``category_weight`` times a training-only per-point loss: which category of the
        dataset's vocabulary the point's object is, so the point features learn shape and
        colour before grounding has to match them with words. With ``phrase_similarity``
        grounding it is a contrastive alignment of each object point's sentence-space vector
        with its category name's embedding, against the names of every category the training
        scenes hold (never a held-out one); otherwise a linear head of this module (not of the
        exported network).

        ``init_from``: fine-tune, starting from the exported model in that directory (``models/NAME``;
        :func:`start_from_export` says what must match). Its ``y_l`` head holds the calibrated logit
        (the export folded the sampling prior in), so ``attach_data`` takes the prior out again: training
        resumes at the optimum of its own weighted loss and validation reports the export's
        probabilities before the first step. Its anchor phrases stay and the fine-tuning data's are
        added (:func:`anchor_union`). ``freeze``: parts of the network kept at their weights
        (:func:`freeze_parts`), e.g. ``[point_in, edges]``, the RGB-D point encoder.

        ``colour_weight`` > 0 (``phrase_similarity``): the alignment also contrasts each object point's
        own colour with its name (``"red chair"``) against the name's other colours, at that weight
        relative to the name term (the training vocabulary's phrases, each name with each colour of
        its palette, are the candidates). Why: aligned
        with the bare name only, a red chair's point sits as near "blue chair" as "red chair" (MiniLM
        puts the two 0.76 apart, the name 0.77-0.81 from each), so a colour that no object has still
        matches it; contrasted with its category's other colours, it sits nearer its own.

        ``augmentation`` (RGB-D, training steps only): each batch frame's points turned about the
        base z axis with the states' first joint, and re-lit (:mod:`lapp_model.point_augmentation`
        says why the labels stay exact)."""
        super().__init__()
        self.save_hyperparameters()
        # a checkpoint's hyper-parameters give the dataclass back as a dict
        self.augmentation = augmentation if isinstance(augmentation, PointAugmentation) else \
            PointAugmentation(**augmentation)
        if rgbd_network is not None:
            self.model = RgbdLacoModel(RgbdLacoConfig(text_encoder=text_encoder, network=rgbd_network))
        else:
            self.model = LacoModel(LacoConfig(image_encoder=image_encoder, text_encoder=text_encoder, network=network))
        freeze_parts(self.model.network, freeze)
        self.inherited_anchor_phrases: tuple[str, ...] = ()
        if init_from is not None:
            self.inherited_anchor_phrases = start_from_export(self.model, Path(init_from))
        self._prior_folded_in = init_from is not None
        self.points = None
        self.category_head = None
        self.image_categories = None
        if category_weight > 0:
            if rgbd_network is None:
                raise ValueError("LacoTrainingModule.category_weight > 0 needs rgbd_network (per-point targets)")
            if not self.model.network.by_similarity:
                self.category_head = torch.nn.Linear(rgbd_network.d_point, MAX_CATEGORIES)
        self.category_names = None
        self.object_phrases = None
        if colour_weight < 0:
            raise ValueError(f"LacoTrainingModule.colour_weight must be >= 0; got {colour_weight}")
        if colour_weight > 0 and not (category_weight > 0 and rgbd_network is not None
                                      and self.model.network.by_similarity):
            raise ValueError("LacoTrainingModule.colour_weight > 0 needs category_weight > 0 and phrase_similarity "
                             "grounding")
        self.objectness = None
        if image_objectness_weight > 0:
            encoder = self.model.image_encoder
            if not encoder.trainable:
                raise ValueError("LacoTrainingModule.image_objectness_weight > 0 needs a trainable image encoder "
                                 "(a frozen one cannot learn from it)")
            self.objectness = torch.nn.Linear(encoder.token_dim, 1)
        self.image_targets = None
        self.index = None
        self.bank = None
        self.collision_weight = 1.0
        self._eval_outputs: list[dict] = []
        # Drawing colliding samples w times as often multiplies the odds the network learns
        # by w; adding -log(w) to the y_l logit gives calibrated probabilities again (used
        # in validation, and folded into the head's bias on export).
        self.register_buffer("y_l_logit_offset", torch.zeros(()))

    @property
    def is_rgbd(self) -> bool:
        return isinstance(self.model, RgbdLacoModel)

    def attach_data(self, index, bank, collision_weight: float = 1.0, points=None,
                    train_splits: tuple[str, ...] = ("train",)) -> None:
        """Called by the DataModule: the prompts, (when frozen) the precomputed tokens, the
        oversampling of colliding samples to correct for, (RGB-D) every image's points and the
        splits it trains on (whose categories are the only names the model is taught)."""
        self.index, self.bank, self.points = index, bank, points
        if self.hparams.category_weight > 0:
            self.image_categories = image_object_categories(index)
            if self.hparams.colour_weight > 0:
                self._attach_phrase_targets(index, train_splits)
            elif self.category_head is None:
                self.category_names = self._category_name_embeddings(index, train_splits)
        if self.is_rgbd and self.model.network.by_similarity:
            self.model.set_anchor_phrases(anchor_union(self.inherited_anchor_phrases,
                                                       training_vocabulary(index, train_splits)))
        self.collision_weight = collision_weight
        if self.objectness is not None:
            from lapp_model.image_targets import image_patch_targets

            grid = round((self.model.image_encoder.num_tokens - 1) ** 0.5)
            if grid * grid + 1 != self.model.image_encoder.num_tokens:
                raise ValueError("image_objectness_weight needs a ViT tower (CLS + a square grid of patch tokens)")
            self.image_targets = tuple(torch.from_numpy(a) for a in
                                       image_patch_targets(index.scene_json, index.image_scene, grid))
        self.y_l_logit_offset.fill_(-math.log(collision_weight) if collision_weight > 0 else 0.0)
        if self._prior_folded_in:  # an export's head: take the sampling prior out again (see __init__)
            fold_logit_offset(self.model, -float(self.y_l_logit_offset))
            self._prior_folded_in = False

    # -- tokens ------------------------------------------------------------------------
    def _tokens(self, batch: dict):
        bank = self.bank
        if bank is not None and bank.image_tokens is not None:
            image_tokens = bank.image_tokens[batch["image"].cpu()].to(self.device, torch.float32)
        else:
            image_tokens = self.model.image_encoder(self.model.image_encoder.preprocess(batch["pixels"]))
        return (image_tokens, *self._text(batch))

    def forward(self, batch: dict):
        image_tokens, text_tokens, text_mask = self._tokens(batch)
        return self.model(image_tokens, text_tokens, text_mask, batch["q"].float())

    def _text(self, batch: dict):
        bank = self.bank
        if bank is not None and bank.text_tokens is not None:
            idx = batch["prompt"].cpu()
            return bank.text_tokens[idx].to(self.device, torch.float32), bank.text_mask[idx].to(self.device)
        return self.model.text_encoder([self.index.prompts[i] for i in batch["prompt"].tolist()])

    def _rgbd_forward(self, batch: dict, augment: bool = False):
        """RGB-D: ``(G, K)`` logits of a batch of contexts and the grounding loss of its points.

        Each distinct image of the batch is encoded once (its points do not depend on the prompt);
        ``augment``: with its frames and states transformed by ``augmentation``."""
        net, bank = self.model.network, self.points
        image = batch["image"].cpu()
        unique, inverse = torch.unique(image, return_inverse=True)
        dev = self.device  # the bank stays in host memory; a batch's rows go to the device
        frame_valid = bank.valid[unique].to(dev)
        frame_xyz, frame_rgb, q = bank.xyz[unique].to(dev), bank.rgb[unique].to(dev), batch["q"].float()
        if augment and self.augmentation.active:
            drawn = self.augmentation.draw(len(unique), dev)
            frame_xyz, frame_rgb = drawn.points(frame_xyz, frame_rgb)
            q = drawn.states(q, inverse.to(dev))
        frame_features = net.object_features(net.encode_points(frame_xyz, frame_rgb, frame_valid,
                                                               bank.table_height[unique].to(dev)), frame_valid)
        features = frame_features[inverse.to(dev)]
        xyz, valid, height = frame_xyz[inverse.to(dev)], bank.valid[image].to(dev), bank.table_height[image].to(dev)
        text_tokens, text_mask = self._text(batch) if net.cfg.use_language else (None, None)
        if net.refines_without_prompt:  # the refined points do not depend on the prompt: once per image
            refined = net.refine(frame_features, frame_valid)
            point_logits = net.ground_refined(refined[inverse.to(dev)], text_tokens, text_mask)
            if net.by_similarity:  # the category loss aligns the points that phrases are matched with
                frame_features = refined
        else:
            point_logits = net.ground(features, valid, text_tokens, text_mask)
        logits = net.state_logits(net.context(xyz, valid, height, point_logits), q)
        labelled, is_object, allowed = (t.to(dev) for t in bank.targets(image, batch["allowed"].cpu()))
        grounding = point_loss(point_logits, valid & labelled, is_object, allowed, net.cfg.use_language)
        if self.image_categories is not None:
            grounding = grounding + self.hparams.category_weight * self._category_loss(frame_features, unique)
        return logits, grounding

    def _category_name_embeddings(self, index, train_splits) -> torch.Tensor:
        """(MAX_CATEGORIES, D) the sorted vocabulary's names as phrase embeddings; zero rows for the
        categories no training scene holds (they are never a candidate)."""
        vocabulary = sorted(index.manifest.vocabulary)
        names = training_categories(index, train_splits)
        vectors = self._phrase_vectors(names)
        table = torch.zeros(MAX_CATEGORIES, vectors.shape[-1])
        table[[vocabulary.index(name) for name in names]] = vectors
        return table

    def _phrase_vectors(self, phrases) -> torch.Tensor:
        """(P, D) the alignment's targets for ``phrases``: a phrase-similarity model's point-space
        embeddings (bare, whatever the encoder's phrase_template), else the text encoder's first token."""
        if self.is_rgbd and self.model.network.by_similarity:
            return self.model.point_space_embeddings(phrases).float().cpu()
        tokens, _ = self.model.text_encoder(list(phrases))
        return tokens[:, 0].float().cpu()

    def _attach_phrase_targets(self, index, train_splits) -> None:
        """``colour_weight``'s candidates and targets: ``phrase_embeddings`` (P, D), the training
        vocabulary's; each row's category (``phrase_category``) and whether it is a bare name
        (``phrase_is_name``); ``object_phrases`` (images, MAX_OBJECT_SLOTS, 2), each object's name and
        colour-with-name as rows (-1: none, a held-out category or a colour outside the palette)."""
        pairs = vocabulary_phrases(index, train_splits)
        row = {phrase: i for i, (phrase, _) in enumerate(pairs)}
        names = sorted({name for _, name in pairs})
        self.phrase_category = torch.tensor([names.index(name) for _, name in pairs])
        self.phrase_is_name = torch.tensor([phrase == name for phrase, name in pairs])
        self.phrase_embeddings = self._phrase_vectors([phrase for phrase, _ in pairs])
        table = torch.full((len(index.image_scene), MAX_OBJECT_SLOTS, 2), -1, dtype=torch.long)
        for i, scene in enumerate(index.image_scene):
            for slot, o in enumerate(json.loads(index.scene_json[scene])["objects"][:MAX_OBJECT_SLOTS]):
                name = row.get(o["category"], -1)
                table[i, slot, 0] = name
                table[i, slot, 1] = row.get(f"{o.get('colour')} {o['category']}", -1) if name >= 0 else -1
        self.object_phrases = table

    def _phrase_alignment_loss(self, features: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``colour_weight`` > 0: each object point's name among the names (the plain alignment), plus
        ``colour_weight`` times its colour among its name's colours ("red chair" against "blue chair",
        ...). The second term moves a point along its own category's colour directions only; weighted
        too high, it also pulls the point away from the bare name, which then matches less."""
        seg = self.points.segment[rows]
        on_object = (seg >= 1) & (seg < 65535)
        targets = self.object_phrases[rows[:, None], (seg - 1).clamp(min=0, max=MAX_OBJECT_SLOTS - 1)]  # (F, N, 2)
        on_object &= targets[..., 0] >= 0
        if not bool(on_object.any()):
            return features.sum() * 0.0
        z = self.model.network.point_text_embedding(features)[on_object.to(features.device)]
        dev = z.device
        phrases = self.phrase_embeddings.to(dev, z.dtype)
        logits = ALIGNMENT_SCALE * z @ phrases.T  # (M, P)
        pair = targets[on_object].to(dev)
        is_name, category = self.phrase_is_name.to(dev), self.phrase_category.to(dev)
        name_loss = torch.nn.functional.cross_entropy(logits.masked_fill(~is_name, float("-inf")), pair[:, 0])
        coloured = pair[:, 1] >= 0
        if not bool(coloured.any()):
            return name_loss
        own = (category[None, :] == category[pair[coloured, 0]][:, None]) & ~is_name[None, :]
        colour_loss = torch.nn.functional.cross_entropy(logits[coloured].masked_fill(~own, float("-inf")),
                                                        pair[coloured, 1])
        return name_loss + self.hparams.colour_weight * colour_loss

    def _category_loss(self, features: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of each object point's category; ``features`` are images ``rows``'s points'
        (with ``phrase_similarity``: refined, see ``_rgbd_forward``)."""
        if self.object_phrases is not None:
            return self._phrase_alignment_loss(features, rows)
        seg = self.points.segment[rows]
        categories = self.image_categories[rows[:, None], (seg - 1).clamp(min=0, max=MAX_OBJECT_SLOTS - 1)]
        on_object = (seg >= 1) & (seg < 65535) & (categories >= 0)
        if self.category_names is not None:  # only the training scenes' categories are candidates
            on_object &= (self.category_names != 0).any(dim=1)[categories.clamp(min=0)]
        if not bool(on_object.any()):
            return features.sum() * 0.0
        if self.category_head is not None:
            logits = self.category_head(features)
        else:
            names = self.category_names.to(features.device, features.dtype)
            z = self.model.network.point_text_embedding(features)
            logits = (ALIGNMENT_SCALE * z @ names.T).masked_fill((names == 0).all(dim=1), float("-inf"))
        return torch.nn.functional.cross_entropy(logits[on_object.to(logits.device)],
                                                 categories[on_object].to(logits.device))

    def _grouped_forward(self, batch: dict):
        """A batch of whole contexts (``ContextDataset``) -> its image tokens and ``(G, K)`` logits."""
        if self.is_rgbd:
            return None, self._rgbd_forward(batch)[0]
        image_tokens, text_tokens, text_mask = self._tokens(batch)
        return image_tokens, self.model.network.forward_grouped(image_tokens, text_tokens, text_mask,
                                                                batch["q"].float())

    # -- steps -------------------------------------------------------------------------
    def training_step(self, batch: dict, batch_idx: int):
        if self.is_rgbd:
            logits, grounding = self._rgbd_forward(batch, augment=True)
            weight = batch["valid"] * torch.where(batch["y_l"] > 0.5, self.collision_weight, 1.0)
            loss = bce_loss(logits, batch["y_l"], batch["y"], self.hparams.aux_weight, weight=weight)
            self.log("train/grounding_loss", grounding, batch_size=len(batch["image"]), sync_dist=True)
            loss = loss + self.hparams.point_weight * grounding
            n = int(batch["valid"].sum())
        elif "valid" in batch:  # grouped: (G contexts, K states each), see ContextDataset
            image_tokens, logits = self._grouped_forward(batch)
            # colliding states weighted as the per-sample loader would oversample them
            weight = batch["valid"] * torch.where(batch["y_l"] > 0.5, self.collision_weight, 1.0)
            loss = bce_loss(logits, batch["y_l"], batch["y"], self.hparams.aux_weight, weight=weight)
            n = int(batch["valid"].sum())
            if self.objectness is not None:
                loss = loss + self.hparams.image_objectness_weight * self._objectness_loss(image_tokens, batch)
        else:
            logits = self(batch)
            loss = bce_loss(logits, batch["y_l"], batch["y"], self.hparams.aux_weight)
            n = len(batch["q"])
        self.log("train/loss", loss, prog_bar=True, batch_size=n, sync_dist=True)  # the mean over ranks
        return loss

    def _objectness_loss(self, image_tokens: torch.Tensor, batch: dict) -> torch.Tensor:
        targets, has = self.image_targets
        idx = batch["image"].cpu()
        logits = self.objectness(image_tokens[:, 1:]).squeeze(-1)
        per = torch.nn.functional.binary_cross_entropy_with_logits(
            logits, targets[idx].to(logits), reduction="none").mean(-1)
        w = has[idx].to(logits)
        loss = (per * w).sum() / w.sum().clamp_min(1.0)
        self.log("train/objectness_loss", loss, batch_size=len(idx), sync_dist=True)
        return loss

    def _eval_step(self, batch: dict) -> None:
        if "valid" in batch:  # whole contexts (see LacoDataModule._eval_loader): keep the real states
            _, grouped = self._grouped_forward(batch)
            valid = batch["valid"]
            logits = LacoLogits(y_l=grouped.y_l[valid], y=grouped.y[valid])
            y_l, y, n = batch["y_l"][valid], batch["y"][valid], batch["n_conditioned"][valid]
        else:
            logits = self(batch)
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
        if self.is_rgbd:  # the data-derived part of the network's config (not a hyper-parameter)
            checkpoint["lapp_anchor_phrases"] = list(self.model.config.network.anchor_phrases)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        phrases = checkpoint.get("lapp_anchor_phrases")
        if phrases and self.is_rgbd:
            self.model.set_anchor_phrases(tuple(phrases))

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
