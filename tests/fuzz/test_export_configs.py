"""Fuzzing an exported model's ``config.json`` through ``lapp_model.load`` (evaluation, planning, fine-tuning).

The export is a real tiny one (``tests.support.trained_models.random_rgb_laco``: scratch encoders, a
32-wide network); the examples rewrite its ``config.json`` and leave the weights as they are. Every
document is accepted or refused with ``ModelLoadError`` on one line naming the export and the field.
torch's allocations are not Python's (``tracemalloc`` does not see them), so each load also runs under
an address-space limit (``address_space_limit``): a config that makes torch allocate GBs fails the
example (``LargeAllocation``) instead of swapping the machine.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import lapp_model.export as export
from lapp_model import ModelLoadError, load
from tests.fuzz.bounds import address_space_limit, examples, read_or_refuse
from tests.fuzz.documents import (
    PARSER_DEPTHS, as_json, deep_json, edge_case_params, edge_cases, field_names, flipped_bytes, json_crash_params,
    json_text, mutated, raw_bytes,
)
from tests.support.trained_models import random_rgb_laco

ADDRESS_SPACE = 4 * 2**30
"""How much the process may grow while one example loads: the tiny model needs a few MB, torch's
threads some address space; a config asking for a network of GBs fails its allocation at once."""
TOP_LEVEL = ["format", "version", "kind", "image_encoder", "image_encoder_fingerprint", "text_encoder",
             "text_encoder_fingerprint", "network", "weights_sha256", "dataset_manifest_sha256", "metrics"]
"""config.json's fields as ``export_model`` writes them for an RGB model (the edge cases' names)."""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return random_rgb_laco(tmp_path_factory.mktemp("export") / "model", seed=0)


@pytest.fixture(scope="module")
def valid(exported):
    return json.loads((exported / export.CONFIG_FILE).read_text())


def _load(folder, fields=(), **limits):
    with address_space_limit(ADDRESS_SPACE):
        return read_or_refuse(lambda: load(folder), ModelLoadError, str(folder), fields, **limits)


def test_the_valid_export_loads(exported, valid):
    assert sorted(valid) == sorted(TOP_LEVEL)
    (exported / export.CONFIG_FILE).write_text(json.dumps(valid))
    assert not isinstance(_load(exported), Exception)


@settings(max_examples=examples(1))
@given(data=st.data())
def test_a_config_json_with_one_field_broken_is_accepted_or_refused_naming_the_field(exported, valid, data):
    mutation = data.draw(mutated(valid))
    (exported / export.CONFIG_FILE).write_text(as_json(mutation.document))
    _load(exported, field_names(valid) | {mutation.field} if mutation.field else ())


def _edge_case_names() -> list:
    # config.json may carry fields of its own (``extra`` of export_model): an unknown key is accepted
    params = edge_case_params({name: None for name in TOP_LEVEL})
    return [pytest.param(param.id, id=param.id, marks=param.marks) for param in params]


@pytest.mark.parametrize("name", _edge_case_names())
def test_a_config_json_edge_case_is_accepted_or_refused_naming_the_field(exported, valid, name: str):
    case = edge_cases(valid)[name]
    (exported / export.CONFIG_FILE).write_text(as_json(case.document))
    _load(exported, field_names(valid) | {case.field} if case.field else ())


@pytest.mark.parametrize("field, width", [("d_model", 200_000), ("n_layers", 10**6), ("state_hidden", [10**6] * 3)])
def test_a_config_json_asking_for_a_huge_network_is_refused_before_it_is_built(exported, valid, field, width):
    (exported / export.CONFIG_FILE).write_text(json.dumps({**valid, "network": {**valid["network"], field: width}}))
    _load(exported, [field])


@settings(max_examples=examples(0.5))
@given(data=st.data())
def test_any_text_or_bytes_as_config_json_are_accepted_or_refused_naming_the_file(exported, valid, data):
    text = data.draw(st.one_of(json_text(field_names(valid)).map(str.encode), raw_bytes(),
                               flipped_bytes(json.dumps(valid).encode())))
    (exported / export.CONFIG_FILE).write_bytes(text)
    _load(exported)


@pytest.mark.parametrize("text", json_crash_params("version"))
def test_json_that_breaks_the_parser_in_config_json_is_refused_naming_the_file(exported, text: str):
    (exported / export.CONFIG_FILE).write_text(text)
    _load(exported)


@pytest.mark.parametrize("depth", PARSER_DEPTHS)
def test_a_deeply_nested_config_json_is_refused_naming_the_file(exported, depth: int):
    (exported / export.CONFIG_FILE).write_text(f'{{"network": {deep_json(depth)}}}')
    _load(exported, peak_bytes=None)
