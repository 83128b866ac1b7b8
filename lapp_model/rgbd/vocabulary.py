"""The names a training run teaches: its scenes' categories and the phrases made of them.

Only the splits a run trains on count, so a held-out class's name is never taught (nor used
as an anchor or an alignment target). The RGB-D model's training objective
(:mod:`lapp_model.rgbd.objective`) and the grounding benchmarks read these lists.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import torch

from lapp_data.colours import COLOUR_NAMES


MAX_CATEGORIES = 64
"""Width of the category head: the vocabulary's categories, by their sorted position (24 today)."""


MAX_OBJECT_SLOTS = 16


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


def anchor_union(inherited: Sequence[str], vocabulary: Sequence[str]) -> tuple[str, ...]:
    """A fine-tuned model's anchor phrases: the export's (in their order), then the fine-tuning
    data's phrases it lacked. The model keeps every name it was trained to ground and gains the
    new data's (a twin rig's YCB objects); without an export this is ``vocabulary`` itself."""
    known = set(inherited)
    return (*inherited, *(phrase for phrase in vocabulary if phrase not in known))


def anchor_names(anchors: Sequence[str]) -> tuple[str, ...]:
    """Each anchor phrase's category name: ``"red mug"`` -> ``"mug"`` when ``"mug"`` is an anchor too (a
    colour and a name, as :func:`training_vocabulary` writes them), else the phrase itself."""
    known = set(anchors)
    out = []
    for phrase in anchors:
        first, _, rest = phrase.partition(" ")
        out.append(rest if first in COLOUR_NAMES and rest in known else phrase)
    return tuple(out)
