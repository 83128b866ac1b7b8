"""Which prompts a scene gets: training subsets, and the paper's evaluation variants.

Training prompts are subsets of the scene's categories of every size ``0 .. K-1`` (``K``
distinct categories; naming all of them would leave only the table to avoid), about ten
per scene as in the paper, spread evenly over sizes so the model sees every level of
conditioning. Evaluation adds the paper's language-generalisation kinds (appendix table):
a synonym or a description instead of the name, and the name with the object's true
colour or with a colour no such object in the scene has (which must allow nothing).

Every prompt is labelled through ``parse_prompt`` + ``allowed_objects``, the same code that
``validate`` uses, so generation and checking cannot disagree.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lapp_data.colours import COLOUR_NAMES
from lapp_data.language import Vocabulary, allowed_objects, parse_prompt

EVAL_KINDS = ("synonym", "description", "colour_true", "colour_false")


@dataclass(frozen=True)
class PromptConfig:
    prompts_per_scene: int = 10
    """Training prompts per scene (fewer when the scene has fewer distinct subsets)."""
    eval_prompts_per_kind: int = 2
    """Per evaluation kind, per test scene."""


@dataclass(frozen=True)
class Prompt:
    text: str
    kind: str
    allowed: tuple[int, ...]

    @property
    def n_conditioned(self) -> int:
        return len(self.allowed)


def _distinct(categories: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(categories))


def _label(text: str, kind: str, vocab: Vocabulary, categories: Sequence[str], colours: Sequence[str]) -> Prompt:
    return Prompt(text, kind, allowed_objects(parse_prompt(text, vocab), categories, colours))


def training_prompts(categories: Sequence[str], colours: Sequence[str], vocab: Vocabulary,
                     rng: np.random.Generator, config: PromptConfig = PromptConfig()) -> list[Prompt]:
    distinct = _distinct(categories)
    by_size = []
    for size in range(len(distinct)):
        subsets = list(itertools.combinations(distinct, size))
        by_size.append([subsets[i] for i in rng.permutation(len(subsets))])
    chosen: list[tuple[str, ...]] = []
    while len(chosen) < config.prompts_per_scene and any(by_size):
        for pool in by_size:  # round-robin over sizes: even coverage of n_conditioned
            if pool and len(chosen) < config.prompts_per_scene:
                chosen.append(pool.pop())
    prompts = []
    for subset in chosen:
        names = [subset[i] for i in rng.permutation(len(subset))]
        prompts.append(_label(", ".join(names), "default", vocab, categories, colours))
    return prompts


def evaluation_prompts(categories: Sequence[str], colours: Sequence[str], vocab: Vocabulary,
                       rng: np.random.Generator, config: PromptConfig = PromptConfig()) -> list[Prompt]:
    distinct = _distinct(categories)
    prompts = []
    for kind in EVAL_KINDS:
        for _ in range(config.eval_prompts_per_kind):
            size = int(rng.integers(1, max(len(distinct) - 1, 1) + 1))
            subset = [distinct[i] for i in rng.choice(len(distinct), size=size, replace=False)]
            phrases = [_phrase(kind, category, categories, colours, vocab, rng) for category in subset]
            prompts.append(_label(", ".join(phrases), kind, vocab, categories, colours))
    return prompts


def _phrase(kind: str, category: str, categories: Sequence[str], colours: Sequence[str], vocab: Vocabulary,
            rng: np.random.Generator) -> str:
    terms = vocab.terms[category]
    if kind == "synonym":
        return str(rng.choice(terms.synonyms)) if terms.synonyms else category
    if kind == "description":
        return str(rng.choice(terms.descriptions)) if terms.descriptions else category
    present = sorted({c for cat, c in zip(categories, colours) if cat == category})
    if kind == "colour_true":
        return f"{rng.choice(present)} {category}"
    absent = [c for c in COLOUR_NAMES if c not in present]
    return f"{rng.choice(absent)} {category}"
