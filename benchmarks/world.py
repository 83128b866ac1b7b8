"""World benchmarks: ground-truth query throughput, scene build time, render time.

Targets (issue "Foundation"): labels (flags + distances) for 5 objects at >= 5,000
configurations/s on one core; a 224x224 render <= 100 ms; a scene build <= 200 ms.

Each figure is printed beside a baseline measured in the same process: the query against
the straightforward pybullet loop (one ``resetJointState`` per joint, one
``getClosestPoints`` per link and object with no distance cap), so the ratio shows what
the batched query buys.

    python benchmarks/world.py [--configs 4000] [--scenes 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import pybullet as pb

from lapp_sim.render import render
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import BASE_LINK, World
from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER


def naive_query(world: World, q: np.ndarray) -> np.ndarray:
    """The obvious loop: per joint resets, per link-object distance calls (far cap)."""
    c = world.client
    out = np.empty((len(q), len(world.objects)))
    for row, config in enumerate(q):
        for j, v in enumerate(config):
            pb.resetJointState(world.robot, j, float(v), physicsClientId=c)
        for col, body in enumerate(world.objects):
            best = np.inf
            for link in [BASE_LINK] + list(range(pb.getNumJoints(world.robot, physicsClientId=c))):
                for pt in pb.getClosestPoints(world.robot, body, 10.0, linkIndexA=link, physicsClientId=c):
                    best = min(best, pt[8])
            out[row, col] = best
    return out


def timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", type=int, default=4000)
    parser.add_argument("--scenes", type=int, default=5)
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the target says

    sampler = SceneSampler(SamplerConfig(min_objects=5, max_objects=5))
    specs = [sampler.sample(seed) for seed in range(args.scenes)]
    rng = np.random.default_rng(0)
    q = rng.uniform(np.maximum(JOINT_LOWER, -np.pi), np.minimum(JOINT_UPPER, np.pi), (args.configs, 7))

    build_times, rates, naive_rates, render_times = [], [], [], []
    for spec in specs:
        start = time.perf_counter()
        world = World(spec)
        build_times.append(time.perf_counter() - start)
        with world:
            world.query(q[:50])  # warm up
            rates.append(len(q) / min(timed(lambda: world.query(q), 2)))
            small = q[: max(len(q) // 20, 50)]
            naive_rates.append(len(small) / min(timed(lambda: naive_query(world, small), 1)))
            render(world)
            render_times.extend(timed(lambda: render(world), 5))

    rate, naive = statistics.median(rates), statistics.median(naive_rates)
    print(f"ground truth, 5 objects: {rate:,.0f} configs/s (target >= 5,000: {rate / 5000:.2f}x); "
          f"naive loop {naive:,.0f} configs/s; speed-up {rate / naive:.1f}x")
    build = statistics.median(build_times) * 1e3
    print(f"scene build: median {build:.0f} ms (target <= 200 ms: {200 / build:.2f}x headroom)")
    ms = statistics.median(render_times) * 1e3
    print(f"render 224x224: median {ms:.0f} ms (target <= 100 ms: {100 / ms:.2f}x headroom)")


if __name__ == "__main__":
    main()
