"""``pipelines.notebooks`` where the kernel is fragile (issue 25): a long ``TMPDIR``, a kernel that cannot
start, a signal mid-cell, and pybullet's start-up banner.

The notebooks here are tiny (a parameters cell and a cell or two), so a kernel start is the cost of a test.
Every run is a real ``python -m pipelines.notebooks`` process under a timeout; its kernels are found by a
marker in their environment (the kernel inherits the runner's), so a kernel that outlived its runner is seen.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import nbformat
import pytest

from pipelines import notebooks as runner
from tests.support.paths import NOTEBOOKS, ROOT

RUN_TIMEOUT_S = 120
"""Far more than a tiny notebook needs; the old runner hung past any of it."""
MARKER = "LAPP_NOTEBOOK_TEST_MARKER"


def _notebook(path: Path, *cells: str) -> Path:
    nb = nbformat.v4.new_notebook()
    parameters = nbformat.v4.new_code_cell("x = 1")
    parameters.metadata["tags"] = ["parameters"]
    nb.cells = [parameters] + [nbformat.v4.new_code_cell(source) for source in cells]
    nbformat.write(nb, str(path))
    return path


def _long_tmpdir(tmp_path: Path) -> Path:
    """An existing folder whose path alone is longer than a Unix socket's (108 bytes)."""
    folder = tmp_path / ("t" * 60) / ("u" * 60)
    folder.mkdir(parents=True)
    assert len(str(folder)) > 120
    return folder


def _env(marker: str, **extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "DVC_NO_ANALYTICS": "1", "RERUN_ANALYTICS": "0",
            MARKER: marker, **extra}


def _processes_marked(marker: str) -> list[int]:
    """Processes (the runner's kernels) whose environment holds ``MARKER=marker``."""
    needle = f"{MARKER}={marker}".encode()
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if needle in (proc / "environ").read_bytes().split(b"\0"):
                found.append(int(proc.name))
        except OSError:  # gone, or not ours to read
            continue
    return found


def _no_kernel_left(marker: str, grace_s: float = 5.0) -> None:
    deadline = time.monotonic() + grace_s
    while _processes_marked(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _processes_marked(marker)
    for pid in left:  # the test's own leftovers, ended so they do not outlive it
        os.kill(pid, signal.SIGKILL)
    assert not left, f"kernel processes left behind: {left}"


def _run(command: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(command, check=False, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


@pytest.mark.slow  # starts a Jupyter kernel
def test_a_long_tmpdir_still_runs_the_notebook(tmp_path):
    notebook = _notebook(tmp_path / "tiny.ipynb", "print(x + 1)")
    marker = uuid.uuid4().hex
    done = _run([sys.executable, "-m", "pipelines.notebooks", str(notebook), "--out", str(tmp_path / "out")],
                _env(marker, TMPDIR=str(_long_tmpdir(tmp_path))))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "tiny.html").is_file()
    _no_kernel_left(marker)


@pytest.mark.slow  # starts a Jupyter kernel
def test_a_kernel_that_cannot_start_is_one_line_and_leaves_nothing(tmp_path):
    """The sockets forced under the long folder: zmq cannot connect (``File name too long``) after the kernel
    was launched. One line, exit 1, promptly, the kernel stopped and its folder gone."""
    notebook = _notebook(tmp_path / "tiny.ipynb", "print(x + 1)")
    long = _long_tmpdir(tmp_path)
    marker = uuid.uuid4().hex
    script = ("import sys; from pipelines import notebooks as n; n.sockets_base = lambda: sys.argv[1]; "
              "sys.exit(n.main(sys.argv[2:]))")
    done = _run([sys.executable, "-c", script, str(long), str(notebook), "--out", str(tmp_path / "out")],
                _env(marker, TMPDIR=str(long)))
    assert done.returncode == 1, done.stderr
    lines = [line for line in done.stderr.splitlines() if "MissingIDFieldWarning" not in line
             and not line.strip().startswith("_validate(")]
    assert len(lines) == 1 and lines[0].startswith(f"error: {notebook}: the kernel did not start"), done.stderr
    assert "File name too long" in lines[0]
    assert not (tmp_path / "out" / "tiny.html").exists()
    assert list(long.iterdir()) == [], "the kernel's socket folder was left behind"
    _no_kernel_left(marker)


@pytest.mark.slow  # starts a Jupyter kernel
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_mid_cell_ends_the_run_and_its_kernel(tmp_path, stop):
    notebook = _notebook(tmp_path / "sleepy.ipynb", "import time\nprint('started', flush=True)\ntime.sleep(300)")
    marker = uuid.uuid4().hex
    own_tmp = tmp_path / "tmp"
    own_tmp.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "pipelines.notebooks", str(notebook), "--out",
                             str(tmp_path / "out")], cwd=ROOT, env=_env(marker, TMPDIR=str(own_tmp)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while len(_processes_marked(marker)) < 2 and time.monotonic() < deadline:  # the runner and its kernel
            time.sleep(0.1)
        time.sleep(3.0)  # into the cell's sleep
        proc.send_signal(stop)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0, err
    assert not (tmp_path / "out" / "sleepy.html").exists()
    assert list(own_tmp.iterdir()) == [], "the kernel's socket folder was left behind"
    _no_kernel_left(marker)


def _helpers():
    spec = importlib.util.spec_from_file_location("_lapp_nb", NOTEBOOKS / "_lapp_nb.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _stderr_outputs(executed) -> list[str]:
    return [out.get("text", "") for cell in executed.notebook.cells if cell.cell_type == "code"
            for out in cell.get("outputs", []) if out.get("output_type") == "stream" and out.get("name") == "stderr"]


@pytest.mark.slow  # starts a Jupyter kernel
def test_the_simulator_prints_no_banner_into_the_page_and_real_errors_still_show(tmp_path, monkeypatch):
    """The notebooks' own order: ``_lapp_nb`` first, then the simulator (which imports pybullet). Outside
    pytest (``PYTEST_CURRENT_TEST`` unset) the kernel forwards C code's stderr, the banner included."""
    monkeypatch.setenv("PYTHONPATH", str(NOTEBOOKS))
    monkeypatch.delenv("PYTEST_CURRENT_TEST", raising=False)
    notebook = _notebook(tmp_path / "sim.ipynb", "import _lapp_nb as nb\nfrom lapp_sim.world import World",
                         "import sys\nprint('a real error', file=sys.stderr)")
    executed = runner.execute(notebook, cwd=ROOT, timeout=120)
    stderr = "".join(_stderr_outputs(executed))
    assert "pybullet build time" not in stderr
    assert "a real error" in stderr, "only the banner is held back"
    assert "pybullet build time" not in runner.to_html(executed)


@pytest.mark.slow  # starts a Jupyter kernel
def test_the_kernel_forwards_c_level_stderr_under_pytest_too(tmp_path):
    """What C code writes to descriptor 2 reaches the notebook, as in a user's run (ipykernel stops
    forwarding it when it sees pytest's ``PYTEST_CURRENT_TEST``), so the tests see the page users get."""
    notebook = _notebook(tmp_path / "fd.ipynb", "import os, time\nos.write(2, b'from C\\n')\ntime.sleep(0.5)")
    assert "from C" in "".join(_stderr_outputs(runner.execute(notebook, cwd=ROOT, timeout=120)))


def test_only_the_banner_line_is_dropped():
    helpers = _helpers()
    text = "pybullet build time: Jan 29 2025 23:17:20\nwarning: something real\n"
    assert helpers.without_banner(text) == "warning: something real\n"


def test_the_notebooks_import_their_helpers_before_the_simulator():
    """``_lapp_nb`` silences pybullet only if it is imported first (``import_pybullet_quietly``)."""
    for path in sorted(NOTEBOOKS.glob("*.ipynb")):
        lines = [line.strip() for cell in nbformat.read(str(path), as_version=4).cells if cell.cell_type == "code"
                 for line in cell.source.splitlines()]
        imports = [line for line in lines if line.startswith(("import ", "from "))]
        helpers = imports.index("import _lapp_nb as nb")
        simulator = [k for k, line in enumerate(imports) if line.split()[1].split(".")[0] in ("lapp_sim", "planning")]
        assert not simulator or helpers < min(simulator), f"{path.name}: imports the simulator before _lapp_nb"
