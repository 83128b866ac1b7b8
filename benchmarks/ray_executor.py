"""sim_render on Ray against the process pool, and the paper-scale dataset's projected time.

    python -m benchmarks.ray_executor [--scenes 60] [--workers 2] [--repeat 1]

(``-m``: Ray's workers import the stage by its package name.)

1. The same ``--scenes`` scenes of the default profile (``params.yaml``: its states per scene,
   frames and depth noise) rendered with the process pool and with Ray, ``--workers`` each, into
   temporary folders; the episodes must be byte-identical. Each run is the stage's ``main`` timed
   from the call to its return, so worker start-up and imports count for both. The local Ray
   instance is started first and timed on its own (``ray.init``: a one-off per run that a
   cluster, already up, does not pay), then the stage joins it. Printed: scenes/s of both and
   ``ratio`` = Ray / pool (the target: >= 0.85, within 15 %). ``--repeat`` alternates the two and
   keeps each one's fastest run.
2. Ray's own cost per task: ``pipelines.executor.map_jobs`` over ``--overhead-tasks`` jobs that do
   nothing, per task.
3. The per-scene cost at the paper's 40 states and 1 frame: ``--projection-scenes`` scenes rendered
   on Ray with ``--workers`` workers; the worker-seconds of a scene are the sum of its phases
   (``seconds_by_phase`` in the stage's run record ``sim_render.run.json``: sampling, world, render, configurations,
   labels, write), so they exclude start-up and include what two busy workers on two cores cost
   each other.
4. The projection for 5,000 scenes x 40 states x 1 frame on C cores:
   ``5000 x worker-seconds per scene / C + 5000 x Ray's cost per task + fixed start-up``, the
   fixed start-up being what run 1 took beyond its scenes' worker-seconds / C (imports, worker
   processes; for Ray plus ``ray.init``). Adding the per-task cost in full is pessimistic (the
   driver submits while workers render). Assumed: a cluster's cores are as fast as these and
   scenes scale linearly with cores (independent scenes, no shared state), and ``--out`` on a
   shared filesystem keeps up (about one episode file per scene).

Timings are valid only on an otherwise idle machine; the load average is printed first.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import yaml

PAPER_SCENES = 5000
PAPER_STATES = 40
PAPER_FRAMES = 1
CLUSTER_CORES = (2, 16)
TARGET_RATIO = 0.85
ROOT = Path(__file__).resolve().parents[1]


def profile() -> dict:
    """The default profile's sim settings (``params.yaml``)."""
    return yaml.safe_load((ROOT / "params.yaml").read_text())["sim"]


def render(out: Path, scenes: int, states: int, frames: int, depth_noise: str, executor: list[str]) -> dict:
    """One sim_render run; its summary plus ``wall`` (seconds from the call to its return)."""
    from pipelines import sim_render

    argv = ["--scenes", str(scenes), "--seed", "0", "--split", "train", "--states-per-scene", str(states),
            "--frames-per-scene", str(frames), "--depth-noise", depth_noise, "--out", str(out), *executor]
    start = time.perf_counter()
    code = sim_render.main(argv)
    wall = time.perf_counter() - start
    if code != 0:
        raise SystemExit(f"sim_render {' '.join(argv)} failed with exit code {code}")
    return {**json.loads((out / "sim_render.json").read_text()), **json.loads((out / "sim_render.run.json").read_text()),
            "wall": wall}


def worker_seconds_per_scene(summary: dict) -> float:
    return sum(summary["seconds_by_phase"].values()) / summary["scenes_rendered"]


def ray_task_overhead(executor_config, tasks: int) -> float:
    """Seconds per task of ``map_jobs`` on Ray for jobs that do nothing (``abs`` of an int)."""
    from pipelines.executor import map_jobs

    list(map_jobs(abs, range(8), executor_config, ordered=False, desc="warm-up", unit="task"))
    start = time.perf_counter()
    results = list(map_jobs(abs, range(tasks), executor_config, ordered=False, desc="no-op", unit="task"))
    seconds = time.perf_counter() - start
    assert sorted(results) == list(range(tasks))
    return seconds / tasks


def same_episodes(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.glob("*.mcap"))
    return names == sorted(p.name for p in b.glob("*.mcap")) and all(
        (a / n).read_bytes() == (b / n).read_bytes() for n in names)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--projection-scenes", type=int, default=40)
    parser.add_argument("--overhead-tasks", type=int, default=500)
    args = parser.parse_args(argv)
    os.environ.setdefault("TQDM_DISABLE", "1")
    from pipelines.executor import ExecutorConfig, start_ray

    sim = profile()
    states, frames, noise = sim["states_per_scene"], sim["frames_per_scene"], sim["depth_noise"]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores before the runs "
          "(valid timings need an idle machine)")
    print(f"default profile: {states} states/scene, {frames} frame(s), depth noise {noise}; "
          f"{args.scenes} scenes, {args.workers} workers each")
    config = ExecutorConfig("ray", workers=args.workers)
    pool_args = ["--workers", str(args.workers)]
    ray_args = ["--executor", "ray", "--workers", str(args.workers)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pool_runs, ray_runs = [], []
        ray_started = None
        for i in range(args.repeat):
            pool_runs.append(render(tmp / f"pool_{i}", args.scenes, states, frames, noise, pool_args))
            if ray_started is None:
                start = time.perf_counter()
                start_ray(config)
                ray_started = time.perf_counter() - start
            ray_runs.append(render(tmp / f"ray_{i}", args.scenes, states, frames, noise, ray_args))
        pool, ray = min(pool_runs, key=lambda r: r["wall"]), min(ray_runs, key=lambda r: r["wall"])
        identical = same_episodes(tmp / "pool_0", tmp / "ray_0")
        pool_rate, ray_rate = args.scenes / pool["wall"], args.scenes / ray["wall"]
        ratio = ray_rate / pool_rate
        print(f"pool: {pool_rate:.3f} scenes/s ({pool['wall']:.1f} s)")
        print(f"ray : {ray_rate:.3f} scenes/s ({ray['wall']:.1f} s; starting the local instance took "
              f"{ray_started:.1f} s more, {args.scenes / (ray['wall'] + ray_started):.3f} scenes/s with it)")
        print(f"ratio: {ratio:.3f} (Ray / pool; target >= {TARGET_RATIO}: {'met' if ratio >= TARGET_RATIO else 'NOT met'});"
              f" episodes byte-identical: {'yes' if identical else 'NO'}")

        per_task = ray_task_overhead(config, args.overhead_tasks)
        print(f"Ray cost per task (map_jobs, no-op jobs, {args.workers} CPUs): {1e3 * per_task:.2f} ms")
        paper = render(tmp / "paper_states", args.projection_scenes, PAPER_STATES, PAPER_FRAMES, noise, ray_args)
        per_scene = worker_seconds_per_scene(paper)
        print(f"per scene at {PAPER_STATES} states, {PAPER_FRAMES} frame: {per_scene:.3f} worker-seconds "
              f"({args.projection_scenes} scenes on {args.workers} workers; phases: " + ", ".join(
                  f"{k} {v / paper['scenes_rendered']:.3f}" for k, v in paper["seconds_by_phase"].items()) + ")")
        fixed = {name: max(0.0, run["wall"] - worker_seconds_per_scene(run) * args.scenes / args.workers)
                 for name, run in (("pool", pool), ("ray", ray))}
        fixed["ray"] += ray_started
        print(f"fixed start-up per run (run 1 beyond its scenes' worker-seconds / {args.workers}): "
              f"pool {fixed['pool']:.1f} s, ray {fixed['ray']:.1f} s (with ray.init)")
        print(f"projection, {PAPER_SCENES} scenes x {PAPER_STATES} states x {PAPER_FRAMES} frame "
              "(= scenes x worker-seconds / cores + scenes x Ray's cost per task + fixed start-up):")
        for cores in CLUSTER_CORES:
            compute = PAPER_SCENES * per_scene / cores
            ray_total = compute + PAPER_SCENES * per_task + fixed["ray"]
            line = f"  {cores:>2} cores, Ray : {ray_total / 60:.1f} min"
            if cores == args.workers:
                line += f"; pool: {(compute + fixed['pool']) / 60:.1f} min"
            print(line)
        print("  assumed: cluster cores as fast as these, linear scaling over independent scenes, a shared "
              "filesystem that keeps up with one episode file per scene")
    import ray as ray_module

    ray_module.shutdown()


if __name__ == "__main__":
    main()
