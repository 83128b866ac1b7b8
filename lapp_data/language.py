"""Language labels: prompt -> allowed objects -> ``y`` and ``y_l``.

A prompt names object categories, each optionally with a colour: ``"red mug, teddy bear"``.
The allowed set is every scene object whose category is named (by its name, a synonym or a
description) and, when a colour is given, whose colour is that colour. So "mug" allows
both mugs of a scene and "white mug" allows nothing if the only mug is red.

``y`` = the state collides with anything (an object or the table); ``y_l`` = it collides
with something the prompt does not allow (the table is never allowed).

The vocabulary (which phrases name which category) belongs to the object catalog, which
lives in the simulator package; this module takes it as data so the data contract does not
depend on the simulator.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.colours import COLOUR_NAMES


class PromptError(UserInputError, ValueError):
    """A prompt uses a phrase or colour the vocabulary does not know."""


def normalise_phrase(text: str) -> str:
    return re.sub(r"\s+", " ", text.strip().lower())


@dataclass(frozen=True)
class CategoryTerms:
    """How language may refer to one category."""

    name: str
    synonyms: tuple[str, ...] = ()
    descriptions: tuple[str, ...] = ()
    category_split: str = ""
    """The catalog split the category belongs to (``train``, ``held_out``, ...): a training
    prompt's distractor names come from its scene's own split, so no held-out name is ever
    seen in training."""


@dataclass(frozen=True)
class Vocabulary:
    """Every category's terms, and the phrase -> category index they induce."""

    terms: Mapping[str, CategoryTerms]

    def __post_init__(self) -> None:
        phrases: dict[str, str] = {}
        for category, terms in self.terms.items():
            for phrase in (category, *terms.synonyms, *terms.descriptions):
                key = normalise_phrase(phrase)
                if phrases.get(key, category) != category:
                    raise ValueError(f"vocabulary: phrase {key!r} names both {phrases[key]!r} and {category!r}")
                phrases[key] = category
        object.__setattr__(self, "phrases", phrases)

    @staticmethod
    def build(entries: Iterable[CategoryTerms]) -> "Vocabulary":
        return Vocabulary({t.name: t for t in entries})

    def category_of(self, phrase: str) -> str | None:
        return self.phrases.get(normalise_phrase(phrase))  # type: ignore[attr-defined]


@dataclass(frozen=True)
class PromptItem:
    category: str
    colour: str | None
    phrase: str


def prompt_phrases(prompt: str) -> tuple[str, ...]:
    """A prompt's phrases: the comma-separated parts, normalised (none for ``""``).

    Only commas separate phrases: descriptions may contain "and" ("four legs and a back").
    The labels (``parse_prompt``) and a phrase-level text encoder split a prompt by this one rule.
    """
    return tuple(part for part in (raw.strip() for raw in normalise_phrase(prompt).split(",")) if part)


def parse_prompt(prompt: str, vocabulary: Vocabulary) -> tuple[PromptItem, ...]:
    """Split a prompt into (colour?, category) items, one per phrase (``prompt_phrases``)."""
    items = []
    for part in prompt_phrases(prompt):
        category = vocabulary.category_of(part)
        colour = None
        if category is None:
            first, _, rest = part.partition(" ")
            if first in COLOUR_NAMES and rest:
                category, colour = vocabulary.category_of(rest), first
        if category is None:
            raise PromptError(f"prompt {prompt!r}: unknown object phrase {part!r}")
        items.append(PromptItem(category=category, colour=colour, phrase=part))
    return tuple(items)


def allowed_objects(items: Sequence[PromptItem], categories: Sequence[str], colours: Sequence[str]) -> tuple[int, ...]:
    """Indices (scene order) of the objects the prompt allows."""
    allowed = set()
    for item in items:
        for index, (category, colour) in enumerate(zip(categories, colours)):
            if category == item.category and (item.colour is None or item.colour == colour):
                allowed.add(index)
    return tuple(sorted(allowed))


def collision_labels(object_collision: np.ndarray, table_collision: np.ndarray,
                     allowed: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(y, y_l)`` for states (S x N object flags, S table flags) under one allowed set."""
    object_collision = np.asarray(object_collision, dtype=bool)
    table_collision = np.asarray(table_collision, dtype=bool)
    forbidden = np.ones(object_collision.shape[-1], dtype=bool)
    forbidden[list(allowed)] = False
    y = object_collision.any(axis=-1) | table_collision
    y_l = (object_collision & forbidden).any(axis=-1) | table_collision
    return y, y_l
