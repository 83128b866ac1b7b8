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
import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from lapp_data.bounds import MAX_DOCUMENT_BYTES, MAX_NESTING_DEPTH, MAX_STRING_LENGTH, depth_of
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


def read_yaml(path: Path, what: str, *, name: str | None = None, error: type[Exception] = SpecError) -> Any:
    """The parsed content of a YAML file (``None`` for an empty one).

    A file that cannot be read (missing, unreadable, not UTF-8) raises ``error`` with
    ``<name>: cannot read <what> (<why>)``, invalid YAML ``<name>: not valid YAML (<why>)`` on one
    line; ``name`` is how the message names the file (default: ``path`` as given). A file over
    ``MAX_DOCUMENT_BYTES`` is refused before it is parsed, one nested over ``MAX_NESTING_DEPTH``
    as it is parsed (``read_document_text``, ``check_document_depth``).
    """
    name = str(path) if name is None else name
    text = read_document_text(path, what, name, error)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{name}: not valid YAML ({one_line(exc)})") from exc
    except RecursionError:  # the parser recurses per level: only a document nested far too deep gets here
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.exceeded('too deep to parse')}") from None
    return check_document_depth(data, name, error)


def read_json(path: Path, what: str, *, name: str | None = None, error: type[Exception] = SpecError) -> Any:
    """The parsed content of a JSON file, read as :func:`read_yaml` reads YAML: its size and nesting
    bounded, every failure one line of ``error`` naming the file."""
    name = str(path) if name is None else name
    return parse_json(read_document_text(path, what, name, error), name, error)


def parse_json(text: str, name: str, error: type[Exception] = SpecError) -> Any:
    """``json.loads(text)`` with invalid JSON and a nesting over ``MAX_NESTING_DEPTH`` as ``error`` naming
    ``name``; ``json.loads`` recurses per level and gives ``RecursionError`` on a deep enough document."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{name}: not valid JSON ({exc})") from exc
    except RecursionError:
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.exceeded('too deep to parse')}") from None
    return check_document_depth(data, name, error)


def read_document_text(path: Path, what: str, name: str, error: type[Exception] = SpecError) -> str:
    """A YAML or JSON file's text, refused over ``MAX_DOCUMENT_BYTES`` before it is all read or parsed
    (reading one byte past the bound, so a pipe or a device is bounded too, not only a file's size)."""
    try:
        with Path(path).open("rb") as stream:
            data = stream.read(MAX_DOCUMENT_BYTES.limit + 1)
    except OSError as exc:
        raise error(f"{name}: cannot read {what} ({exc})") from exc
    if len(data) > MAX_DOCUMENT_BYTES.limit:
        raise error(f"{name}: size: {MAX_DOCUMENT_BYTES.exceeded('too large to read')}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{name}: cannot read {what} ({exc})") from exc


def check_document_depth(data: Any, name: str, error: type[Exception] = SpecError) -> Any:
    """``data`` (a parsed document) as it is, or ``error`` when it nests over ``MAX_NESTING_DEPTH``."""
    depth = depth_of(data)
    if depth > MAX_NESTING_DEPTH.limit:
        raise error(f"{name}: nesting: {MAX_NESTING_DEPTH.describe(f'at least {depth}')}")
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
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, path)
            except SpecError as exc:
                errors.append(str(exc))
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
        return {_convert(key_t, k, f"{path}.<key>"): _convert(val_t, v, f"{path}.{k}") for k, v in value.items()}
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
        raise SpecError(f"{path}: unknown field(s) {', '.join(unknown)} for {cls.__name__}")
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


__all__ = ["SpecError", "from_dict", "to_dict"]
