"""The prompt grammar (``lapp_data.language``): the paper's phrase lists parse as they always have,
sentences as people write them name the same objects, and what neither form reads is one clear error."""

from __future__ import annotations

import pytest

from lapp_data.cli import UserInputError
from lapp_data.language import PromptError, allowed_objects, canonical_prompt, parse_prompt, prompt_phrases
from tests.support.shards import VOCAB

SENTENCES = [
    # (prompt, (category, colour) per item, the paper's form a model is conditioned on)
    ("pringles, cheezit", [("pringles", None), ("cheez-it", None)], "pringles, cheezit"),
    ("mustard", [("mustard", None)], "mustard"),
    ("", [], ""),
    ("red mug, teddy bear", [("mug", "red"), ("teddy bear", None)], "red mug, teddy bear"),
    ("you may push the mustard bottle", [("mustard", None)], "mustard bottle"),
    ("the pringles and the cheez-it", [("pringles", None), ("cheez-it", None)], "pringles, cheez-it"),
    ("You may touch the red mug and the teddy bear.", [("mug", "red"), ("teddy bear", None)], "red mug, teddy bear"),
    ("push the spam can", [("spam", None)], "spam can"),
    ("it's ok to knock over the white bottle!", [("bottle", "white")], "white bottle"),
    ("feel free to bump into the mugs", [("mug", None)], "mug"),
    ("the buses, and the cans too", [("bus", None), ("can", None)], "bus, can"),
    ("you can only touch a laptop, the duck & the train", [("laptop", None), ("duck", None), ("train", None)],
     "laptop, duck, train"),
    ("the piece of furniture with four legs and a back and a mug",  # a description holding "and" and "a"
     [("chair", None), ("mug", None)], "piece of furniture with four legs and a back, mug"),
    ("please touch the yellow bottle of mustard sauce", [("mustard", None)], "yellow bottle of mustard sauce"),
    ("you may touch nothing", [], ""),
    ("nothing", [], ""),
]


@pytest.mark.parametrize("prompt, expected, canonical", SENTENCES)
def test_a_table_of_prompts_names_its_objects(prompt, expected, canonical):
    items = parse_prompt(prompt, VOCAB)
    assert [(i.category, i.colour) for i in items] == expected
    assert canonical_prompt(items) == canonical
    assert parse_prompt(canonical, VOCAB) == parse_prompt(canonical_prompt(items), VOCAB)


def test_a_sentence_allows_the_objects_its_phrase_list_allows():
    categories, colours = ["mustard", "pringles", "cheez-it", "mug"], ["yellow", "red", "red", "blue"]
    paper = allowed_objects(parse_prompt("pringles, cheezit", VOCAB), categories, colours)
    assert paper == (1, 2)
    assert allowed_objects(parse_prompt("the pringles and the cheez-it", VOCAB), categories, colours) == paper
    assert allowed_objects(parse_prompt("you may push the mustard bottle", VOCAB), categories, colours) == (0,)
    assert allowed_objects(parse_prompt("you may touch the red mug", VOCAB), categories, colours) == ()


def test_every_phrase_list_parses_as_before_one_item_per_comma_phrase():
    """The paper's form is read by its one rule: each comma phrase whole, its ``phrase`` the text itself."""
    for phrase in list(VOCAB.phrases)[:40]:
        for prompt in (phrase, f"red {phrase}", f"{phrase}, mug", f"  {phrase.upper()} ,blue mug "):
            items = parse_prompt(prompt, VOCAB)
            assert tuple(i.phrase for i in items) == prompt_phrases(prompt)
            assert canonical_prompt(items) == ", ".join(prompt_phrases(prompt))


@pytest.mark.parametrize("prompt, says", [
    ("mug, unicorn", "unknown object phrase 'unicorn'"),
    ("you may push the unicorn", "unknown object phrase 'unicorn'"),
    ("the mug but not the can", "expected ',' or 'and' before 'but not the can'"),
    ("you may touch", "no object named"),
    ("the mug and", "an object list cannot end with a separator"),
])
def test_what_the_grammar_cannot_read_is_one_clear_error(prompt, says):
    with pytest.raises(PromptError) as info:
        parse_prompt(prompt, VOCAB)
    message = str(info.value)
    assert isinstance(info.value, UserInputError) and "\n" not in message
    assert message.startswith(f"prompt {prompt!r}: {says}") and '"you may push the mustard bottle"' in message
