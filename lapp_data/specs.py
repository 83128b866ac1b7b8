"""Strict conversion between typed dataclasses and JSON-ready dicts.

Scene specs travel through files written by other programs and by hand (real-episode
labels). A missing or misspelled field must fail loudly with its full path
(``scene.objects[2].pose.position``) instead of surfacing later as a pybullet traceback
or, worse, as a silently wrong label. This module is that one strict reader, used by every
spec in the data contract.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import re
import types
from pathlib import Path
from typing import Any, ClassVar, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from lapp_data.bounds import MAX_DOCUMENT_BYTES, MAX_DOCUMENT_NODES, MAX_NESTING_DEPTH, MAX_STRING_LENGTH, measure
from lapp_data.cli import UserInputError, one_line


class SpecError(UserInputError, ValueError):
    """A spec (scene, label file, config) is malformed; the message names the field."""


def to_dict(obj: Any) -> Any:
    """Dataclass tree -> plain dicts/lists/scalars (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(cls: type, data: Any, path: str) -> Any:
    """Build ``cls`` from ``data``, checking every field against the type hints."""
    return _convert(cls, data, path)


def check_value(tp: Any, value: Any, path: str) -> Any:
    """``value`` checked against the type ``tp`` (as a dataclass field's hint), converted as
    :func:`from_dict` converts it; a mismatch raises :class:`SpecError` naming ``path``. For specs
    that validate their own fields when built directly (``lapp_model.backbones.specs``)."""
    return _convert(tp, value, path)


_DOCUMENT_ROOT = "\x00document"


def document_from_dict(cls: type, data: Any, name: str, error: type[SpecError] = SpecError) -> Any:
    """Build ``cls`` from a whole parsed file (a label file, a rig): errors start with ``name``
    (the file) and give field paths from the file's top level (``camera.pose.rotation``)."""
    if not isinstance(data, dict):
        raise error(f"{name}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return from_dict(cls, data, _DOCUMENT_ROOT)
    except SpecError as exc:
        message = str(exc).replace(f"{_DOCUMENT_ROOT}.", "").replace(_DOCUMENT_ROOT, "(top level)")
        raise error(f"{name}: {message}") from None


def shown_name(name: object) -> str:
    """A key or name from a user's file as a message shows it: as it is when it is a plain word
    (``hieght``, ``sim.train_scene``), else quoted by ``repr`` (``'two\\nlines'``, ``''``, ``7``), so
    that a line break, a comma or a space in it cannot break or blur the one-line message."""
    if isinstance(name, str) and name and name.isprintable() and not re.search(r"[\s,'\"]", name):
        return name
    return repr(name)


class _DocumentLoader(yaml.SafeLoader):
    """PyYAML's safe loader, with two changes for files users write.

    No implicit timestamps: ``seed: 2024-02-30`` or ``recorded: 2024-01-01`` stays the string it
    reads as, where YAML 1.1 would make a ``datetime.date`` of it (or fail on a date that does not
    exist). No config, label file or rig of the project has a date field; a date where a number is
    expected is then the field's own error (``expected an integer, got '2024-02-30'``), and a
    string field takes it as written. An explicit ``!!timestamp`` tag still builds one.

    A scalar PyYAML cannot build (``!!float ;``, an empty ``!!int``, ``!!bool x``, an integer over
    Python's digit limit) raises ``ValueError``, ``KeyError``... in its constructors, outside
    ``yaml.YAMLError``; ``construct_object`` makes it a ``ConstructorError`` at the node's line."""

    yaml_implicit_resolvers: ClassVar[dict] = {
        first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:timestamp"]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep)
        except (ValueError, TypeError, LookupError, AttributeError, OverflowError) as exc:
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            value = f"{shown_value(node.value)} is" if isinstance(node, yaml.ScalarNode) else "this is"
            why = f" ({_reason(exc)})" if type(exc) is ValueError else ""  # the others' words are PyYAML's insides
            raise yaml.constructor.ConstructorError(
                None, None, f"{value} not a valid {tag}{why}", node.start_mark) from exc


def _reason(exc: BaseException) -> str:
    """A parser's ``ValueError`` on one line, less Python's advice to raise its integer digit limit."""
    return re.sub(r"; use sys\.set_int_max_str_digits\(\).*", "", one_line(exc))


def shown_value(value: object, width: int = 60) -> str:
    """``repr(value)`` cut to ``width`` characters (``...`` marks a cut): one line, however long."""
    text = repr(value)
    return text if len(text) <= width else text[:width - 3] + "..."


def read_yaml(path: Path, what: str, *, name: str | None = None, error: type[Exception] = SpecError) -> Any:
    """The parsed content of a YAML file (``None`` for an empty one).

    A file that cannot be read (missing, unreadable, not UTF-8) raises ``error`` with
    ``<name>: cannot read <what> (<why>)``, invalid YAML ``<name>: not valid YAML (<why>)`` on one
    line; ``name`` is how the message names the file (default: ``path`` as given). A file over
    ``MAX_DOCUMENT_BYTES`` is refused before it is parsed, one nested over ``MAX_NESTING_DEPTH``
    or holding over ``MAX_DOCUMENT_NODES`` (aliases expanded) as it is parsed
    (``read_document_text``, ``parse_yaml``). Dates are not resolved: see ``_DocumentLoader``.
    """
    name = str(path) if name is None else name
    return parse_yaml(read_document_text(path, what, name, error), name, error)


def parse_yaml(text: str, name: str, error: type[Exception] = SpecError) -> Any:
    """A YAML document's text parsed as :func:`read_yaml` parses a file's: every failure of the parser
    ``<name>: not valid YAML (<why>, with the line where PyYAML knows it)``, the document's nesting
    and node count bounded (``check_document_depth``)."""
    loader = None
    try:
        loader = _DocumentLoader(text)  # its reader refuses a control character at once
        loader.name = name  # its marks name the file (`in "rig.yaml", line 3, column 7`), not "<unicode string>"
        data = loader.get_single_data()
    except yaml.YAMLError as exc:
        raise error(f"{name}: not valid YAML ({one_line(exc)})") from exc
    except RecursionError:  # the parser recurses per level: only a document nested far too deep gets here
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.exceeded('too deep to parse')}") from None
    except (ValueError, TypeError, LookupError, AttributeError, OverflowError) as exc:  # a constructor's, unmarked
        raise error(f"{name}: not valid YAML ({one_line(exc)})") from exc
    finally:
        if loader is not None:
            loader.dispose()
    return check_document_depth(data, name, error)


def read_json(path: Path, what: str, *, name: str | None = None, error: type[Exception] = SpecError) -> Any:
    """The parsed content of a JSON file, read as :func:`read_yaml` reads YAML: its size, nesting and
    node count bounded, every failure one line of ``error`` naming the file."""
    name = str(path) if name is None else name
    return parse_json(read_document_text(path, what, name, error), name, error)


def parse_json(text: str, name: str, error: type[Exception] = SpecError) -> Any:
    """``json.loads(text)`` with every failure as ``error`` naming ``name``: invalid JSON, an integer over
    Python's digit limit (a ``ValueError`` that is no ``JSONDecodeError``), a nesting ``json.loads``
    cannot recurse through (``RecursionError``) or over ``MAX_NESTING_DEPTH``, over ``MAX_DOCUMENT_NODES``."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{name}: not valid JSON ({exc})") from exc
    except ValueError as exc:  # int('1' * 5000): over sys.get_int_max_str_digits()
        raise error(f"{name}: not valid JSON ({_reason(exc)})") from exc
    except RecursionError:
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.exceeded('too deep to parse')}") from None
    return check_document_depth(data, name, error)


_READ_CHUNK = 1 << 20
"""Bytes read at a time past a file's size as ``fstat`` gave it (a pipe, a device, a growing file)."""


def read_document_text(path: Path, what: str, name: str, error: type[Exception] = SpecError) -> str:
    """A YAML or JSON file's text, refused over ``MAX_DOCUMENT_BYTES`` before it is all read or parsed.

    A regular file over the bound is refused on its size (``fstat``), unread; one within it is read
    in one piece of its size (a small file costs what it is), then on to the end in chunks, so a
    file growing as it is read, a pipe or a device (size 0) is bounded too: one byte past the bound
    and reading stops."""
    limit = MAX_DOCUMENT_BYTES.limit
    try:
        with Path(path).open("rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size > limit:
                raise error(f"{name}: size: {MAX_DOCUMENT_BYTES.exceeded('too large to read')}")
            asked = size + 1
            chunks = [stream.read(asked)]
            read = len(chunks[0])
            while len(chunks[-1]) == asked and read <= limit:  # a short read is the end (a buffered stream's read)
                asked = min(_READ_CHUNK, limit + 1 - read)
                chunks.append(stream.read(asked))
                read += len(chunks[-1])
    except OSError as exc:
        raise error(f"{name}: cannot read {what} ({exc})") from exc
    return document_text(b"".join(chunks), what, name, error)


def document_text(data: bytes, what: str, name: str, error: type[Exception] = SpecError) -> str:
    """A document's bytes (a file's, already read) as text: refused over ``MAX_DOCUMENT_BYTES`` or
    when they are not UTF-8, as :func:`read_document_text` refuses a file's."""
    if len(data) > MAX_DOCUMENT_BYTES.limit:
        raise error(f"{name}: size: {MAX_DOCUMENT_BYTES.exceeded('too large to read')}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{name}: cannot read {what} ({exc})") from exc


def check_document_depth(data: Any, name: str, error: type[Exception] = SpecError) -> Any:
    """``data`` (a parsed document) as it is, or ``error`` when it nests over ``MAX_NESTING_DEPTH`` or,
    its aliases expanded, holds over ``MAX_DOCUMENT_NODES`` (``lapp_data.bounds.measure``): then the
    message names the smallest part over the bound (``objects[7]: ...``)."""
    depth, _, crowded = measure(data)
    if depth > MAX_NESTING_DEPTH.limit:
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.describe(f'at least {depth}')}")
    if crowded:
        where = "".join(f"[{step}]" if isinstance(step, int) else f".{shown_name(step)}" for step in crowded)
        raise error(f"{name}: {where.lstrip('.')}: "
                    f"{MAX_DOCUMENT_NODES.exceeded('too many values once its YAML aliases are expanded')}")
    return data


def _convert(tp: Any, value: Any, path: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        return _convert_dataclass(tp, value, path)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors, shaped = [], []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, path)
            except SpecError as exc:
                errors.append(str(exc))
                if dataclasses.is_dataclass(option) or get_origin(option) is dict:
                    shaped.append(str(exc))
        if isinstance(value, dict) and shaped:  # a mapping means a mapping form: its errors alone say what is wrong
            errors = shaped
        raise SpecError(errors[0] if len(errors) == 1 else f"{path}: no accepted form matches: {'; '.join(errors)}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise SpecError(f"{path}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if origin is tuple:
        return _convert_tuple(tp, value, path)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise SpecError(f"{path}: expected a list, got {type(value).__name__}")
        (item,) = get_args(tp)
        return [_convert(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise SpecError(f"{path}: expected a mapping, got {type(value).__name__}")
        key_t, val_t = get_args(tp)
        return {_convert(key_t, k, f"{path}.<key>"): _convert(val_t, v, f"{path}.{shown_name(k)}")
                for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise SpecError(f"{path}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SpecError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise SpecError(f"{path}: must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise SpecError(f"{path}: expected a string, got {value!r}")
        MAX_STRING_LENGTH.check(len(value), path, SpecError)
        return value
    raise TypeError(f"{path}: unsupported spec type {tp!r}")


def _convert_tuple(tp: Any, value: Any, path: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise SpecError(f"{path}: expected a list, got {type(value).__name__}")
    args = get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise SpecError(f"{path}: expected {len(args)} values, got {len(value)}")
    return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))


@functools.cache
def _dataclass_fields(cls: type) -> tuple[dict, dict]:
    """Type hints and init fields of a spec class; resolving hints is slow, so once per class."""
    return get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls) if f.init}


def _convert_dataclass(cls: type, value: Any, path: str) -> Any:
    if not isinstance(value, dict):
        raise SpecError(f"{path}: expected a mapping for {cls.__name__}, got {type(value).__name__}")
    hints, fields = _dataclass_fields(cls)
    odd = [key for key in value if not isinstance(key, str)]
    if odd:  # YAML turns `7: x` into an int key; it cannot name a field (nor be sorted with the names)
        raise SpecError(f"{path}: field names must be strings, got {odd[0]!r} for {cls.__name__}")
    unknown = sorted(set(value) - set(fields))
    if unknown:
        raise SpecError(f"{path}: unknown field(s) {', '.join(map(shown_name, unknown))} for {cls.__name__}")
    kwargs = {}
    for name, field in fields.items():
        if name not in value:
            has_default = field.default is not dataclasses.MISSING or field.default_factory is not dataclasses.MISSING
            if has_default:
                continue
            raise SpecError(f"{path}.{name}: missing required field of {cls.__name__}")
        kwargs[name] = _convert(hints[name], value[name], f"{path}.{name}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # __post_init__ checks; SpecError included
        raise SpecError(f"{path}.{exc}" if isinstance(exc, SpecError) else f"{path}: {exc}") from exc


__all__ = ["SpecError", "from_dict", "parse_json", "parse_yaml", "read_json", "read_yaml", "shown_name",
           "shown_value", "to_dict"]
