"""How the RGB-D LACO is trained: its logits for a batch of contexts and its training-only losses.

Beside the shared collision loss (``lapp_model.core.losses``) the RGB-D model learns from the
simulator's masks: ``point_weight`` times a grounding loss (is each point an obstacle, and is it
on an object the prompt allows) and, within it, ``category_weight`` times a per-point category
loss, so the point features learn shape and colour before grounding has to match them with
words. With ``phrase_similarity`` grounding the category loss is a contrastive alignment of each
object point's sentence-space vector with its category name's embedding, against the names of
every category the training scenes hold (never a held-out one); otherwise a linear head of this
objective (not of the exported network). ``colour_weight`` > 0 also contrasts each object
point's own colour with its name ("red chair") against the name's other colours: aligned with
the bare name only, a red chair's point sits as near "blue chair" as "red chair" (MiniLM puts
the two 0.76 apart, the name 0.77-0.81 from each), so a colour no object has still matches it.
Training batches are augmented (``augmentation``: :mod:`lapp_model.rgbd.augmentation`).
"""

from __future__ import annotations

import json

import torch
import torch.nn.functional as F

from lapp_model.core.objective import ObjectiveStep, prompt_tokens
from lapp_model.rgbd.augmentation import PointAugmentation
from lapp_model.rgbd.model import RgbdLacoModel
from lapp_model.rgbd.network import PointLogits
from lapp_model.rgbd.vocabulary import (
    MAX_CATEGORIES,
    MAX_OBJECT_SLOTS,
    anchor_union,
    image_object_categories,
    training_categories,
    training_vocabulary,
    vocabulary_phrases,
)

ALIGNMENT_SCALE = 1.0 / 0.07
"""Inverse temperature of the point-to-name alignment (CLIP's initial one)."""


def point_loss(logits: PointLogits, valid: torch.Tensor, is_object: torch.Tensor, allowed: torch.Tensor,
               use_language: bool) -> torch.Tensor:
    """BCE of the grounding logits against the mask-derived targets, over valid points."""
    weight = valid.to(logits.obstacle.dtype)
    n = weight.sum().clamp(min=1.0)
    loss = (F.binary_cross_entropy_with_logits(logits.obstacle, is_object.to(weight.dtype), reduction="none")
            * weight).sum() / n
    if use_language:
        on_object = weight * is_object.to(weight.dtype)
        loss = loss + (F.binary_cross_entropy_with_logits(logits.allowed, allowed.to(weight.dtype),
                                                          reduction="none") * on_object).sum() / \
            on_object.sum().clamp(min=1.0)
    return loss


class RgbdObjective(torch.nn.Module):
    """The RGB-D model's batch -> logits, its grounding and category losses, and its anchor phrases
    (data-derived: set from the training vocabulary, carried in checkpoints)."""

    kind = "rgbd"

    def __init__(self, model: RgbdLacoModel, point_weight: float = 1.0, category_weight: float = 0.0,
                 colour_weight: float = 0.0, augmentation: PointAugmentation = PointAugmentation(),
                 inherited_anchor_phrases: tuple[str, ...] = ()):
        super().__init__()
        if colour_weight < 0:
            raise ValueError(f"LacoTrainingModule.colour_weight must be >= 0; got {colour_weight}")
        if colour_weight > 0 and not (category_weight > 0 and model.network.by_similarity):
            raise ValueError("LacoTrainingModule.colour_weight > 0 needs category_weight > 0 and phrase_similarity "
                             "grounding")
        self.point_weight, self.category_weight, self.colour_weight = point_weight, category_weight, colour_weight
        self.augmentation = augmentation
        self.inherited_anchor_phrases = inherited_anchor_phrases
        self.category_head = None
        if category_weight > 0 and not model.network.by_similarity:
            self.category_head = torch.nn.Linear(model.network.cfg.d_point, MAX_CATEGORIES)
        self.index = self.bank = self.points = None
        self.image_categories = None
        self.category_names = None
        self.object_phrases = None

    @classmethod
    def from_hparams(cls, model: RgbdLacoModel, hparams, inherited_anchor_phrases=()) -> "RgbdObjective":
        """The objective a training config asks for; the RGB model's objectness weight is refused."""
        if hparams.get("image_objectness_weight", 0.0) > 0:
            raise ValueError("LacoTrainingModule.image_objectness_weight > 0 needs an RGB model (a ViT image "
                             "tower); rgbd_network is set")
        augmentation = hparams.get("augmentation", PointAugmentation())
        if not isinstance(augmentation, PointAugmentation):  # a checkpoint's hyper-parameters give a dict
            augmentation = PointAugmentation(**augmentation)
        return cls(model, hparams.get("point_weight", 1.0), hparams.get("category_weight", 0.0),
                   hparams.get("colour_weight", 0.0), augmentation, tuple(inherited_anchor_phrases))

    # -- data ------------------------------------------------------------------------------
    def attach(self, model: RgbdLacoModel, index, bank, points=None, train_splits=("train",)) -> None:
        """The prompts, (frozen text encoder) the cached prompt tokens, every image's points and the
        splits it trains on, whose categories are the only names taught and the anchors added."""
        self.index, self.bank, self.points = index, bank, points
        if self.category_weight > 0:
            self.image_categories = image_object_categories(index)
            if self.colour_weight > 0:
                self._attach_phrase_targets(model, index, train_splits)
            elif self.category_head is None:
                self.category_names = self._category_name_embeddings(model, index, train_splits)
        if model.network.by_similarity:
            model.set_anchor_phrases(anchor_union(self.inherited_anchor_phrases,
                                                  training_vocabulary(index, train_splits)))

    def _category_name_embeddings(self, model, index, train_splits) -> torch.Tensor:
        """(MAX_CATEGORIES, D) the sorted vocabulary's names as phrase embeddings; zero rows for the
        categories no training scene holds (they are never a candidate)."""
        vocabulary = sorted(index.manifest.vocabulary)
        names = training_categories(index, train_splits)
        vectors = self._phrase_vectors(model, names)
        table = torch.zeros(MAX_CATEGORIES, vectors.shape[-1])
        table[[vocabulary.index(name) for name in names]] = vectors
        return table

    @staticmethod
    def _phrase_vectors(model, phrases) -> torch.Tensor:
        """(P, D) the alignment's targets for ``phrases``: a phrase-similarity model's point-space
        embeddings (bare, whatever the encoder's phrase_template), else the text encoder's first token."""
        if model.network.by_similarity:
            return model.point_space_embeddings(phrases).float().cpu()
        tokens, _ = model.text_encoder(list(phrases))
        return tokens[:, 0].float().cpu()

    def _attach_phrase_targets(self, model, index, train_splits) -> None:
        """``colour_weight``'s candidates and targets: ``phrase_embeddings`` (P, D), the training
        vocabulary's; each row's category (``phrase_category``) and whether it is a bare name
        (``phrase_is_name``); ``object_phrases`` (images, MAX_OBJECT_SLOTS, 2), each object's name and
        colour-with-name as rows (-1: none, a held-out category or a colour outside the palette)."""
        pairs = vocabulary_phrases(index, train_splits)
        row = {phrase: i for i, (phrase, _) in enumerate(pairs)}
        names = sorted({name for _, name in pairs})
        self.phrase_category = torch.tensor([names.index(name) for _, name in pairs])
        self.phrase_is_name = torch.tensor([phrase == name for phrase, name in pairs])
        self.phrase_embeddings = self._phrase_vectors(model, [phrase for phrase, _ in pairs])
        table = torch.full((len(index.image_scene), MAX_OBJECT_SLOTS, 2), -1, dtype=torch.long)
        for i, scene in enumerate(index.image_scene):
            for slot, o in enumerate(json.loads(index.scene_json[scene])["objects"][:MAX_OBJECT_SLOTS]):
                name = row.get(o["category"], -1)
                table[i, slot, 0] = name
                table[i, slot, 1] = row.get(f"{o.get('colour')} {o['category']}", -1) if name >= 0 else -1
        self.object_phrases = table

    # -- a batch ---------------------------------------------------------------------------
    def step(self, model: RgbdLacoModel, batch: dict, train: bool) -> ObjectiveStep:
        """``(G, K)`` logits of a batch of contexts; in training, plus the weighted grounding loss of
        its points (each distinct image encoded once: its points do not depend on the prompt) and,
        with ``augmentation``, its frames and states transformed."""
        net, bank = model.network, self.points
        image = batch["image"].cpu()
        unique, inverse = torch.unique(image, return_inverse=True)
        dev = batch["q"].device  # the bank stays in host memory; a batch's rows go to the device
        frame_valid = bank.valid[unique].to(dev)
        frame_xyz, frame_rgb, q = bank.xyz[unique].to(dev), bank.rgb[unique].to(dev), batch["q"].float()
        if train and self.augmentation.active:
            drawn = self.augmentation.draw(len(unique), dev)
            frame_xyz, frame_rgb = drawn.points(frame_xyz, frame_rgb)
            q = drawn.states(q, inverse.to(dev))
        frame_features = net.object_features(net.encode_points(frame_xyz, frame_rgb, frame_valid,
                                                               bank.table_height[unique].to(dev)), frame_valid)
        features = frame_features[inverse.to(dev)]
        xyz, valid, height = frame_xyz[inverse.to(dev)], bank.valid[image].to(dev), bank.table_height[image].to(dev)
        text_tokens, text_mask = (prompt_tokens(model, self.bank, self.index.prompts, batch["prompt"], dev)
                                  if net.cfg.use_language else (None, None))
        if net.refines_without_prompt:  # the refined points do not depend on the prompt: once per image
            refined = net.refine(frame_features, frame_valid)
            point_logits = net.ground_refined(refined[inverse.to(dev)], text_tokens, text_mask)
            if net.by_similarity:  # the category loss aligns the points that phrases are matched with
                frame_features = refined
        else:
            point_logits = net.ground(features, valid, text_tokens, text_mask)
        logits = net.state_logits(net.context(xyz, valid, height, point_logits), q)
        if not train:
            return ObjectiveStep(logits)
        labelled, is_object, allowed = (t.to(dev) for t in bank.targets(image, batch["allowed"].cpu()))
        grounding = point_loss(point_logits, valid & labelled, is_object, allowed, net.cfg.use_language)
        if self.image_categories is not None:
            grounding = grounding + self.category_weight * self._category_loss(model, frame_features, unique)
        return ObjectiveStep(logits, self.point_weight * grounding, {"grounding_loss": grounding})

    def _phrase_alignment_loss(self, model, features: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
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
        z = model.network.point_text_embedding(features)[on_object.to(features.device)]
        dev = z.device
        phrases = self.phrase_embeddings.to(dev, z.dtype)
        logits = ALIGNMENT_SCALE * z @ phrases.T  # (M, P)
        pair = targets[on_object].to(dev)
        is_name, category = self.phrase_is_name.to(dev), self.phrase_category.to(dev)
        name_loss = F.cross_entropy(logits.masked_fill(~is_name, float("-inf")), pair[:, 0])
        coloured = pair[:, 1] >= 0
        if not bool(coloured.any()):
            return name_loss
        own = (category[None, :] == category[pair[coloured, 0]][:, None]) & ~is_name[None, :]
        colour_loss = F.cross_entropy(logits[coloured].masked_fill(~own, float("-inf")), pair[coloured, 1])
        return name_loss + self.colour_weight * colour_loss

    def _category_loss(self, model, features: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of each object point's category; ``features`` are images ``rows``'s points'
        (with ``phrase_similarity``: refined, see :meth:`step`)."""
        if self.object_phrases is not None:
            return self._phrase_alignment_loss(model, features, rows)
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
            z = model.network.point_text_embedding(features)
            logits = (ALIGNMENT_SCALE * z @ names.T).masked_fill((names == 0).all(dim=1), float("-inf"))
        return F.cross_entropy(logits[on_object.to(logits.device)], categories[on_object].to(logits.device))

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint_extras(self, model: RgbdLacoModel) -> dict:
        """The data-derived part of the network's config (not a hyper-parameter): its anchor phrases."""
        return {"lapp_anchor_phrases": list(model.config.network.anchor_phrases)}

    def restore(self, model: RgbdLacoModel, checkpoint: dict) -> None:
        phrases = checkpoint.get("lapp_anchor_phrases")
        if phrases:
            model.set_anchor_phrases(tuple(phrases))
