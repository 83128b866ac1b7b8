"""Fuzzing an MCAP episode's metadata records (``scene``, ``producer``) and its bytes.

The episode is a real small one (``tests.support.episodes.write_episode``); ``rewrite_mcap`` copies
it with the metadata records changed, dropped or duplicated. ``read_episode`` (build_shards,
resuming sim_render) accepts the file or raises ``EpisodeError`` on one line naming the file and the
record or field; ``read_producer`` and ``is_complete_episode`` (resume decisions) never raise.
"""

from __future__ import annotations

import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapp_data.episode import EpisodeError, is_complete_episode, read_episode, read_producer
from lapp_data.episode.schema import PRODUCER_METADATA, SCENE_METADATA, TOPIC_CONTACTS, TOPIC_JOINT_STATES
from tests.fuzz.bounds import bounded, examples, read_or_refuse
from tests.fuzz.documents import Mutation, field_names, flipped_bytes, json_text, mutated, raw_bytes
from tests.support.episodes import rewrite_mcap, write_episode


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    folder = tmp_path_factory.mktemp("episode")
    write_episode(folder / "valid.mcap")
    return folder / "valid.mcap"


@pytest.fixture(scope="module")
def records(episode):
    from mcap.reader import make_reader  # the plain library, to see the records as written

    with open(episode, "rb") as stream:
        return {record.name: dict(record.metadata) for record in make_reader(stream).iter_metadata()}


def _read_all(path, fields=()):
    """The three readers of one file: ``read_episode`` accepts or refuses, the other two never raise."""
    read_or_refuse(lambda: read_episode(path), EpisodeError, str(path), fields)
    with bounded():
        producer = read_producer(path)
        complete = is_complete_episode(path)
    assert producer is None or isinstance(producer, dict)
    assert isinstance(complete, bool)


def _with_metadata(episode, records, changes: dict):
    """A copy of ``episode`` whose metadata records are ``records`` updated by ``changes`` (None drops one)."""
    out = episode.with_name("fuzzed.mcap")
    wanted = {**records, **changes}
    rewrite_mcap(episode, out, metadata=lambda name, data: wanted.get(name))
    return out


def test_the_valid_episode_is_read(episode, records):
    assert set(records) == {SCENE_METADATA, PRODUCER_METADATA}
    _read_all(_with_metadata(episode, records, {}))


@settings(max_examples=examples(1))
@given(data=st.data())
def test_a_scene_record_with_one_field_broken_is_accepted_or_refused_naming_the_field(episode, records, data):
    scene = json.loads(records[SCENE_METADATA]["json"])
    mutation: Mutation = data.draw(mutated(scene))
    path = _with_metadata(episode, records, {SCENE_METADATA: {"json": json.dumps(mutation.document)}})
    _read_all(path, field_names(scene) | {mutation.field} if mutation.field else ())


@settings(max_examples=examples(0.5))
@given(data=st.data())
def test_any_text_as_the_scene_record_is_accepted_or_refused_naming_the_file(episode, records, data):
    scene = json.loads(records[SCENE_METADATA]["json"])
    text = data.draw(json_text(field_names(scene)))
    _read_all(_with_metadata(episode, records, {SCENE_METADATA: {"json": text}}))


_STRINGS = st.one_of(st.text(max_size=30), st.sampled_from(["", "1", "2", "3", "x" * 10_000, "two\nlines", "\x00"]))


@settings(max_examples=examples(1))
@given(data=st.data())
def test_any_producer_record_is_accepted_or_refused_naming_the_file(episode, records, data):
    producer = dict(records[PRODUCER_METADATA])
    producer.update(data.draw(st.dictionaries(st.one_of(_STRINGS, st.just("episode_schema_version")), _STRINGS,
                                              max_size=4)))
    for key in data.draw(st.lists(st.sampled_from(sorted(producer)), max_size=2)):
        producer.pop(key, None)
    _read_all(_with_metadata(episode, records, {PRODUCER_METADATA: producer}))


@pytest.mark.parametrize("changes", [
    pytest.param({SCENE_METADATA: None}, id="no scene record"),
    pytest.param({PRODUCER_METADATA: None}, id="no producer record"),
    pytest.param({SCENE_METADATA: {}}, id="a scene record without json"),
    pytest.param({SCENE_METADATA: {"json": ""}}, id="an empty scene json"),
    pytest.param({SCENE_METADATA: {"json": "[" * 100_000}}, id="a scene json nested 100,000 deep"),
    pytest.param({SCENE_METADATA: {"json": "1" * 5000}}, id="a scene json of a 5000-digit integer"),
])
def test_a_missing_or_odd_metadata_record_is_refused_naming_it(episode, records, changes):
    _read_all(_with_metadata(episode, records, changes), [SCENE_METADATA, PRODUCER_METADATA])


@pytest.mark.parametrize("payload", [pytest.param(b"[" * 100_000 + b"]" * 100_000, id="nested 100,000 deep"),
                                     pytest.param(b"1" * 5000, id="a 5000-digit integer")])
@pytest.mark.parametrize("topic", [TOPIC_CONTACTS, TOPIC_JOINT_STATES])
def test_a_state_message_json_that_breaks_the_parser_is_refused_naming_the_topic(episode, topic, payload):
    """The same JSON as the scene record's, in the messages the reader decodes as JSON."""
    out = episode.with_name("fuzzed.mcap")
    first = []

    def edit(name, message):
        if name != topic or first:
            return [message]
        first.append(message)
        return [dataclasses.replace(message, data=payload)]

    rewrite_mcap(episode, out, message=edit)
    read_or_refuse(lambda: read_episode(out), EpisodeError, str(out), [topic], peak_bytes=None)


def test_a_duplicated_metadata_record_is_refused_naming_it(episode, records):
    from mcap.writer import Writer  # the plain library, which lets a record be written twice

    out = episode.with_name("twice.mcap")
    with open(out, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        for name, data in [*records.items(), *records.items()]:
            writer.add_metadata(name, data)
        writer.finish()
    _read_all(out, [SCENE_METADATA, PRODUCER_METADATA])


@settings(max_examples=examples(1))
@given(data=st.data())
def test_any_bytes_as_an_episode_are_accepted_or_refused_naming_the_file(episode, data):
    out = episode.with_name("fuzzed.mcap")
    out.write_bytes(data.draw(st.one_of(raw_bytes(), flipped_bytes(episode.read_bytes()))))
    _read_all(out)
