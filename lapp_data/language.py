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

The prompt grammar (``parse_prompt``). The paper's form, the one every dataset prompt is written
in, is a comma-separated list of phrases, each a vocabulary phrase (a name, a synonym or a
description) or a colour and one: ``"pringles, cheezit"``, ``"red mug, teddy bear"``, ``""``.
A prompt of that form parses by that rule alone, as it always has. Any other prompt is read as a
sentence, as people write them (``"you may push the mustard bottle"``, ``"the pringles and the
cheez-it"``), by this grammar over its lower-cased words (a trailing ``.`` or ``!`` dropped)::

    sentence := [lead] [only] [verb] list [trail] | [lead] [only] [verb] ("nothing" | "none")
    lead     := "you may" | "you can" | "you are allowed to" | "it is ok to" | "feel free to" | "please" | ...
    verb     := "touch" | "push" | "move" | "nudge" | "hit" | "contact" | "bump into" | "knock over" | ...
    list     := item (sep+ item)*          sep := "," | "and" | "&" | "plus"
    item     := [article] [colour] phrase  article := "the" | "a" | "an" | "both" | "any" | "all"
    trail    := "too" | "as well" | "if needed" | "if you need to" | "if necessary"

``LEADS``, ``VERBS``, ``ARTICLES``, ``SEPARATORS`` and ``TRAILS`` hold every alternative. A phrase is
matched longest first (so a description that holds "and" or "a" stays whole), and a plural (a
phrase with ``s`` or ``es`` added) names the phrase. What matches neither form is one
``PromptError`` naming the first words no object phrase starts with.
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
    """A prompt's (colour?, category) items: the paper's form first, one item per phrase
    (``prompt_phrases``), else a sentence by the module docstring's grammar."""
    try:
        return _parse_phrase_list(prompt, vocabulary)
    except PromptError as exc:
        items = _parse_sentence(prompt, vocabulary)
        if items is None:
            raise PromptError(f"prompt {prompt!r}: {_sentence_failure(prompt, vocabulary)}; {PROMPT_FORMS}") \
                from exc
        return items


def canonical_prompt(items: Sequence[PromptItem]) -> str:
    """The prompt in the paper's form (``"red mug, teddy bear"``): what a model is conditioned on. A prompt
    already of that form comes back as its phrases joined by ``", "``."""
    return ", ".join(item.phrase for item in items)


def _parse_phrase_list(prompt: str, vocabulary: Vocabulary) -> tuple[PromptItem, ...]:
    """The paper's form: every comma-separated phrase a vocabulary phrase, or a colour and one."""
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


PROMPT_FORMS = ('a prompt names the objects that may be touched: "mug", "red mug, teddy bear", '
                '"the pringles and the cheez-it", "you may push the mustard bottle", "nothing"')
"""What every refused prompt's error ends with."""
LEADS = ("you may", "you can", "you are allowed to", "you're allowed to", "you are free to", "it is ok to",
         "it's ok to", "it is okay to", "it's okay to", "it is fine to", "it's fine to", "feel free to",
         "go ahead and", "please", "allowed:", "allowed")
VERBS = ("touch", "push", "move", "nudge", "hit", "contact", "bump", "bump into", "knock", "knock over", "shove",
         "brush", "brush against", "go through", "pass through", "collide with", "run into", "lean on", "disturb")
ONLY = ("only", "just")
ARTICLES = ("the", "a", "an", "both", "any", "all", "all the", "both the", "this", "that", "these", "those")
SEPARATORS = (",", "and", "&", "plus")
TRAILS = ("too", "as well", "also", "if needed", "if you need to", "if you have to", "if necessary")
NOTHING = ("nothing", "none", "no objects", "no object")
_MAX_PHRASE_WORDS = 12


def _words(prompt: str) -> list[str]:
    text = normalise_phrase(prompt).rstrip(".!")
    return text.replace(",", " , ").split()


def _strip_prefix(words: list[str], options: Sequence[str]) -> list[str]:
    """``words`` without the longest of ``options`` (word sequences) it starts with."""
    for option in sorted(options, key=lambda o: -len(o.split())):
        n = len(option.split())
        if words[:n] == option.split():
            return words[n:]
    return words


def _strip_suffix(words: list[str], options: Sequence[str]) -> list[str]:
    for option in sorted(options, key=lambda o: -len(o.split())):
        n = len(option.split())
        if len(words) > n and words[-n:] == option.split():
            return words[:-n]
    return words


def _list_words(prompt: str) -> list[str]:
    """The words of a sentence's object list: lead, "only", verb and trail taken off."""
    words = _strip_prefix(_words(prompt), LEADS)
    words = _strip_prefix(words, ONLY)
    words = _strip_prefix(words, VERBS)
    return _strip_suffix(words, TRAILS)


def _phrase_category(words: Sequence[str], vocabulary: Vocabulary) -> tuple[str, str] | None:
    """(category, the vocabulary phrase) that ``words`` name, a plural naming its singular."""
    phrase = " ".join(words)
    singulars = (phrase[:-1] if phrase.endswith("s") else "", phrase[:-2] if phrase.endswith("es") else "")
    for candidate in (phrase, *singulars):
        category = vocabulary.category_of(candidate) if candidate else None
        if category is not None:
            return category, candidate
    return None


def _item_at(words: Sequence[str], i: int, vocabulary: Vocabulary) -> list[tuple[PromptItem, int]]:
    """Every item starting at word ``i`` (article, colour, phrase) and the index after it, longest first."""
    starts = [i] + [i + len(a.split()) for a in ARTICLES if list(words[i:i + len(a.split())]) == a.split()]
    found = []
    for j in dict.fromkeys(starts):
        for k in range(min(len(words), j + _MAX_PHRASE_WORDS), j, -1):
            named = _phrase_category(words[j:k], vocabulary)
            if named is not None:
                found.append((PromptItem(named[0], None, named[1]), k))
            elif words[j] in COLOUR_NAMES and k > j + 1:
                named = _phrase_category(words[j + 1:k], vocabulary)
                if named is not None:
                    found.append((PromptItem(named[0], words[j], f"{words[j]} {named[1]}"), k))
    return sorted(found, key=lambda f: -f[1])


def _parse_list(words: Sequence[str], i: int, vocabulary: Vocabulary,
                memo: dict[int, tuple[PromptItem, ...] | None]) -> tuple[PromptItem, ...] | None:
    """The items of ``words[i:]`` (items between separators), or None when they do not parse."""
    if i in memo:
        return memo[i]
    memo[i] = None
    for item, k in _item_at(words, i, vocabulary):
        if k == len(words):
            memo[i] = (item,)
            break
        if words[k] not in SEPARATORS:
            continue
        nxt = k
        while nxt < len(words) and words[nxt] in SEPARATORS:
            nxt += 1
        rest = _parse_list(words, nxt, vocabulary, memo) if nxt < len(words) else None
        if rest is not None:
            memo[i] = (item, *rest)
            break
    return memo[i]


def _parse_sentence(prompt: str, vocabulary: Vocabulary) -> tuple[PromptItem, ...] | None:
    words = _list_words(prompt)
    if " ".join(words) in NOTHING:
        return ()
    if not words:
        return None
    return _parse_list(words, 0, vocabulary, {})


def _sentence_failure(prompt: str, vocabulary: Vocabulary) -> str:
    """Why a sentence does not parse: the first words no object phrase starts with, or two objects
    with no separator between them."""
    words = _list_words(prompt)
    i, end = 0, len(words)
    while i < end:
        items = _item_at(words, i, vocabulary)
        if not items:
            i = len(words) - len(_strip_prefix(list(words[i:]), ARTICLES))
            stop = next((k for k in range(i, end) if words[k] in SEPARATORS), end)
            return f"unknown object phrase {' '.join(words[i:stop])!r}"
        i = items[0][1]
        if i < end and words[i] not in SEPARATORS:
            return f"expected ',' or 'and' before {' '.join(words[i:])!r}"
        while i < end and words[i] in SEPARATORS:
            i += 1
    return "no object named" if not words else "an object list cannot end with a separator"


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
