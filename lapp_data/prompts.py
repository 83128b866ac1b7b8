"""Which prompts a scene gets: training subsets, and the paper's evaluation variants.

Training prompts are subsets of the scene's categories of every size ``0 .. K-1`` (``K``
distinct categories; naming all of them would leave only the table to avoid), about ten
per scene as in the paper, spread evenly over sizes so the model sees every level of
conditioning. Training scenes also get ``augmented`` prompts, which teach the model to read
what a name is said *with*, so that naming something does not by itself allow the nearest
object: a colour before a name (the object's own colour, or one no such object in the scene
has, which allows none of them) and a distractor, the name of a category of the scene's own
catalog split that the scene does not hold (it allows nothing). Augmented prompts use names
only, never a synonym or a description: Table 2's language variants stay unseen in training.
Evaluation adds the paper's language-generalisation kinds (appendix table):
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
AUGMENTED_KIND = "augmented"


@dataclass(frozen=True)
class PromptConfig:
    prompts_per_scene: int = 10
    """Training prompts per scene (fewer when the scene has fewer distinct subsets)."""
    eval_prompts_per_kind: int = 2
    """Per evaluation kind, per test scene."""
    augmented_per_scene: int = 6
    """``augmented`` prompts per training scene (module docstring); 0 = none."""
    colour_rate: float = 0.6
    """Chance that an augmented prompt's name is said with a colour."""
    false_colour_rate: float = 0.4
    """Chance that such a colour is one no object of that category in the scene has."""
    distractor_rate: float = 0.6
    """Chance that an augmented prompt also names a category the scene does not hold."""

    def __post_init__(self) -> None:
        for name in ("colour_rate", "false_colour_rate", "distractor_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"PromptConfig.{name}: {value} is not a probability in [0, 1]")
        for name in ("prompts_per_scene", "eval_prompts_per_kind", "augmented_per_scene"):
            if getattr(self, name) < 0:
                raise ValueError(f"PromptConfig.{name}: {getattr(self, name)} must be >= 0")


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


def augmented_prompts(categories: Sequence[str], colours: Sequence[str], vocab: Vocabulary,
                      rng: np.random.Generator, config: PromptConfig = PromptConfig()) -> list[Prompt]:
    """The ``augmented`` prompts of a training scene (module docstring)."""
    distinct = _distinct(categories)
    splits = {vocab.terms[c].category_split for c in distinct}
    absent = sorted(name for name, terms in vocab.terms.items()
                    if terms.category_split in splits and name not in distinct)
    prompts = []
    for _ in range(config.augmented_per_scene):
        size = int(rng.integers(0, len(distinct)))
        phrases = [distinct[i] for i in rng.choice(len(distinct), size=size, replace=False)]
        if phrases and rng.random() < config.colour_rate:
            k = int(rng.integers(len(phrases)))
            phrases[k] = _coloured(phrases[k], categories, colours, rng.random() < config.false_colour_rate, rng)
        if absent and (rng.random() < config.distractor_rate or not phrases):
            phrases.insert(int(rng.integers(len(phrases) + 1)), str(rng.choice(absent)))
        if phrases:
            prompts.append(_label(", ".join(phrases), AUGMENTED_KIND, vocab, categories, colours))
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
    return _coloured(category, categories, colours, kind == "colour_false", rng)


def _coloured(category: str, categories: Sequence[str], colours: Sequence[str], false_colour: bool,
              rng: np.random.Generator) -> str:
    """The name with the colour of one of its objects, or (``false_colour``) with a colour none of them has."""
    present = sorted({c for cat, c in zip(categories, colours) if cat == category})
    if not false_colour:
        return f"{rng.choice(present)} {category}"
    absent = [c for c in COLOUR_NAMES if c not in present]
    return f"{rng.choice(absent)} {category}"
