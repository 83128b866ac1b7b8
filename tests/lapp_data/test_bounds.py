"""``lapp_data.bounds``, the one place the size bounds are declared, and the readers that apply them
(issue 25, "sizes without bounds"): a document too large, nested too deep or holding too long a
string is one line naming the file and the field, never a ``RecursionError`` or an allocation."""

from __future__ import annotations

import pytest

from lapp_data import specs
from lapp_data.bounds import MAX_NESTING_DEPTH, MAX_STRING_LENGTH, Bound, depth_of
from lapp_data.specs import SpecError, check_value, read_json, read_yaml
from lapp_data.validation import validate_dataset
from lapp_sim.catalog import vocabulary
from pipelines import validate
from tests.support.paths import ROOT

DEEP = 100_000
"""The issue's manifest nesting: deep enough for every recursive parser to give up."""


def test_a_bound_names_the_field_the_value_and_itself():
    bound = Bound("MAX_IMAGE_SIDE", 4096, "px")
    bound.check(4096, "render_size", SpecError)
    with pytest.raises(SpecError) as raised:
        bound.check(64000, "render_size", SpecError)
    assert str(raised.value) == "render_size: 64000 px is over the bound of 4096 (lapp_data.bounds.MAX_IMAGE_SIDE)"


def test_depth_is_measured_without_recursion():
    document: list = []
    for _ in range(DEEP):
        document = [document]
    assert depth_of({"a": [1, {"b": 2}]}) == 3 and depth_of(7) == 0
    assert depth_of(document) > MAX_NESTING_DEPTH.limit


@pytest.mark.parametrize(("suffix", "reader"), [(".yaml", read_yaml), (".json", read_json)])
def test_a_document_nested_100000_deep_is_one_line(tmp_path, suffix, reader):
    path = tmp_path / f"deep{suffix}"
    path.write_text("[" * DEEP + "]" * DEEP)
    with pytest.raises(SpecError) as raised:
        reader(path, "a config")
    message = str(raised.value)
    assert message.startswith(f"{path}: nesting: ") and "lapp_data.bounds.MAX_NESTING_DEPTH" in message
    assert "\n" not in message


def test_a_document_nested_just_past_the_bound_is_refused_after_parsing(tmp_path):
    """Shallow enough to parse, deeper than any file the project reads."""
    levels = MAX_NESTING_DEPTH.limit + 1
    path = tmp_path / "deep.json"
    path.write_text("[" * levels + "]" * levels)
    with pytest.raises(SpecError, match=f"nesting: at least {levels} levels is over the bound of "
                                        f"{MAX_NESTING_DEPTH.limit}"):
        read_json(path, "a config")


def test_a_document_over_the_size_bound_is_refused_before_parsing(tmp_path, monkeypatch):
    monkeypatch.setattr(specs, "MAX_DOCUMENT_BYTES", Bound("MAX_DOCUMENT_BYTES", 100, "bytes"))
    path = tmp_path / "big.yaml"
    path.write_text("key: " + "x" * 200)
    with pytest.raises(SpecError) as raised:
        read_yaml(path, "a config")
    assert str(raised.value) == (f"{path}: size: too large to read, over the bound of 100 bytes "
                                 f"(lapp_data.bounds.MAX_DOCUMENT_BYTES)")


def test_a_string_field_longer_than_the_bound_is_refused():
    check_value(str, "x" * MAX_STRING_LENGTH.limit, "labels.prompt")
    with pytest.raises(SpecError) as raised:
        check_value(str, "x" * (MAX_STRING_LENGTH.limit + 1), "labels.prompt")
    assert str(raised.value) == (f"labels.prompt: {MAX_STRING_LENGTH.limit + 1} characters is over the bound of "
                                 f"{MAX_STRING_LENGTH.limit} (lapp_data.bounds.MAX_STRING_LENGTH)")


def _deep_manifest(root):
    root.mkdir()
    (root / "manifest.json").write_text('{"schema_version": ' + "[" * DEEP + "]" * DEEP + "}")
    return root


def test_validate_reports_a_deeply_nested_manifest_as_one_violation(tmp_path):
    root = _deep_manifest(tmp_path / "shards")
    report = validate_dataset(root, vocabulary())
    assert report.n_errors == 1
    assert report.errors[0].startswith(f"{root / 'manifest.json'}: nesting: ")


def test_the_validate_command_exits_1_on_a_deeply_nested_manifest(tmp_path):
    assert validate.main([str(_deep_manifest(tmp_path / "shards"))]) == 1


SHIPPED = sorted([ROOT / "params.yaml", ROOT / "params_paper.yaml", *(ROOT / "configs").rglob("*.yaml")])


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(ROOT)) for p in SHIPPED])
def test_every_shipped_config_is_within_the_document_bounds(path):
    assert read_yaml(path, "a shipped config") is not None
