"""The one strict reader (``lapp_data.specs``) on keys YAML does not make strings."""

from dataclasses import dataclass

import pytest
import yaml

from lapp_data.specs import SpecError, document_from_dict, from_dict


@dataclass
class _Part:
    name: str = "a"
    size: int = 1


@pytest.mark.parametrize("text", ["7: x\n", "name: b\n7: x\n", "true: 1\n", "1.5: 2\nname: c\n"])
def test_a_key_that_is_not_a_string_is_a_spec_error_naming_the_file(text):
    data = yaml.safe_load(text)
    with pytest.raises(SpecError, match=r"rig\.yaml: \(top level\): field names must be strings, got .* for _Part"):
        document_from_dict(_Part, data, "rig.yaml")


def test_a_nested_non_string_key_names_its_field():
    @dataclass
    class Outer:
        part: _Part = None

    with pytest.raises(SpecError, match=r"cfg\.part: field names must be strings, got 3"):
        from_dict(Outer, {"part": {3: "x"}}, "cfg")


# -- issue 25: what PyYAML itself fails on, dates, and keys that would break a message's line ---------------------

@pytest.mark.parametrize(("text", "line"), [
    ("objects: !!float ;\n", 1), ("name: a\nsize: !!int\n", 2), ("size: !!bool x\n", 1),
    ("size: !!timestamp x\n", 1), ("size: !!timestamp 2024-02-30\n", 1), ("size: " + "1" * 5000 + "\n", 1),
])
def test_a_scalar_pyyaml_cannot_build_is_one_line_naming_the_file_and_line(tmp_path, text, line):
    """PyYAML's constructors raise ValueError, IndexError, KeyError or AttributeError for these (no YAMLError)."""
    from lapp_data.specs import read_yaml

    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as raised:
        read_yaml(path, "a config")
    message = str(raised.value)
    assert message.startswith(f"{path}: not valid YAML (") and f"line {line}, column" in message, message
    assert "\n" not in message and len(message) < 600, message


def test_a_scalar_that_cannot_be_built_is_the_caller_error_type():
    from lapp_data.specs import parse_yaml

    class RigError(SpecError):
        pass

    with pytest.raises(RigError, match=r"^rig\.yaml: not valid YAML \('x' is not a valid !!bool in \"rig\.yaml\""):
        parse_yaml("size: !!bool x\n", "rig.yaml", RigError)


def test_a_date_like_scalar_stays_the_string_it_reads_as():
    """No implicit timestamps (lapp_data.specs._DocumentLoader): a date that does not exist is no crash, and
    a field expecting a number names the text as written."""
    from lapp_data.specs import parse_yaml

    assert parse_yaml("seed: 2024-02-30\nwhen: 2024-01-01 10:00:00\n", "cfg.yaml") == {
        "seed": "2024-02-30", "when": "2024-01-01 10:00:00"}
    with pytest.raises(SpecError, match=r"^cfg\.yaml\.size: expected an integer, got '2024-02-30'$"):
        from_dict(_Part, parse_yaml("size: 2024-02-30\n", "cfg.yaml"), "cfg.yaml")
    others = "seed: 2024\nratio: 1.5e+3\nflag: yes\nnothing: ~\nhex: 0x1F\nbig: 1_000\nnan: .nan\n"
    assert repr(parse_yaml(others, "cfg.yaml")) == repr(yaml.safe_load(others))  # the other implicit types as before


def test_a_control_character_is_one_line_naming_the_file():
    from lapp_data.specs import parse_yaml

    with pytest.raises(SpecError, match=r"^cfg\.yaml: not valid YAML \(unacceptable character #x0000"):
        parse_yaml("\x00", "cfg.yaml")


@pytest.mark.parametrize("key", ["two\nlines", "a\rb", "x\u2028y", "", "a, b", "it's"])
def test_an_unknown_key_that_is_no_plain_word_is_quoted(key):
    with pytest.raises(SpecError) as raised:
        document_from_dict(_Part, {"name": "a", key: 1}, "rig.yaml")
    assert str(raised.value) == f"rig.yaml: (top level): unknown field(s) {key!r} for _Part"
    assert len(str(raised.value).splitlines()) == 1


def test_an_unknown_plain_key_is_named_as_it_is():
    with pytest.raises(SpecError, match=r"^rig\.yaml: \(top level\): unknown field\(s\) hieght, sise for _Part$"):
        document_from_dict(_Part, {"sise": 1, "hieght": 2}, "rig.yaml")


def test_a_mapping_key_with_a_line_break_is_quoted_in_the_path():
    @dataclass
    class Table:
        sizes: dict[str, int] = None

    with pytest.raises(SpecError) as raised:
        from_dict(Table, {"sizes": {"two\nlines": "big"}}, "cfg")
    assert str(raised.value) == "cfg.sizes.'two\\nlines': expected an integer, got 'big'"
