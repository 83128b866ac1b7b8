"""The property every reader of a user file keeps, and the bounds it keeps it within.

A reader given any document either returns or raises its own error type (a ``UserInputError``)
whose message is one line naming the file and, where a field is at fault, the field: the line
``lapp_data.cli.user_errors`` prints. Any other exception is a bug and fails the example, and so
does an example that runs past ``HARD_SECONDS`` (a hang: the alarm interrupts it, where Hypothesis'
deadline would only complain after it finished) or whose Python allocations peak above
``PEAK_BYTES`` (a document small on disk that makes the reader build something huge).
"""

from __future__ import annotations

import re
import resource
import signal
import tracemalloc
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from typing import Any

from hypothesis import settings

from lapp_data.cli import UserInputError

HARD_SECONDS = 10.0
"""One example longer than this is a hang (the ci deadline is 3 s; a loaded machine is slow, not stuck)."""
PEAK_BYTES = 256 * 2**20
"""The most Python memory one example may hold at once. The documents are a few kB (long strings
10 kB; ``lapp_data.specs.read_document_text`` reads a file in one piece of its size), so the bound
is generous for what a reader builds from them, and far below a reader building something of
gigabytes from a number in a small file."""

BOMB_SECONDS = 0.5
"""The alarm of an alias-bomb example: refusing one takes milliseconds, walking one takes hours."""
class Hang(BaseException):
    """Raised by the alarm inside a reader that ran past ``HARD_SECONDS``; a BaseException, so a
    reader's ``except Exception`` cannot swallow it (``bounded`` turns it into an AssertionError)."""


class LargeAllocation(AssertionError):
    """An example whose reader allocated more than the bound."""


def examples(factor: float = 1.0) -> int:
    """``factor`` times the profile's examples per test: cheap readers get more, costly ones fewer."""
    return max(1, round(settings().max_examples * factor))


def _on_alarm(signum, frame):
    raise Hang(f"the reader ran past {HARD_SECONDS} s")


@contextmanager
def bounded(seconds: float = HARD_SECONDS, peak_bytes: int | None = PEAK_BYTES):
    """Run the block under an alarm of ``seconds`` and a ``tracemalloc`` ceiling of ``peak_bytes``.

    ``peak_bytes=None``: no ceiling. For documents nested far past the recursion limit: under
    ``tracemalloc`` a ``RecursionError`` 1,000 levels deep unwinds in 20 s instead of 1 s."""
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    if peak_bytes is not None:
        tracemalloc.start()
    signal.setitimer(signal.ITIMER_REAL, seconds)
    peak = 0
    try:
        yield
        if peak_bytes is not None:
            peak = tracemalloc.get_traced_memory()[1]
    except Hang as exc:  # an AssertionError from here on, so Hypothesis shrinks it like any failure
        raise AssertionError(f"a hang: {exc}") from None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if peak_bytes is not None:
            tracemalloc.stop()
    if peak_bytes is not None and peak > peak_bytes:
        raise LargeAllocation(f"the reader's allocations peaked at {peak / 2**20:.0f} MiB "
                              f"(bound {peak_bytes / 2**20:.0f} MiB)")


@contextmanager
def address_space_limit(extra_bytes: int):
    """Let the process grow by ``extra_bytes`` of address space at most (``RLIMIT_AS``), for readers
    whose allocations ``tracemalloc`` does not see (torch's): an allocation past it fails at once,
    and is reported as ``LargeAllocation``, instead of the machine paging until it is killed."""
    with open("/proc/self/statm") as stream:
        size = int(stream.read().split()[0]) * resource.getpagesize()
    previous = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (size + extra_bytes, previous[1]))
    try:
        yield
    except (MemoryError, RuntimeError) as exc:
        if isinstance(exc, RuntimeError) and not re.search(r"can't allocate|out of memory|not enough memory", str(exc)):
            raise
        raise LargeAllocation(f"an allocation over the {extra_bytes / 2**30:.0f} GiB bound: {exc}") from None
    finally:
        resource.setrlimit(resource.RLIMIT_AS, previous)


def check_message(exc: BaseException, file_label: str | tuple[str, ...], fields: Iterable[str] = ()) -> None:
    """``exc``'s message is one line, names ``file_label`` (or one of several files) and, when
    ``fields`` are given, one of them: as it is, or quoted (``repr``) as a message shows a name that is
    no plain word (``lapp_data.specs.shown_name``: ``'two\\nlines'``)."""
    message = str(exc)
    files = (file_label,) if isinstance(file_label, str) else file_label
    assert message.strip(), f"{type(exc).__name__} with an empty message"
    assert "\n" not in message and "\r" not in message, f"a message of several lines: {message[:2000]!r}"
    assert any(f in message for f in files), f"the message names none of {files}: {message[:2000]!r}"
    fields = [f for f in fields if f]
    if fields:
        assert any(f in message or repr(f) in message for f in fields), \
            f"the message names none of the fields {sorted(fields)[:10]}: {message[:2000]!r}"


def read_or_refuse(read: Callable[[], Any], error: type[UserInputError], file_label: str | tuple[str, ...],
                   fields: Iterable[str] = (), **limits) -> Any:
    """``read()`` under ``bounded(**limits)``: its result, or the ``error`` it raised (message
    checked with ``check_message``); any other exception propagates and fails the example."""
    assert issubclass(error, UserInputError), f"{error.__name__} is not a UserInputError"
    with bounded(**limits):
        try:
            return read()
        except error as exc:
            refusal = exc
    check_message(refusal, file_label, fields)
    return refusal
