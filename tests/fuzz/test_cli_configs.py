"""Fuzzing the ``--config`` file of every stage that takes one, and ``exp_preset``'s preset file.

``sim_render`` (``EpisodeConfig`` YAML: ``pipelines.sim_render.episode_config``), ``build_shards``
(``ShardConfig`` YAML: ``load_yaml_config`` then ``from_dict``, as its ``main`` does), ``planning.run``
and ``planning.plan_eval`` (``RunConfig`` JSON: ``planning.run.config_from_args``) and
``pipelines.exp_preset`` (a YAML of ``params.yaml`` keys: ``preset_flags``). Each file is read by
the function the stage runs, and every document is accepted or refused with a ``UserInputError``
(``SpecError`` for the typed configs) on one line naming the file and the field.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from lapp_data.cli import UserInputError
from lapp_data.shards import ShardConfig
from lapp_data.specs import SpecError, from_dict, to_dict
from lapp_sim.episodes import EpisodeConfig
from pipelines import exp_preset, sim_render
from pipelines.common import load_yaml_config
from planning.run import add_common_arguments, config_from_args
from planning.run_config import RunConfig
from tests.fuzz.bounds import BOMB_SECONDS, examples, read_or_refuse
from tests.fuzz.documents import (
    PARSER_DEPTHS, Mutation, alias_bomb, as_json, as_yaml, deep_json, deep_yaml, edge_case_params, field_names,
    flipped_bytes, json_crash_params, json_text, mutated, raw_bytes, yaml_crash_params, yaml_text,
)
from tests.support.paths import ROOT

PARAMS = ROOT / "params.yaml"


def _episode_config(path: Path):
    return sim_render.episode_config(sim_render.parse_args(["--scenes", "1", "--out", "unused", "--config", str(path)]))


def _shard_config(path: Path):
    return from_dict(ShardConfig, load_yaml_config(path), str(path))  # as build_shards.main reads --config


def _run_config(path: Path):
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    return config_from_args(parser.parse_args(["--out", "unused", "--config", str(path)]))


def _preset(path: Path):
    return exp_preset.preset_flags(path, PARAMS)


@dataclass(frozen=True)
class ConfigReader:
    name: str
    read: Callable[[Path], Any]
    error: type[UserInputError]
    valid: dict
    yaml: bool
    """YAML (else JSON)."""

    def write(self, path: Path, document: Any) -> None:
        path.write_text(as_yaml(document) if self.yaml else as_json(document))

    def __str__(self) -> str:
        return self.name


READERS = {reader.name: reader for reader in (
    ConfigReader("sim_render", _episode_config, SpecError, to_dict(EpisodeConfig()), yaml=True),
    ConfigReader("build_shards", _shard_config, SpecError, to_dict(ShardConfig()), yaml=True),
    ConfigReader("planning", _run_config, SpecError, to_dict(RunConfig()), yaml=False),
    ConfigReader("exp_preset", _preset, UserInputError, yaml.safe_load(PARAMS.read_text()), yaml=True),
)}
YAML_READERS = [name for name, reader in READERS.items() if reader.yaml]
JSON_READERS = [name for name, reader in READERS.items() if not reader.yaml]


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    return tmp_path_factory.mktemp("configs") / "fuzzed.config"


def _read(reader: ConfigReader, path: Path, fields=(), **limits):
    return read_or_refuse(lambda: reader.read(path), reader.error, str(path), fields, **limits)


@pytest.mark.parametrize("name", READERS)
def test_the_valid_config_is_accepted(config_file, name: str):
    READERS[name].write(config_file, READERS[name].valid)
    assert not isinstance(_read(READERS[name], config_file), Exception)


def _edge_cases() -> list:
    cases = []
    for name, reader in READERS.items():
        for param in edge_case_params(reader.valid):
            cases.append(pytest.param(name, *param.values, id=f"{name}-{param.id}", marks=param.marks))
    return cases


@pytest.mark.parametrize("name, mutation", _edge_cases())
def test_a_config_edge_case_is_accepted_or_refused_naming_the_field(config_file, name: str, mutation: Mutation):
    reader = READERS[name]
    reader.write(config_file, mutation.document)
    _read(reader, config_file, field_names(reader.valid) | {mutation.field} if mutation.field else ())


@pytest.mark.parametrize("name", READERS)
@settings(max_examples=examples(1))
@given(data=st.data())
def test_a_config_with_one_field_broken_is_accepted_or_refused_naming_the_field(config_file, name: str, data):
    reader = READERS[name]
    mutation = data.draw(mutated(reader.valid))
    reader.write(config_file, mutation.document)
    _read(reader, config_file, field_names(reader.valid) | {mutation.field} if mutation.field else ())


@pytest.mark.parametrize("name", READERS)
@settings(max_examples=examples(1))
@given(data=st.data())
def test_any_text_as_a_config_is_accepted_or_refused_naming_the_file(config_file, name: str, data):
    reader = READERS[name]
    fields = field_names(reader.valid)
    config_file.write_text(data.draw(yaml_text(fields) if reader.yaml else json_text(fields)), encoding="utf-8")
    _read(reader, config_file)


@pytest.mark.parametrize("name", READERS)
@settings(max_examples=examples(0.5))
@given(data=st.data())
def test_any_bytes_as_a_config_are_accepted_or_refused_naming_the_file(config_file, name: str, data):
    reader = READERS[name]
    valid = (as_yaml(reader.valid) if reader.yaml else as_json(reader.valid)).encode()
    config_file.write_bytes(data.draw(st.one_of(raw_bytes(), flipped_bytes(valid))))
    _read(reader, config_file)


@pytest.mark.parametrize("name", YAML_READERS)
@pytest.mark.parametrize("text", yaml_crash_params("seed"))
def test_yaml_that_breaks_the_parser_in_a_config_is_refused_naming_the_file(config_file, name: str, text: str):
    config_file.write_text(text)
    _read(READERS[name], config_file)


@pytest.mark.parametrize("name", JSON_READERS)
@pytest.mark.parametrize("text", json_crash_params("seed"))
def test_json_that_breaks_the_parser_in_a_config_is_refused_naming_the_file(config_file, name: str, text: str):
    config_file.write_text(text)
    _read(READERS[name], config_file)


@pytest.mark.parametrize("name, depth", [(name, PARSER_DEPTHS[0]) for name in READERS]
                         + [("planning", PARSER_DEPTHS[1])])
def test_a_deeply_nested_config_is_refused_naming_the_file(config_file, name: str, depth: int):
    reader = READERS[name]
    nested = f"seed: {deep_yaml(depth)}\n" if reader.yaml else f'{{"seed": {deep_json(depth)}}}'
    config_file.write_text(nested)
    _read(reader, config_file, peak_bytes=None)


@pytest.mark.parametrize("name", YAML_READERS)
def test_a_config_with_an_alias_bomb_is_refused_in_bounded_time(config_file, name: str):
    config_file.write_text(alias_bomb("seed"))
    _read(READERS[name], config_file, ["seed"], seconds=BOMB_SECONDS)
