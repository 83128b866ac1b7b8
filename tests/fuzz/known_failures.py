"""The failures the fuzz tests found in readers that others are changing, each a strict xfail until fixed.

One reason per defect, shared by the tests of every reader it affects: when the reader is fixed the
xfail turns into an XPASS, which fails the run, and the mark comes off. ``yaml_crash_params`` and
``json_crash_params`` are the raw documents that crash a parser itself (the same in every reader).
"""

from __future__ import annotations

import pytest

ALIAS_BOMB_HANGS = ("issue 25: lapp_data.bounds.depth_of (read_yaml's check_document_depth, uncommitted) walks a "
                    "YAML alias bomb's shared lists node by node (9**9 visits for 300 bytes) before any field is "
                    "checked; it needs to stop at nodes already seen (id()), or count nodes against a bound")
"""Why the alias-bomb tests are expected to fail until the document reader is fixed."""
KEY_WITH_LINE_BREAK = ("issue 25: lapp_data.specs._convert_dataclass joins unknown field names as they are "
                       "('unknown field(s) two\\nlines'): a key with a line break makes a message of two lines; "
                       "the names need repr()")
YAML_SCALAR_CRASH = ("issue 25: lapp_data.specs.read_yaml catches yaml.YAMLError (and RecursionError) only; PyYAML's "
                     "constructors raise ValueError, IndexError, KeyError or AttributeError for a scalar they cannot "
                     "build ('!!float ;', '!!int', '!!bool x', '!!timestamp x', the date 2024-02-30, untagged) and "
                     "ValueError for an integer over Python's 4300-digit limit: a traceback, not 'not valid YAML'")
JSON_LONG_INTEGER = ("issue 25: json.loads raises ValueError (not JSONDecodeError) for an integer over Python's "
                     "4300-digit limit; the JSON readers catch JSONDecodeError only")

YAML_CRASHERS = {
    "a !!float tag on a non-number": "{field}: !!float ;\n",
    "an empty !!int": "{field}: !!int\n",
    "a !!bool tag on a non-boolean": "{field}: !!bool x\n",
    "a !!timestamp tag on a non-date": "{field}: !!timestamp x\n",
    "a date that does not exist": "{field}: 2024-02-30\n",
    "an integer of 5000 digits": "{field}: " + "1" * 5000 + "\n",
}
"""YAML that PyYAML itself fails on with an exception other than ``yaml.YAMLError``."""


def yaml_crash_params(field: str) -> list:
    """``YAML_CRASHERS`` under ``field``, as strict xfails (``YAML_SCALAR_CRASH``)."""
    return [pytest.param(text.format(field=field), id=name,
                         marks=pytest.mark.xfail(strict=True, reason=YAML_SCALAR_CRASH))
            for name, text in YAML_CRASHERS.items()]


def json_crash_params(field: str) -> list:
    """A JSON object whose ``field`` is an integer of 5000 digits, as a strict xfail (``JSON_LONG_INTEGER``)."""
    return [pytest.param('{"%s": %s}' % (field, "1" * 5000), id="an integer of 5000 digits",
                         marks=pytest.mark.xfail(strict=True, reason=JSON_LONG_INTEGER))]
PRESET_KEY_WITH_LINE_BREAK = ("issue 25: pipelines.exp_preset.preset_flags puts an unknown key in its message as it "
                              "is ('{preset}: {key}: not a parameter'): a key with a line break makes two lines")
MANIFEST_RECURSION = ("issue 25: lapp_data.dataset.read_manifest parses manifest.json with json.loads and catches "
                      "JSONDecodeError only: a manifest nested 100,000 deep is a RecursionError traceback from "
                      "LappDataset.open (lapp_data.specs.parse_json, uncommitted, refuses it)")
FINGERPRINT_LINE_BREAK = ("issue 25: lapp_model.export.load_weights quotes config.json's *_fingerprint as it is "
                          "(expected[:12]): a fingerprint with a line break makes a message of two lines; it needs "
                          "repr(), or a check that a fingerprint is 64 hex digits")
