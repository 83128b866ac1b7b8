"""The one error of bag reading, and the context that turns a malformed message into it."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from lapp_data.specs import SpecError


class BagError(SpecError):
    """A bag cannot be read, or lacks what an episode needs; the message names the file and field."""


def describe(exc: BaseException) -> str:
    """``Type: message`` of an exception from a library (rosbags, struct, sqlite...)."""
    text = str(exc) or repr(exc)
    return f"{type(exc).__name__}: {text}"


@contextmanager
def message_layout(where: str) -> Iterator[None]:
    """A message whose fields are not what its type promises (a corrupt definition in the bag)."""
    try:
        yield
    except BagError:
        raise
    except (AttributeError, TypeError, ValueError, KeyError, IndexError) as exc:
        raise BagError(f"{where}: unexpected message layout: corrupt bag? ({describe(exc)})") from exc


__all__ = ["BagError", "describe", "message_layout"]
