"""Documents to feed a reader: a valid one with one field broken, and raw text or bytes.

Structure-aware (``mutated``): start from a document the reader accepts and change one node, as a
hand edit or another program would: a wrong type, a huge or negative number, NaN or infinity, a very
long string, deep nesting, a missing key, an unknown key, a non-string key, a list grown or emptied.
A mutation says which field it broke, so the test can ask that the refusal name it. Raw
(``yaml_text``, ``json_text``, ``raw_bytes``, ``flipped_bytes``): anything at all, weighted to what
parsers trip on (brackets, anchors and aliases, tags, stray bytes).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from typing import Any

import pytest
import yaml
from hypothesis import strategies as st

LONG_STRING = "x" * 10_000
"""Longer than any text field may be (``lapp_data.bounds.MAX_STRING_LENGTH``); PyYAML scans it char by char."""
NESTING = 50
"""Depth of the nested lists a mutation puts in a field: deep for a document, not for a parser."""
PARSER_DEPTHS = (100, 100_000)
"""Depths of the raw nesting tests: past the readers' nesting bound, and past the parsers' recursion limit
(about 1.5 s in PyYAML, so only the rig and planning's JSON config, one reader per parser, take it)."""

ODD_VALUES = (
    None, True, False, 0, -1, 1, 2**63, -(2**63) - 1, 10**100, -(10**100), 1e308, -1e-308, -0.0, 0.5,
    math.nan, math.inf, -math.inf, "", " ", LONG_STRING, "two\nlines", "\x00", "\u00e9\u4e2d", "~", "null",
    [], {}, [None], [[]], {"": None}, {"x": 1}, [1.5] * 100,
)
"""Values that test a field's type check and range check, and a message that quotes them."""


def nested(depth: int) -> list:
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


def odd_values() -> st.SearchStrategy:
    scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=20))
    keys = st.text(st.characters(blacklist_characters=LINE_BREAKS, blacklist_categories=["Cs"]), max_size=8)
    trees = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                         | st.dictionaries(keys, inner, max_size=4), max_leaves=8)
    return st.one_of(st.sampled_from(ODD_VALUES), scalars, trees, st.just(nested(NESTING)))


LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
"""What ``str.splitlines`` breaks at. Random keys leave them out, so that the field a refusal names can be
looked for as it is: ``edge_cases`` tests a key with a line break in every reader (a message quotes it)."""


def odd_keys() -> st.SearchStrategy:
    """Unknown keys: text (a typo, a long name, an empty one) and the non-string keys YAML makes."""
    text = st.text(st.characters(blacklist_characters=LINE_BREAKS, blacklist_categories=["Cs"]), min_size=1,
                   max_size=20)
    return st.one_of(text, st.sampled_from(["x" * 1000, "", " "]), st.integers(), st.sampled_from([True, None, 1.5]))


@dataclass(frozen=True)
class Mutation:
    document: Any
    field: str | None
    """The field the mutation broke (the last key on its path, or the key it added); None at the top."""
    how: str


def _nodes(doc: Any, path: tuple = ()) -> list[tuple]:
    """The path of every node of ``doc`` (a tree of dicts and lists), the root's ``()`` first."""
    found = [path]
    if isinstance(doc, dict):
        for key, value in doc.items():
            found += _nodes(value, (*path, key))
    elif isinstance(doc, list):
        for index, value in enumerate(doc):
            found += _nodes(value, (*path, index))
    return found


def _last_field(path: tuple) -> str | None:
    names = [p for p in path if isinstance(p, str)]
    return names[-1] if names else None


def field_names(doc: Any) -> set[str]:
    """Every string key in ``doc``: a refusal of a consistency check names one of them."""
    return {p for path in _nodes(doc) for p in path if isinstance(p, str)}


def _at(doc: Any, path: tuple) -> Any:
    for step in path:
        doc = doc[step]
    return doc


@st.composite
def mutated(draw, valid: Any) -> Mutation:
    """``valid`` with one node replaced, removed, grown or given an extra key."""
    doc = copy.deepcopy(valid)
    path = draw(st.sampled_from(_nodes(doc)))
    node = _at(doc, path)
    options = ["replace"] + (["remove"] if path else []) + (["unknown key"] if isinstance(node, dict) else []) \
        + (["grow", "empty"] if isinstance(node, list) else [])
    how = draw(st.sampled_from(options))
    if how == "replace" and not path:
        return Mutation(draw(odd_values()), None, "replace the document")
    parent = _at(doc, path[:-1]) if path else None
    field = _last_field(path)
    if how == "replace":
        parent[path[-1]] = draw(odd_values())
    elif how == "remove":
        del parent[path[-1]]
    elif how == "unknown key":
        key = draw(odd_keys())
        node[key] = draw(odd_values())
        field = str(key) if isinstance(key, str) else field
    elif how == "grow":
        node.extend(copy.deepcopy(node[:1] or [draw(odd_values())]) * draw(st.sampled_from([1, 10, 1000])))
    else:
        node.clear()
    return Mutation(doc, field, f"{how} at {list(path)}")


def edge_cases(valid: dict) -> dict[str, Mutation]:
    """The mutations every reader of a mapping meets in CI whatever the random examples are: the
    awkward keys at the top level, each top-level field missing, and each awkward value (long, deep,
    huge, NaN, a line break) in one top-level field (in turn, so a few cases cover every kind)."""
    cases = {
        "an unknown key with a line break": Mutation({**valid, "two\nlines": 1}, "two\nlines", "unknown key"),
        "a long unknown key": Mutation({**valid, "k" * 10_000: 1}, "k" * 10_000, "unknown key"),
        "a non-string key": Mutation({**valid, 7: "x"}, None, "unknown key"),
    }
    for key in valid:
        cases[f"{key}: missing"] = Mutation({k: v for k, v in valid.items() if k != key}, key, "remove")
    keys = list(valid)
    values = (("a long string", LONG_STRING), ("nested lists", nested(NESTING)), ("a huge integer", 10**100),
              ("NaN", math.nan), ("a line break", "two\nlines"))
    for index, (what, value) in enumerate(values):
        key = keys[index % len(keys)]
        cases[f"{key}: {what}"] = Mutation({**valid, key: value}, key, "replace")
    return cases


def edge_case_params(valid: dict, known_failures: dict[str, str] | None = None) -> list:
    """``edge_cases(valid)`` as pytest parameters; a case in ``known_failures`` (name -> reason) is a
    strict xfail until its reader is fixed."""
    known_failures = known_failures or {}
    return [pytest.param(mutation, id=name, marks=[pytest.mark.xfail(strict=True, reason=known_failures[name])]
                         if name in known_failures else []) for name, mutation in edge_cases(valid).items()]


def as_yaml(doc: Any) -> str:
    return yaml.safe_dump(doc, allow_unicode=True, sort_keys=False, width=120)


def as_json(doc: Any) -> str:
    return json.dumps(doc)  # NaN and Infinity as Python writes them; non-string keys become strings


_YAML_PIECES = ("{", "}", "[", "]", ": ", ":", "- ", "-", ",", " ", "\n", "  ", "&a ", "*a", "*b", "!!python/object ",
                "!!binary ", "!!str ", "!!null ", "? ", "|", ">", "'", '"', "#", "%YAML 1.1\n", "---\n", "...\n",
                "~", "null", ".nan", ".inf", "-.inf", "1e999", "0x1F", "0o17", "2024-01-01", "<<: ", "\t", "\\",
                "!!float ", "!!int ", "!!bool ", "!!timestamp ", "2024-02-30", "1" * 5000)
_JSON_PIECES = ("{", "}", "[", "]", ":", ",", " ", '"', '"a"', "0", "-1", "1e999", "1.5", "NaN", "Infinity",
                "-Infinity", "true", "false", "null", "\\u0000", "\\ud800", "\n")


YAML_CRASHERS = {
    "a !!float tag on a non-number": "{field}: !!float ;\n",
    "an empty !!int": "{field}: !!int\n",
    "a !!bool tag on a non-boolean": "{field}: !!bool x\n",
    "a !!timestamp tag on a non-date": "{field}: !!timestamp x\n",
    "a date that does not exist": "{field}: 2024-02-30\n",
    "an integer of 5000 digits": "{field}: " + "1" * 5000 + "\n",
}
"""YAML that PyYAML's constructors fail on with an exception other than ``yaml.YAMLError`` (``ValueError``,
``IndexError``, ``KeyError``, ``AttributeError``), or, for the date, would build a ``datetime`` of
(``lapp_data.specs`` resolves no implicit dates: it is the string it reads as)."""


def yaml_crash_params(field: str) -> list:
    """``YAML_CRASHERS`` under ``field``, as pytest parameters named by the case."""
    return [pytest.param(text.format(field=field), id=name) for name, text in YAML_CRASHERS.items()]


def json_crash_params(field: str) -> list:
    """A JSON object whose ``field`` is an integer of 5000 digits: ``json.loads`` raises ``ValueError``
    for it (Python's digit limit), not ``JSONDecodeError``."""
    return [pytest.param(f'{{"{field}": {"1" * 5000}}}', id="an integer of 5000 digits")]


def yaml_text(fields: set[str] = frozenset()) -> st.SearchStrategy[str]:
    """Arbitrary text, and text made of YAML's syntax (scalar tags and the scalars PyYAML's constructors
    fail on among it; ``YAML_CRASHERS`` are those, in every reader for certain) and the document's own
    field names."""
    pieces = st.sampled_from(_YAML_PIECES + tuple(sorted(fields)))
    return st.one_of(st.text(max_size=200), st.lists(pieces, max_size=60).map("".join))


def json_text(fields: set[str] = frozenset()) -> st.SearchStrategy[str]:
    pieces = st.sampled_from(_JSON_PIECES + tuple(f'"{f}"' for f in sorted(fields)))
    return st.one_of(st.text(max_size=200), st.lists(pieces, max_size=60).map("".join))


def raw_bytes() -> st.SearchStrategy[bytes]:
    return st.binary(max_size=300)


def flipped_bytes(valid: bytes) -> st.SearchStrategy[bytes]:
    """``valid`` with a few bytes overwritten (not UTF-8 any more, or a different document) or cut short."""
    edits = st.lists(st.tuples(st.integers(0, len(valid) - 1), st.integers(0, 255)), min_size=1, max_size=4)

    def apply(changes: list[tuple[int, int]]) -> bytes:
        data = bytearray(valid)
        for at, byte in changes:
            data[at] = byte
        return bytes(data)

    truncated = st.integers(0, len(valid) - 1).map(lambda n: valid[:n])
    return st.one_of(edits.map(apply), truncated)


def deep_yaml(depth: int) -> str:
    """A flow sequence ``depth`` deep under the first field: PyYAML's composer recurses per level."""
    return "[" * depth + "]" * depth


def deep_json(depth: int) -> str:
    return "[" * depth + "]" * depth


def alias_bomb(field: str, levels: int = 9, width: int = 9) -> str:
    """Billion laughs under ``field``: a list of ``levels`` anchored lists, each listing the one before
    it ``width`` times. A few hundred bytes that PyYAML loads as shared references (cheap); a reader that
    walks, copies or serialises the value visits ``width ** levels`` nodes."""
    anchors = [f"&a0 [{', '.join(['x'] * width)}]"]
    anchors += [f"&a{level} [{', '.join([f'*a{level - 1}'] * width)}]" for level in range(1, levels)]
    return f"{field}: [{', '.join(anchors)}]\n"
