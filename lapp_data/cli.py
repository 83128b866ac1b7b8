"""One way for every command-line stage to report a user's mistake: one line, exit 1.

A wrong path, a malformed file or a bad argument is the user's to fix, and a traceback only
hides the sentence that says what to fix. Each stage's ``main`` is wrapped with
``user_errors``: an exception of the kinds below becomes ``error: <message>`` on stderr and
exit status 1; with ``-v`` / ``--verbose`` the traceback is shown as well. Anything else is a
bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import logging
import sys
import traceback
from collections.abc import Callable, Sequence


class UserInputError(Exception):
    """Bad input from the user (a file, a field, an argument); the message names which.

    The project's error types for input (``SpecError``, ``DatasetError``, ``ModelLoadError``,
    ...) derive from it, so the CLI wrapper needs no list of them.
    """


def command_parser(module: str, doc: str | None, details: str | None = None) -> argparse.ArgumentParser:
    """A command's parser: ``python -m MODULE`` as its name, the docstring's first paragraph and its
    example command line (an indented paragraph right after it) as the description.

    The rest of a stage's docstring (how it resumes, what it records) is for the reader of the code
    and one ``python -m pydoc MODULE`` away, named in the epilog, instead of burying the options."""
    paragraphs = inspect.cleandoc(doc or "").split("\n\n")
    head = paragraphs[:1] + [p for p in paragraphs[1:2] if p.startswith("    ")]
    return argparse.ArgumentParser(prog=f"python -m {module}", description="\n\n".join(head),
                                   epilog=f"More on what it reads and writes: python -m pydoc {details or module}",
                                   formatter_class=argparse.RawDescriptionHelpFormatter)


def setup_logging(verbose: bool = False, *, level: int = logging.INFO, verbose_level: int = logging.DEBUG,
                  timestamps: bool = True) -> None:
    """Send log records to stderr as ``<time> LEVEL logger: message`` (``timestamps=False``: without
    the time): ``level`` and above, or ``verbose_level`` and above with ``verbose`` (``-v``).

    Every stage's ``main`` calls it once, first; like ``logging.basicConfig``, which it calls, it
    does nothing when the root logger already has a handler.
    """
    fmt = ("%(asctime)s " if timestamps else "") + "%(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=verbose_level if verbose else level, format=fmt)


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (pyarrow's and others' span several)."""
    return " ".join(str(exc).split())


def _is_user_error(exc: BaseException) -> bool:
    # OSError: a path that is missing, not a folder, unwritable, or a full disk; its message names the path.
    return isinstance(exc, (UserInputError, OSError))


def user_errors(main: Callable[..., int]) -> Callable[..., int]:
    """Wrap a stage's ``main(argv=None) -> int`` so user errors print one line and return 1."""

    @functools.wraps(main)
    def wrapper(argv: Sequence[str] | None = None, *args, **kwargs) -> int:
        words = sys.argv[1:] if argv is None else list(argv)
        verbose = "-v" in words or "--verbose" in words
        try:
            return main(argv, *args, **kwargs)
        except Exception as exc:
            if not _is_user_error(exc):
                raise
            if verbose:
                traceback.print_exc()
            hint = "" if verbose else " (-v shows the traceback)"
            print(f"error: {exc}{hint}", file=sys.stderr)
            return 1

    return wrapper
