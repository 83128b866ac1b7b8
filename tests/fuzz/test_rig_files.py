"""Fuzzing ``lapp_sim.rig.load_rig``, the reader of ``--rig`` files (sim_render, make_proxy_real).

Every document is accepted or refused with ``RigError`` on one line naming the file (as given)
and the field, within the time and memory bounds of ``tests.fuzz.bounds``.
"""

from __future__ import annotations

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from lapp_sim.rig import RigError, load_rig
from tests.fuzz.bounds import BOMB_SECONDS, examples, read_or_refuse
from tests.fuzz.documents import (
    PARSER_DEPTHS, Mutation, alias_bomb, as_yaml, deep_yaml, edge_case_params, field_names, flipped_bytes, mutated,
    raw_bytes, yaml_crash_params, yaml_text,
)
from tests.support.paths import ROOT

RIG = ROOT / "configs" / "rigs" / "xarm7_d435_table.yaml"
VALID = yaml.safe_load(RIG.read_text())
FIELDS = field_names(VALID)


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory):
    """One file per module, rewritten by every example (Hypothesis runs a test's examples one by one)."""
    return tmp_path_factory.mktemp("rig") / "fuzzed.yaml"


def _load(path):
    return read_or_refuse(lambda: load_rig(path), RigError, str(path), FIELDS)


def test_the_valid_rig_is_accepted(rig_file):
    rig_file.write_text(as_yaml(VALID))
    assert not isinstance(_load(rig_file), Exception)


@settings(max_examples=examples(1))
@given(mutation=mutated(VALID))
def test_a_rig_with_one_field_broken_is_accepted_or_refused_naming_the_field(rig_file, mutation: Mutation):
    rig_file.write_text(as_yaml(mutation.document))
    fields = FIELDS | {mutation.field} if mutation.field else ()
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file), fields)


@pytest.mark.parametrize("mutation", edge_case_params(VALID))
def test_a_rig_edge_case_is_accepted_or_refused_naming_the_field(rig_file, mutation: Mutation):
    rig_file.write_text(as_yaml(mutation.document))
    fields = FIELDS | {mutation.field} if mutation.field else ()
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file), fields)


@settings(max_examples=examples(1))
@given(text=yaml_text(FIELDS))
def test_any_text_as_a_rig_is_accepted_or_refused_naming_the_file(rig_file, text: str):
    rig_file.write_text(text, encoding="utf-8")
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file))


@settings(max_examples=examples(1))
@given(data=st.one_of(raw_bytes(), flipped_bytes(RIG.read_bytes())))
def test_any_bytes_as_a_rig_are_accepted_or_refused_naming_the_file(rig_file, data: bytes):
    rig_file.write_bytes(data)
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file))


@pytest.mark.parametrize("text", yaml_crash_params("objects"))
def test_yaml_that_breaks_the_parser_in_a_rig_is_refused_naming_the_file(rig_file, text: str):
    rig_file.write_text(text)
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file))


@pytest.mark.parametrize("depth", PARSER_DEPTHS)
def test_a_deeply_nested_rig_is_refused_naming_the_file(rig_file, depth: int):
    rig_file.write_text(f"objects: {deep_yaml(depth)}\n")
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file), peak_bytes=None)


def test_a_rig_with_an_alias_bomb_is_refused_in_bounded_time(rig_file):
    rig_file.write_text(as_yaml({k: v for k, v in VALID.items() if k != "objects"}) + alias_bomb("objects"))
    read_or_refuse(lambda: load_rig(rig_file), RigError, str(rig_file), ["objects"], seconds=BOMB_SECONDS)


def test_a_rig_saved_with_a_byte_order_mark_is_read(rig_file):
    rig_file.write_bytes(b"\xef\xbb\xbf" + RIG.read_bytes())  # as Windows editors save UTF-8
    assert not isinstance(_load(rig_file), Exception)
