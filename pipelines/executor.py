"""Where the data stages run their per-scene jobs: a local process pool (the default) or Ray.

Every data stage (``sim_render``, ``build_shards``, ``make_proxy_real``) is a map of one function
over independent jobs (one scene or one episode each), after a per-worker initializer has set the
worker's context. ``map_jobs`` is that map, once, for both executors:

- ``pool``: ``multiprocessing`` with the stage's start method (``spawn`` for rendering, ``fork``
  for reading episodes); one worker (or one job) runs in this process.
- ``ray``: one Ray task per job. Without ``--ray-address`` a local instance with ``--workers``
  CPUs is started (and shut down at the end); with one, the run joins that cluster and uses all
  its CPUs. The cluster's nodes need this package installed and ``--out`` on a shared filesystem:
  each task writes its own output there, as a pool worker does.

Both give the same results for the same jobs: a job's output depends only on the job and the
initializer's arguments, never on which worker ran it. ``ordered=True`` yields results in job
order (``build_shards`` buffers shards in that order); ``ordered=False`` as they finish.

A job that raises does not stop the run: the worker catches it and the map yields a
``TaskFailure`` with the job, the error line and the worker's own traceback text (for Ray also a
task lost with its worker), which the stage turns into its failure record. Ray's worker logs are
not forwarded to the terminal (``log_to_driver=False``), so that traceback is how a remote error
reaches the user. Ray is started with usage statistics and the dashboard off: nothing phones home.

Files keep the project's rule (``lapp_data.files``): a task writes under a name carrying its worker's
process id and renames when whole, so a Ray worker killed mid-write leaves only a leftover that the
next run removes once that process is gone. On a multi-node cluster the driver cannot see remote
process ids, so two runs into one folder at once are safe only with a local executor.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import multiprocessing as mp
import os
import socket
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from lapp_data.bounds import MAX_WORKERS
from lapp_data.cli import UserInputError
from pipelines.common import int_at_least

log = logging.getLogger("pipelines.executor")

EXECUTORS = ("pool", "ray")
RAY_INSTALL_HINT = "pip install 'lapp[ray]'"
RAY_IN_FLIGHT_PER_CPU = 4
"""Ray tasks submitted ahead per CPU: enough to keep every CPU busy while the driver collects
results in order, few enough that results (a build's rows) do not pile up in the object store."""


class ExecutorError(UserInputError):
    """An executor that cannot run: Ray missing, a bad ``--ray-address``; the message names the flag."""


@dataclass(frozen=True)
class ExecutorConfig:
    """Which executor runs a stage's jobs, and with how many workers.

    ``workers`` is the pool's size and the CPUs of a local Ray instance; a joined Ray cluster
    (``ray_address``) runs on all of its CPUs.
    """

    kind: str = "pool"
    workers: int = 1
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ExecutorError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {self.kind!r}")
        if self.workers < 1:
            raise ExecutorError(f"--workers: must be >= 1, got {self.workers}")
        MAX_WORKERS.check(self.workers, "--workers", ExecutorError)
        if self.ray_address is not None and self.kind != "ray":
            raise ExecutorError(f"--ray-address {self.ray_address}: needs --executor ray")


@dataclass(frozen=True)
class TaskFailure:
    """A job that raised (or, under Ray, was lost with its worker): what the stage reports."""

    job: Any
    error: str
    """``Type: message``, one line."""
    traceback: str
    """The worker's traceback text (for a lost Ray task, Ray's account of it)."""
    worker: str
    """``pid N on HOST`` of the worker that ran it, or ``ray`` when the task was lost."""

    def record(self, logger: logging.Logger, **where) -> dict:
        """Log the failure and return it as a stage's summary lists it: ``where`` (which scene: its
        ``index``, file, ``seed`` and ``scene_seed``), then the error and the worker's traceback."""
        logger.error("scene %d (seed %d, scene seed %d) failed in worker %s: %s\n%s", where["index"], where["seed"],
                     where["scene_seed"], self.worker, self.error, self.traceback.rstrip())
        return {**where, "reason": self.error, "worker": self.worker, "traceback": self.traceback}


def log_failures(logger: logging.Logger, failures: list[dict], file_key: str) -> None:
    """The run's closing error line: every failed scene's record (``TaskFailure.record``), one line each."""
    logger.error("%d scene(s) failed:\n%s", len(failures), "\n".join(
        f"  scene {f['index']} (seed {f['seed']}, scene seed {f['scene_seed']}) {f[file_key]}: {f['reason']}"
        for f in failures))


# --- arguments ----------------------------------------------------------------------------------

def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor`` and ``--ray-address``, the same for every data stage."""
    parser.add_argument("--workers", type=int_at_least(1, MAX_WORKERS), default=1,
                        help="worker processes (pool), or CPUs of the local Ray instance (default 1)")
    parser.add_argument("--executor", choices=EXECUTORS, default="pool",
                        help="pool: local processes (the default); ray: one Ray task per job "
                             f"(needs {RAY_INSTALL_HINT})")
    parser.add_argument("--ray-address", metavar="ADDR",
                        help="join this Ray cluster (e.g. auto, HOST:6379, ray://HOST:10001) instead of starting "
                             "a local instance; --out must be on a filesystem every node sees")


def executor_config(args: argparse.Namespace) -> ExecutorConfig:
    """The ``ExecutorConfig`` of parsed arguments, checked before any output is touched."""
    config = ExecutorConfig(args.executor, args.workers, args.ray_address)
    if config.kind == "ray":
        _import_ray()
        if config.ray_address is not None:
            _check_reachable(config.ray_address)
    return config


# --- running a job in a worker ------------------------------------------------------------------

def _guarded(fn: Callable, job) -> Any:
    """``fn(job)``, or the ``TaskFailure`` of what it raised (with this worker's traceback)."""
    try:
        return fn(job)
    except Exception as exc:  # noqa: BLE001 (one bad job must not stop the run: the stage reports it)
        return TaskFailure(job, _one_line(exc), traceback.format_exc(), f"pid {os.getpid()} on {socket.gethostname()}")


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".strip()
    return text.splitlines()[0] if text else type(exc).__name__


class _Call:
    """A picklable ``_guarded(fn, job)`` for pool workers."""

    def __init__(self, fn: Callable) -> None:
        self.fn = fn

    def __call__(self, job):
        return _guarded(self.fn, job)


def map_jobs(fn: Callable, jobs: Iterable, executor: ExecutorConfig, *, ordered: bool,
             initializer: Callable | None = None, initargs: tuple = (), desc: str, unit: str,
             start_method: str = "spawn", chunksize: int = 1) -> Iterator:
    """Yield ``fn(job)`` for every job (a ``TaskFailure`` for one that raised), with a progress bar.

    ``fn`` and ``initializer`` must be module-level functions (workers import them by name);
    ``initializer(*initargs)`` runs once in each worker before its first job. ``start_method``
    and ``chunksize`` apply to the pool only.
    """
    jobs = list(jobs)
    if executor.kind == "ray":
        results = _ray_map(fn, jobs, executor, ordered, initializer, initargs)
    else:
        results = _pool_map(fn, jobs, executor.workers, ordered, initializer, initargs, start_method, chunksize)
    try:
        yield from tqdm(results, total=len(jobs), desc=desc, unit=unit)
    finally:
        results.close()  # stops the workers when the caller gives up early


def _pool_map(fn, jobs, workers, ordered, initializer, initargs, start_method, chunksize) -> Iterator:
    if workers == 1 or len(jobs) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for job in jobs:
            yield _guarded(fn, job)
        return
    with mp.get_context(start_method).Pool(workers, initializer, initargs) as pool:
        mapper = pool.imap if ordered else pool.imap_unordered
        yield from mapper(_Call(fn), jobs, chunksize=chunksize)


# --- Ray ----------------------------------------------------------------------------------------

def _import_ray():
    """The ``ray`` module, or the one-line error saying how to install it."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # read when Ray starts: never report usage
    try:
        import ray  # optional: pip install 'lapp[ray]', only for --executor ray
    except ImportError as exc:
        raise ExecutorError(f"--executor ray: Ray is not installed ({exc}); {RAY_INSTALL_HINT}") from exc
    return ray


def start_ray(executor: ExecutorConfig) -> bool:
    """Connect to Ray as ``executor`` says; True when this call started it (so it shuts it down).

    An instance already running in this process (a notebook's, a test's) is used as it is.
    """
    ray = _import_ray()
    if ray.is_initialized():
        return False
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if executor.ray_address is None:
            ray.init(num_cpus=executor.workers, include_dashboard=False, **quiet)
        else:
            ray.init(address=executor.ray_address, **quiet)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = f"--ray-address {executor.ray_address}" if executor.ray_address else "--executor ray"
        raise ExecutorError(f"{where}: cannot start or join Ray ({_one_line(exc)})") from exc
    return True


def _importable(fn: Callable | None) -> Callable | None:
    """``fn`` as its module's importable name, also when that module runs as ``__main__``.

    Ray pickles a function of ``__main__`` by value, with private copies of the globals it uses:
    a stage's initializer and job function would then fill and read two different context
    dicts. ``python -m pipelines.sim_render`` knows its real name (``__spec__.name``).
    """
    if fn is None or getattr(fn, "__module__", None) != "__main__":
        return fn
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    if spec is None:
        raise ValueError(f"{fn.__qualname__}: a Ray job function must live in an importable module")
    return getattr(importlib.import_module(spec.name), fn.__qualname__)


def _check_reachable(address: str) -> None:
    """Fail at once when nothing listens at a ``HOST:PORT`` address (Ray itself retries for minutes).

    ``auto`` and other forms without a port are left to Ray.
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as exc:
        raise ExecutorError(f"--ray-address {address}: cannot connect ({exc.strerror or exc}); "
                            "is a Ray head node running there (ray start --head)?") from exc


_WORKER_CONTEXT: list = [None]
"""Which map's initializer last ran in this Ray worker process (workers are reused across maps)."""


def _ray_task(token: str, initializer, initargs: tuple, fn, job):
    if initializer is not None and _WORKER_CONTEXT[0] != token:
        initializer(*initargs)
        _WORKER_CONTEXT[0] = token
    return _guarded(fn, job)


def _ray_map(fn, jobs, executor, ordered, initializer, initargs) -> Iterator:
    ray = _import_ray()
    started = start_ray(executor)
    pending: deque = deque()
    fn, initializer = _importable(fn), _importable(initializer)
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        token = os.urandom(8).hex()
        shared = ray.put(initargs)  # once, not with every task
        cpus = executor.workers if started else int(ray.cluster_resources().get("CPU", executor.workers))
        window = RAY_IN_FLIGHT_PER_CPU * max(1, cpus)
        queue = iter(enumerate(jobs))

        def submit() -> bool:
            item = next(queue, None)
            if item is None:
                return False
            pending.append((item[1], task.remote(token, initializer, shared, fn, item[1])))
            return True

        while len(pending) < window and submit():
            pass
        while pending:
            if ordered:
                job, ref = pending.popleft()
            else:
                ready, _ = ray.wait([ref for _, ref in pending], num_returns=1)
                index = next(i for i, (_, ref) in enumerate(pending) if ref == ready[0])
                job, ref = pending[index]
                del pending[index]
            yield _ray_result(ray, ref, job)
            submit()
    finally:
        for _, ref in pending:
            ray.cancel(ref)  # the task sees KeyboardInterrupt: its writer removes its partial file
        if started:
            ray.shutdown()


def _ray_result(ray, ref, job):
    """The task's result, or a ``TaskFailure`` when Ray lost it (a worker that died, after retries)."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as exc:
        return TaskFailure(job, _one_line(exc), str(exc), "ray")
