"""Execute the project's notebooks with parameters and render each one to a self-contained HTML page.

    python -m pipelines.notebooks notebooks/01_dataset.ipynb notebooks/02_training.ipynb \\
        --out outputs/notebooks [--param NAME=VALUE ...] [--timeout 600]

Each notebook has one cell tagged ``parameters`` (papermill's convention) holding plain
``name = literal`` assignments: the defaults, which point at the outputs of ``make run``. A
``--param NAME=VALUE`` overrides ``NAME`` in every given notebook that declares it (an error if
none does); the value is read as the default's type (``true``/``false`` for a bool). The
overrides go into a cell tagged ``injected-parameters`` right after the parameters cell, so the
executed notebook shows what it ran with.

The kernel is this interpreter (``sys.executable``, whatever kernel specs are installed), started
in the current directory with the notebook's folder and this checkout on ``PYTHONPATH``, so the
notebook imports its helpers (``notebooks/_lapp_nb.py``) and the same ``lapp_*`` code as the
runner. Paths in parameters are relative to the current directory (the repository root in the
DVC stage ``notebooks``). It talks to the kernel over Unix sockets in a private folder it removes after,
under ``TMPDIR``, or under ``/tmp`` when ``TMPDIR``'s path is too long for a socket; the kernel is stopped
however the run ends (a kernel that cannot start is one line; SIGINT or SIGTERM stop the run and its kernel).

A notebook whose cell raises is one line, ``error: NOTEBOOK: cell K (its first line) raised ...``, exit 1, and
writes no HTML; a page appears whole, under its final name, only for a notebook that ran through.
The page loads nothing from the network (no MathJax, require.js or mermaid from a CDN): the
figures are inline PNGs.
"""

from __future__ import annotations

import argparse
import ast
import asyncio
import contextlib
import copy
import logging
import os
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from lapp_data.cli import UserInputError, one_line, setup_logging, user_errors
from lapp_data.files import write_text_atomic

log = logging.getLogger("pipelines.notebooks")

PARAMETERS_TAG = "parameters"
INJECTED_TAG = "injected-parameters"
CHECKOUT = Path(__file__).resolve().parent.parent
"""The repository this runner belongs to: put first on the kernel's ``PYTHONPATH``."""
KERNEL_ENV = {"DVC_NO_ANALYTICS": "1", "RERUN_ANALYTICS": "0", "HF_HUB_OFFLINE": "1", "TQDM_DISABLE": "1"}
"""Set in the kernel unless the caller's environment says otherwise: nothing phones home."""
_OFFLINE_TEMPLATE = """{%- extends 'lab/index.html.j2' -%}
{%- block html_head_js -%}{%- endblock html_head_js -%}
{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
"""
"""JupyterLab's page without the three scripts it would fetch from a CDN (the notebooks use none)."""


class NotebookError(UserInputError):
    """A notebook could not be read, parameterised or run; the message names the notebook."""


@dataclass(frozen=True)
class ExecutedNotebook:
    path: Path
    notebook: object
    """The executed ``nbformat.NotebookNode``, outputs included."""
    parameters: dict
    """The overrides it ran with (the defaults of the parameters cell for the rest)."""
    seconds: float

    @property
    def figures(self) -> int:
        """Image outputs (PNG) of its cells: the plots it drew."""
        return sum("image/png" in out.get("data", {}) for cell in self.notebook.cells if cell.cell_type == "code"
                   for out in cell.get("outputs", []))


def read_notebook(path: Path):
    import nbformat  # optional: pip install 'lapp[notebooks]'

    try:
        return nbformat.read(str(path), as_version=4)
    except OSError:
        raise
    except Exception as exc:  # nbformat raises json, validation and reader errors of several kinds
        raise NotebookError(f"{path}: not a readable notebook ({one_line(exc)})") from exc


def parameters_cell(nb, path: Path) -> int:
    """Index of the one cell tagged ``parameters``."""
    found = [i for i, cell in enumerate(nb.cells) if PARAMETERS_TAG in cell.get("metadata", {}).get("tags", [])]
    if len(found) != 1:
        raise NotebookError(f"{path}: expected one cell tagged {PARAMETERS_TAG!r}, found {len(found)}")
    return found[0]


def notebook_parameters(nb, path: Path) -> dict[str, object]:
    """The defaults of the parameters cell: ``name -> value``, each ``name = literal`` (annotation allowed)."""
    source = nb.cells[parameters_cell(nb, path)].source
    try:
        tree = ast.parse(source)
    except SyntaxError as exc:
        raise NotebookError(f"{path}: parameters cell line {exc.lineno}: {exc.msg}") from exc
    defaults: dict[str, object] = {}
    for stmt in tree.body:
        target = None
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
            target = stmt.targets[0]
        elif isinstance(stmt, ast.AnnAssign):
            target = stmt.target
        if not isinstance(target, ast.Name) or stmt.value is None:
            raise NotebookError(f"{path}: parameters cell line {stmt.lineno}: expected `name = literal`")
        try:
            defaults[target.id] = ast.literal_eval(stmt.value)
        except ValueError as exc:
            raise NotebookError(f"{path}: parameters cell line {stmt.lineno}: {target.id} is not a literal") from exc
    return defaults


def parse_value(name: str, text: str, default: object, where: str) -> object:
    """A ``--param`` string as the type of the parameter's default."""
    if isinstance(default, bool):
        if text.lower() not in ("true", "false"):
            raise NotebookError(f"{where}: --param {name}={text}: expected true or false")
        return text.lower() == "true"
    for kind in (int, float):
        if isinstance(default, kind):
            try:
                return kind(text)
            except ValueError:
                raise NotebookError(f"{where}: --param {name}={text}: expected {kind.__name__}") from None
    if default is None or isinstance(default, str):
        return text
    raise NotebookError(f"{where}: --param {name}: a {type(default).__name__} parameter cannot be set from "
                        "the command line")


def check_value(name: str, value: object, default: object, where: str) -> object:
    """A value given from Python: of the default's type (an int where a float is expected is fine;
    a bool is no int here)."""
    if default is None:
        return value
    if isinstance(default, float) and type(value) is int:
        return float(value)
    if type(value) is not type(default):
        raise NotebookError(f"{where}: parameter {name}: expected {type(default).__name__}, got {value!r}")
    return value


def with_parameters(nb, parameters: dict[str, object], path: Path):
    """A copy of ``nb`` with ``parameters`` assigned in a cell after its parameters cell."""
    import nbformat  # optional: pip install 'lapp[notebooks]'

    defaults = notebook_parameters(nb, path)
    unknown = sorted(set(parameters) - set(defaults))
    if unknown:
        raise NotebookError(f"{path}: no parameter {', '.join(unknown)} (its parameters: {', '.join(defaults)})")
    values = {name: check_value(name, value, defaults[name], str(path)) for name, value in parameters.items()}
    nb = copy.deepcopy(nb)
    if values:
        cell = nbformat.v4.new_code_cell("# Parameters given to pipelines.notebooks\n"
                                         + "".join(f"{name} = {value!r}\n" for name, value in values.items()))
        cell.metadata["tags"] = [INJECTED_TAG]
        nb.cells.insert(parameters_cell(nb, path) + 1, cell)
    return nb


SOCKET_PATH_MAX = 103
"""Bytes a Unix socket's path may have: ``sun_path`` is 108 bytes on Linux and 104 on macOS, with its NUL."""
SOCKETS_PREFIX = "lapp-kernel-"
_LONGEST_SOCKET = f"/{SOCKETS_PREFIX}XXXXXXXX/kernel-99"
"""The longest socket path under a sockets folder (``mkdtemp``'s 8 letters; jupyter numbers ipc "ports" 1, 2, ...)."""


def sockets_base() -> str:
    """Where the kernel's private socket folder goes: the temporary folder (``TMPDIR``), or ``/tmp`` when that
    path is too long for a Unix socket (zmq then fails to connect, ``File name too long``)."""
    for base in dict.fromkeys([tempfile.gettempdir(), "/tmp"]):
        if len(os.fsencode(base + _LONGEST_SOCKET)) <= SOCKET_PATH_MAX and os.access(base, os.W_OK | os.X_OK):
            return base
    raise NotebookError(f"TMPDIR {tempfile.gettempdir()}: too long for the kernel's Unix sockets "
                        f"(at most {SOCKET_PATH_MAX - len(_LONGEST_SOCKET)} characters) and /tmp is not writable: "
                        "set TMPDIR to a shorter folder")


def this_python_kernel(sockets: Path):
    """A kernel manager that starts ``sys.executable``'s ipykernel, ignoring installed kernel specs
    (a user's ``python3`` spec may name another interpreter; CI's venv has none of its own).

    It talks to the kernel over Unix sockets in the folder ``sockets`` (an absolute path, short enough for
    a socket: ``sockets_base``; the kernel runs in another working folder), not TCP ports, so only this
    machine's user reaches it; the connection file goes there too, so nothing is left in Jupyter's runtime
    folder. The asynchronous manager: nbclient awaits it on one event loop, where the synchronous one runs
    each call on a helper thread's loop, which a failed start left waiting forever at exit.
    """
    # optional: pip install 'lapp[notebooks]'
    from jupyter_client import AsyncKernelManager
    from jupyter_client.kernelspec import KernelSpec, KernelSpecManager

    class ThisPython(KernelSpecManager):
        def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
            return KernelSpec(argv=[sys.executable, "-Xfrozen_modules=off", "-m", "ipykernel_launcher", "-f",
                                    "{connection_file}"], display_name=f"Python ({sys.executable})",
                              language="python", name=kernel_name)

    sockets = sockets.resolve()
    return AsyncKernelManager(kernel_name="python3", kernel_spec_manager=ThisPython(), transport="ipc",
                              ip=str(sockets / "kernel"), connection_file=str(sockets / "kernel.json"), log=KERNEL_LOG)


def kernel_env(notebook_dir: Path) -> dict[str, str]:
    """The kernel's environment: the caller's, ``KERNEL_ENV``'s defaults, this checkout on ``PYTHONPATH``.

    Less pytest's ``PYTEST_CURRENT_TEST``: ipykernel forwards what C code writes to descriptors 1 and 2
    (pybullet's banner, a library's warning) into the notebook except under pytest, and the tests must see
    the page a user gets."""
    env = {**KERNEL_ENV, **os.environ}
    env.pop("PYTEST_CURRENT_TEST", None)
    paths = [str(notebook_dir.resolve()), str(CHECKOUT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return env


def _failed_cell(nb) -> str:
    """Which cell raised what: ``cell K (first line) raised ename: evalue``, K counted from 1 in the
    notebook's file (the injected parameters cell is not counted)."""
    cells = [cell for cell in nb.cells if INJECTED_TAG not in cell.get("metadata", {}).get("tags", [])]
    for number, cell in enumerate(cells, 1):
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                first = next((line for line in cell.source.splitlines() if line.strip()), "")[:60]
                return f"cell {number} ({first}) raised {out.get('ename')}: {one_line(out.get('evalue', ''))}"
    return "a cell raised, and no output says which"


KERNEL_LOG = logging.getLogger("pipelines.notebooks.kernel")
"""The kernel manager's log: quiet while the kernel starts, whose failure is this stage's one line."""


def _kernel_start_errors() -> tuple[type[BaseException], ...]:
    """What starting a kernel raises when it cannot: zmq's errors (a socket path too long or not writable),
    a kernel that exits before it answers (``RuntimeError``), one that never answers (``TimeoutError``)."""
    import zmq  # optional: pip install 'lapp[notebooks]' (jupyter_client's transport)

    return zmq.ZMQError, OSError, RuntimeError, TimeoutError


@contextlib.contextmanager
def _quiet(logger: logging.Logger):
    """``logger`` says nothing inside: jupyter_client logs a failed start's traceback before raising it."""
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM stops the run as Ctrl-C does (``KeyboardInterrupt``), so the kernel is stopped on the way out
    (``asyncio.run`` cancels the run, whose ``finally`` stops it) instead of outliving the runner; nbclient
    handles both signals itself while a cell runs (it stops the kernel, and the run ends: ``Kernel died``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


async def _run_in_kernel(client, km, env: dict[str, str], cwd: Path, path: Path) -> None:
    """Start the kernel, run the notebook, and stop the kernel whatever happened (a failed start included:
    nbclient stops only a kernel it started, and only once it has started)."""
    try:
        try:
            with _quiet(km.log):
                await km.start_kernel(env=env, cwd=str(cwd), extra_arguments=client.extra_arguments)
        except _kernel_start_errors() as exc:
            raise NotebookError(f"{path}: the kernel did not start ({one_line(exc)})") from exc
        await client.async_execute()
    finally:
        if client.kc is not None:
            client.kc.stop_channels()
        if km.has_kernel:
            await km.shutdown_kernel(now=True)
        await km.cleanup_resources()


def execute(path: Path | str, parameters: dict[str, object] | None = None, cwd: Path | str | None = None,
            timeout: int = 600) -> ExecutedNotebook:
    """Run the notebook at ``path`` with ``parameters`` in a fresh kernel started in ``cwd``.

    The kernel runs on an event loop of its own (``asyncio.run``), closed when the notebook is done, and the
    kernel is stopped on every way out: a signal (SIGINT, SIGTERM) during a cell stops it and ends the run
    in one line; after it no handler of nbclient's is left to swallow the next signal."""
    # optional: pip install 'lapp[notebooks]'
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

    path = Path(path)
    parameters = dict(parameters or {})
    nb = with_parameters(read_notebook(path), parameters, path)
    cwd = Path(cwd or Path.cwd())
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=SOCKETS_PREFIX, dir=sockets_base()) as sockets:
        km = this_python_kernel(Path(sockets))
        client = NotebookClient(nb, km=km, timeout=timeout, allow_errors=False, shutdown_kernel="immediate")
        try:
            with _sigterm_as_interrupt():
                asyncio.run(_run_in_kernel(client, km, kernel_env(path.parent), cwd, path))
        except CellExecutionError as exc:
            raise NotebookError(f"{path}: {_failed_cell(nb)}") from exc
        except (CellTimeoutError, DeadKernelError) as exc:
            raise NotebookError(f"{path}: {one_line(exc)}") from exc
    return ExecutedNotebook(path=path, notebook=nb, parameters=parameters, seconds=time.perf_counter() - t0)


def to_html(executed: ExecutedNotebook) -> str:
    """The executed notebook as one HTML page (JupyterLab's look, no network fetches)."""
    # optional: pip install 'lapp[notebooks]' (nbconvert, and its jinja2)
    import jinja2
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(template_name="lab", template_file="lapp_offline.html.j2",
                            extra_loaders=[jinja2.DictLoader({"lapp_offline.html.j2": _OFFLINE_TEMPLATE})])
    body, _ = exporter.from_notebook_node(executed.notebook, resources={"metadata": {"name": executed.path.stem}})
    return body


def split_parameters(items: list[str], notebooks: list[Path]) -> dict[Path, dict[str, object]]:
    """``--param NAME=VALUE`` items -> the overrides of each notebook that declares ``NAME``."""
    defaults = {path: notebook_parameters(read_notebook(path), path) for path in notebooks}
    given: dict[Path, dict[str, object]] = {path: {} for path in notebooks}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.isidentifier():
            raise NotebookError(f"--param {item!r}: expected NAME=VALUE")
        takers = [path for path in notebooks if name in defaults[path]]
        if not takers:
            raise NotebookError(f"--param {name}: none of {', '.join(str(p) for p in notebooks)} has that parameter")
        for path in takers:
            given[path][name] = parse_value(name, text, defaults[path][name], str(path))
    return given


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipelines.notebooks", description=__doc__.split("\n\n")[0])
    parser.add_argument("notebooks", type=Path, nargs="+", help="the .ipynb files to run, in order")
    parser.add_argument("--out", type=Path, required=True, help="folder for the HTML pages (NAME.html)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override a parameter of every notebook that declares it (repeatable)")
    parser.add_argument("--timeout", type=int, default=600, help="seconds one cell may run (default 600)")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of an error")
    args = parser.parse_args(argv)
    setup_logging(timestamps=False)
    logging.getLogger("traitlets").setLevel(logging.WARNING)  # nbclient's per-notebook chatter
    for path in args.notebooks:
        if not path.is_file():
            raise NotebookError(f"{path}: no such notebook")
    given = split_parameters(args.param, args.notebooks)
    args.out.mkdir(parents=True, exist_ok=True)
    for path in args.notebooks:
        executed = execute(path, given[path], timeout=args.timeout)
        page = args.out / f"{path.stem}.html"
        write_text_atomic(page, to_html(executed))
        log.info("%s: %d figures in %.1f s -> %s", path, executed.figures, executed.seconds, page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
