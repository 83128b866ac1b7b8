"""``lapp_data.bounds``, the one place the size bounds are declared, and the readers that apply them
(issue 25, "sizes without bounds"): a document too large, nested too deep or holding too long a
string is one line naming the file and the field, never a ``RecursionError`` or an allocation."""

from __future__ import annotations

import pytest
import yaml

from lapp_data import specs
from lapp_data.bounds import MAX_DOCUMENT_NODES, MAX_NESTING_DEPTH, MAX_STRING_LENGTH, Bound, depth_of, measure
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


# -- issue 25: integers past Python's digit limit, alias bombs, the cost of a small file --------------------------

def test_a_json_integer_past_the_digit_limit_is_one_line_naming_the_file(tmp_path):
    """json.loads raises ValueError for it, not JSONDecodeError."""
    path = tmp_path / "cfg.json"
    path.write_text('{"seed": ' + "1" * 5000 + "}")
    with pytest.raises(SpecError) as raised:
        read_json(path, "a config")
    assert str(raised.value) == (f"{path}: not valid JSON (Exceeds the limit (4300 digits) for integer string "
                                 f"conversion: value has 5000 digits)")


def _alias_bomb(levels: int = 9, width: int = 9) -> str:
    anchors = [f"&a0 [{', '.join(['x'] * width)}]"]
    anchors += [f"&a{level} [{', '.join([f'*a{level - 1}'] * width)}]" for level in range(1, levels)]
    return f"name: a\nobjects: [{', '.join(anchors)}]\n"


def test_an_alias_bomb_is_refused_at_once_naming_its_field(tmp_path):
    """300 bytes that expand to 9**9 values: measured without visiting a shared list twice, refused on its count."""
    import time

    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb())
    started = time.perf_counter()
    with pytest.raises(SpecError) as raised:
        read_yaml(path, "a config")
    assert time.perf_counter() - started < 1.0
    assert str(raised.value) == (f"{path}: objects[7]: too many values once its YAML aliases are expanded, over the "
                                 f"bound of {MAX_DOCUMENT_NODES.limit} nodes (lapp_data.bounds.MAX_DOCUMENT_NODES)")


def test_shared_lists_are_counted_as_often_as_they_are_referenced():
    shared = [1, 2]
    assert measure({"a": shared, "b": [shared, shared]}) == (3, 11, ())
    small_bomb = yaml.safe_load(_alias_bomb(levels=5))  # 9**5 values: under the bound, read as before
    assert measure(small_bomb)[1] < MAX_DOCUMENT_NODES.limit
    assert read_yaml_text(_alias_bomb(levels=5)) == small_bomb


def read_yaml_text(text: str):
    return specs.parse_yaml(text, "cfg.yaml")


def test_a_list_inside_itself_is_refused_as_nested_without_end():
    with pytest.raises(SpecError, match=r"^cfg\.yaml: nesting: at least 65 levels is over the bound of 64"):
        read_yaml_text("a: &a [1, *a]\n")


def test_a_small_file_costs_what_it_is(tmp_path):
    """read_document_text used to ask for MAX_DOCUMENT_BYTES + 1 (64 MiB) for every file."""
    import tracemalloc

    path = tmp_path / "small.yaml"
    path.write_text("key: value\n" * 100)
    tracemalloc.start()
    try:
        assert specs.read_document_text(path, "a config", "small.yaml") == "key: value\n" * 100
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 256 * 1024, f"{peak} bytes to read a file of 1100"


def test_a_pipe_longer_than_the_size_bound_is_refused(tmp_path, monkeypatch):
    """A pipe's size (fstat) is 0: what is read past it is bounded all the same, as for a growing file."""
    import os
    import threading

    monkeypatch.setattr(specs, "MAX_DOCUMENT_BYTES", Bound("MAX_DOCUMENT_BYTES", 100, "bytes"))
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)

    def write():
        with open(fifo, "w") as stream:
            try:
                stream.write("key: " + "x" * 5000)
            except BrokenPipeError:
                pass

    writer = threading.Thread(target=write)
    writer.start()
    try:
        with pytest.raises(SpecError, match=r"size: too large to read, over the bound of 100 bytes"):
            read_yaml(fifo, "a config")
    finally:
        writer.join(timeout=5)
