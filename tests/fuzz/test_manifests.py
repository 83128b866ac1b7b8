"""Fuzzing a dataset's ``manifest.json``: its two readers, ``LappDataset.open`` and ``validate_dataset``.

The dataset is a real tiny one (``tests.support.shards.write_dataset``: two scenes, their shards
and the manifest that lists them); the examples rewrite its manifest. ``LappDataset.open`` (training,
evaluation, planning) accepts the manifest or raises ``DatasetError`` on one line naming the file
and the field. ``validate_dataset`` (``pipelines.validate``) never raises for a bad manifest: it
returns a report whose every violation is one line.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapp_data.dataset import DatasetError, LappDataset
from lapp_data.manifest import MANIFEST
from lapp_data.validation import validate_dataset
from lapp_sim.catalog import vocabulary
from tests.fuzz.bounds import bounded, examples, read_or_refuse
from tests.fuzz.documents import (
    PARSER_DEPTHS, as_json, deep_json, edge_case_params, edge_cases, field_names, flipped_bytes, json_crash_params,
    json_text, mutated, raw_bytes,
)
from tests.support.episodes import hand_made_scene
from tests.support.shards import write_dataset

VOCAB = vocabulary()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("manifest") / "shards",
                         [("scene-a", "train", hand_made_scene()), ("scene-b", "test", hand_made_scene(2))])


@pytest.fixture(scope="module")
def valid(dataset):
    return json.loads((dataset / MANIFEST).read_text())


def _check(dataset, fields=()):
    """Both readers on the manifest as it is now: ``open`` accepts or refuses it, ``validate`` reports."""
    path = dataset / MANIFEST
    read_or_refuse(lambda: LappDataset.open(dataset), DatasetError, str(path), fields)
    with bounded():
        report = validate_dataset(dataset, VOCAB)
    for error in report.errors:
        assert "\n" not in error and "\r" not in error, f"a violation of several lines: {error[:2000]!r}"


def test_the_valid_manifest_is_accepted(dataset):
    assert isinstance(LappDataset.open(dataset), LappDataset)
    _check(dataset)


@settings(max_examples=examples(1))
@given(data=st.data())
def test_a_manifest_with_one_field_broken_is_accepted_or_refused_naming_the_field(dataset, valid, data):
    mutation = data.draw(mutated(valid))
    (dataset / MANIFEST).write_text(as_json(mutation.document))
    _check(dataset, field_names(valid) | {mutation.field} if mutation.field else ())


def _edge_case_names() -> list:
    """The edge cases by name (the manifest is written by a fixture; its top-level fields are these)."""
    fields = ["schema_version", "producer", "config", "config_hash", "counts", "vocabulary", "shards",
              "skipped_episodes", "episodes_without_camera_pose"]
    params = edge_case_params({name: None for name in fields})
    return [pytest.param(param.id, id=param.id, marks=param.marks) for param in params]


@pytest.mark.parametrize("name", _edge_case_names())
def test_a_manifest_edge_case_is_accepted_or_refused_naming_the_field(dataset, valid, name: str):
    case = edge_cases(valid)[name]
    (dataset / MANIFEST).write_text(as_json(case.document))
    _check(dataset, field_names(valid) | {case.field} if case.field else ())


@settings(max_examples=examples(1))
@given(data=st.data())
def test_any_text_as_a_manifest_is_accepted_or_refused_naming_the_file(dataset, valid, data):
    (dataset / MANIFEST).write_text(data.draw(json_text(field_names(valid))), encoding="utf-8")
    _check(dataset)


@settings(max_examples=examples(0.5))
@given(data=st.data())
def test_any_bytes_as_a_manifest_are_accepted_or_refused_naming_the_file(dataset, valid, data):
    (dataset / MANIFEST).write_bytes(data.draw(st.one_of(raw_bytes(), flipped_bytes(as_json(valid).encode()))))
    _check(dataset)


@pytest.mark.parametrize("text", json_crash_params("schema_version"))
def test_json_that_breaks_the_parser_in_a_manifest_is_refused_naming_the_file(dataset, text: str):
    (dataset / MANIFEST).write_text(text)
    _check(dataset)


@pytest.mark.parametrize("depth", PARSER_DEPTHS)
def test_a_deeply_nested_manifest_is_refused_naming_the_file(dataset, depth: int):
    (dataset / MANIFEST).write_text(f'{{"shards": {deep_json(depth)}}}')
    path = dataset / MANIFEST
    read_or_refuse(lambda: LappDataset.open(dataset), DatasetError, str(path), peak_bytes=None)
    with bounded(peak_bytes=None):
        validate_dataset(dataset, VOCAB)
