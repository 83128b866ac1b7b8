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
