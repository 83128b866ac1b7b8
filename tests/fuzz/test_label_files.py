"""Fuzzing the label file of a real recording and the joint CSV it may name (``ingest_real``).

The reader under test is what ``ingest_real`` runs per recording, ``lapp_sim.real_episodes.make_real_episode``:
``lapp_data.real_labels.load_labels``, the category check, the joint CSV (``read_joint_csv``), then
the bag and the episode. The recording is a real (tiny) RealSense Viewer bag with its joint CSV, so a
label file the reader accepts goes all the way to an episode. Every document is accepted or refused
with a ``SpecError`` (``RealEpisodeError`` and ``BagError`` are ones) on one line naming the label
file (or the CSV, or the bag) and the field.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapp_data.specs import SpecError
from lapp_sim.real_episodes import RealEpisodeConfig, Recording, make_real_episode
from tests.fuzz.bounds import BOMB_SECONDS, examples, read_or_refuse
from tests.fuzz.documents import (
    PARSER_DEPTHS, Mutation, alias_bomb, as_yaml, deep_yaml, edge_case_params, field_names, flipped_bytes, mutated,
    raw_bytes, yaml_crash_params, yaml_text,
)
from tests.support.bags import random_flags, viewer_episode

PRODUCER = {"version": "0.0.0", "stage": "fuzz", "config_hash": "fuzz"}
VALID = {"robot": "xarm7",
         "objects": [{"category": "pringles", "colour": "red"}, {"category": "spam", "colour": "blue"}],
         "frames": "all", "joint_states": {"csv": "rec.joints.csv"}, "contacts": random_flags(4, seed=13)}
"""The label file ``viewer_episode`` writes for the recording ``rec`` (4 joint states, 2 objects)."""
FIELDS = field_names(VALID)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A viewer-layout bag, its joint CSV and its label file; the examples rewrite the label file or the CSV."""
    folder = tmp_path_factory.mktemp("labels")
    viewer_episode(folder, name="rec")
    return Recording("rec", folder / "rec.bag", folder / "rec.labels.yaml")


def _ingest(recording: Recording, fields=()):
    names = (recording.labels.name, recording.bag.name, "rec.joints.csv")
    out = recording.labels.parent / "out" / "rec.mcap"
    return read_or_refuse(lambda: make_real_episode(recording, out, RealEpisodeConfig(), PRODUCER), SpecError,
                          names, fields)


def _write(recording: Recording, document) -> None:
    recording.labels.write_text(as_yaml(document))


def test_the_valid_label_file_makes_an_episode(recording):
    _write(recording, VALID)
    result = _ingest(recording)
    assert not isinstance(result, Exception) and result.n_states == 4


@settings(max_examples=examples(1))
@given(mutation=mutated(VALID))
def test_a_label_file_with_one_field_broken_is_accepted_or_refused_naming_the_field(recording, mutation: Mutation):
    _write(recording, mutation.document)
    _ingest(recording, FIELDS | {mutation.field} if mutation.field else ())


@pytest.mark.parametrize("mutation", edge_case_params(VALID))
def test_a_label_file_edge_case_is_accepted_or_refused_naming_the_field(recording, mutation: Mutation):
    _write(recording, mutation.document)
    _ingest(recording, FIELDS | {mutation.field} if mutation.field else ())


@settings(max_examples=examples(1))
@given(text=yaml_text({"robot", "objects", "category", "colour", "contacts", "frames", "joint_states", "csv"}))
def test_any_text_as_a_label_file_is_accepted_or_refused_naming_the_file(recording, text: str):
    recording.labels.write_text(text, encoding="utf-8")
    _ingest(recording)


@settings(max_examples=examples(1))
@given(data=st.one_of(raw_bytes(), flipped_bytes(as_yaml(VALID).encode())))
def test_any_bytes_as_a_label_file_are_accepted_or_refused_naming_the_file(recording, data: bytes):
    recording.labels.write_bytes(data)
    _ingest(recording)


@settings(max_examples=examples(1))
@given(data=st.data())
def test_any_joint_csv_is_accepted_or_refused_naming_the_file(recording, data):
    _write(recording, VALID)
    csv = recording.labels.parent / "rec.joints.csv"
    original = csv.read_bytes()
    pieces = st.sampled_from(["joint1", ",", "\n", "0.5", "-1e999", "nan", "inf", "\"", "x", "\x00", " ", "1e308"])
    text = data.draw(st.one_of(st.lists(pieces, max_size=80).map("".join).map(str.encode),
                               flipped_bytes(original), raw_bytes()))
    try:
        csv.write_bytes(text)
        _ingest(recording)
    finally:
        csv.write_bytes(original)


@pytest.mark.parametrize("text", yaml_crash_params("contacts"))
def test_yaml_that_breaks_the_parser_in_a_label_file_is_refused_naming_the_file(recording, text: str):
    recording.labels.write_text(text)
    _ingest(recording)


@pytest.mark.parametrize("depth", PARSER_DEPTHS[:1])
def test_a_deeply_nested_label_file_is_refused_naming_the_file(recording, depth: int):
    recording.labels.write_text(f"contacts: {deep_yaml(depth)}\n")
    names = (recording.labels.name,)
    read_or_refuse(lambda: make_real_episode(recording, recording.labels.parent / "x.mcap", RealEpisodeConfig(),
                                             PRODUCER), SpecError, names, peak_bytes=None)


def test_a_label_file_with_an_alias_bomb_is_refused_in_bounded_time(recording):
    recording.labels.write_text(as_yaml({k: v for k, v in VALID.items() if k != "contacts"}) + alias_bomb("contacts"))
    read_or_refuse(lambda: make_real_episode(recording, recording.labels.parent / "x.mcap", RealEpisodeConfig(),
                                             PRODUCER), SpecError, (recording.labels.name,), ["contacts"],
                   seconds=BOMB_SECONDS)
