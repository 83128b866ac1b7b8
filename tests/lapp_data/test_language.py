"""Prompts and their labels (``lapp_data.language``, ``lapp_data.prompts``): parsing, the allowed
objects a prompt names, and the training, evaluation and augmented prompts of a scene."""

from __future__ import annotations

import numpy as np
import pytest

from lapp_data.language import allowed_objects, collision_labels, parse_prompt
from lapp_data.prompts import PromptConfig, evaluation_prompts, training_prompts
from tests.support.shards import VOCAB


def test_language_rules_two_mugs_and_wrong_colour():
    categories, colours = ["mug", "mug", "teddy bear"], ["red", "blue", "pink"]
    assert allowed_objects(parse_prompt("mug", VOCAB), categories, colours) == (0, 1)
    assert allowed_objects(parse_prompt("white mug", VOCAB), categories, colours) == ()
    assert allowed_objects(parse_prompt("blue mug, teddy bear", VOCAB), categories, colours) == (1, 2)
    synonym = VOCAB.terms["teddy bear"].synonyms[0]
    assert allowed_objects(parse_prompt(synonym, VOCAB), categories, colours) == (2,)
    flags = np.array([[True, False, False], [False, False, False], [False, False, True]])
    table = np.array([False, True, False])
    y, y_l = collision_labels(flags, table, allowed=(0, 1))
    assert y.tolist() == [True, True, True] and y_l.tolist() == [False, True, True]


def test_every_vocabulary_phrase_parses_to_its_category():
    for phrase, category in VOCAB.phrases.items():
        assert "," not in phrase, phrase
        (item,) = parse_prompt(phrase, VOCAB)
        assert item.category == category
        (coloured,) = parse_prompt(f"red {phrase}", VOCAB)
        assert coloured.category == category and coloured.colour == "red"


def test_unknown_prompt_phrase_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object phrase 'unicorn'"):
        parse_prompt("mug, unicorn", VOCAB)


def test_training_prompts_cover_sizes_and_eval_kinds_label_correctly():
    rng = np.random.default_rng(0)
    categories, colours = ["airplane", "chair", "pot", "boat", "boat"], ["red", "blue", "gray", "pink", "white"]
    prompts = training_prompts(categories, colours, VOCAB, rng, PromptConfig(prompts_per_scene=10))
    assert len(prompts) == 10 and len({p.text for p in prompts}) == 10
    assert {len(parse_prompt(p.text, VOCAB)) for p in prompts} == {0, 1, 2, 3}  # 4 distinct categories
    for p in prompts:  # naming "boat" allows both boats
        assert p.n_conditioned == len(parse_prompt(p.text, VOCAB)) + ("boat" in p.text.split(", "))
    evals = evaluation_prompts(categories, colours, VOCAB, rng, PromptConfig(eval_prompts_per_kind=5))
    for p in evals:
        if p.kind == "colour_false":
            assert p.allowed == ()
        else:
            assert p.allowed, p
    assert {p.kind for p in evals} == {"synonym", "description", "colour_true", "colour_false"}


def test_augmented_prompts_say_names_with_colours_and_distractors_of_the_scenes_split_only():
    """Augmented prompts (training scenes) name categories only by name; a false colour or a
    distractor allows nothing; a distractor is a category of the scene's own catalog split that
    the scene does not hold (never a held-out class); every label is what parse_prompt +
    allowed_objects say."""
    from lapp_data.prompts import AUGMENTED_KIND, augmented_prompts

    categories, colours = ["airplane", "chair", "pot", "chair"], ["red", "blue", "gray", "pink"]
    config = PromptConfig(augmented_per_scene=400, colour_rate=0.5, false_colour_rate=0.5, distractor_rate=0.5)
    prompts = augmented_prompts(categories, colours, VOCAB, np.random.default_rng(3), config)
    assert len(prompts) == 400 and {p.kind for p in prompts} == {AUGMENTED_KIND}
    held_out = {name for name, t in VOCAB.terms.items() if t.category_split != "train"}
    seen = {"distractor": 0, "true colour": 0, "false colour": 0, "nothing allowed": 0}
    for p in prompts:
        items = parse_prompt(p.text, VOCAB)
        assert p.allowed == allowed_objects(items, categories, colours)
        assert all(item.phrase in (item.category, f"{item.colour} {item.category}") for item in items), p
        assert not {item.category for item in items} & held_out, p
        for item in items:
            if item.category not in categories:
                seen["distractor"] += 1
            elif item.colour is not None:
                seen["true colour" if item.colour in {c for cat, c in zip(categories, colours)
                                                      if cat == item.category} else "false colour"] += 1
        seen["nothing allowed"] += not p.allowed
    assert min(seen.values()) > 20, seen


def test_tiny_scene_gets_every_distinct_subset_once():
    prompts = training_prompts(["mug", "can"], ["red", "blue"], VOCAB, np.random.default_rng(1))
    assert sorted(p.text for p in prompts) == ["", "can", "mug"]
