"""Joint-state sampling benchmark: ms per scene and the share of states touching an object.

Target (dataset step at ~2 scenes/s per worker): <= 200 ms per scene on one core for
``sample_configurations``, and 25-60% of its states in contact with some object (``World``
ground truth), over many scenes.

Printed beside a baseline measured in the same run on the same scenes: ``n_states`` uniform
random configurations valid for planning (the same numpy checker), which is what the dataset
would hold without the planner. A second comparison times the two ways of finding goals: the
rejection from a uniform pool that ``sample_configurations`` uses, and pybullet IK towards the
same target points (random rest poses, then the same validity check).

    python benchmarks/joint_states.py [--scenes 30] [--planner rrtstar|rrtconnect]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import pybullet as pb

from lapp_sim.fast_collision import ArmCollisionModel
from lapp_sim.joint_states import ConfigurationSamplerConfig, _draw_goal, _Pool, object_centre, sample_configurations
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from lapp_sim.xarm7 import N_JOINTS, PLAN_LOWER, PLAN_UPPER


def uniform_baseline(spec, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniform configurations valid for planning (table and self), by rejection."""
    model = ArmCollisionModel.from_spec(spec)
    out = np.empty((0, N_JOINTS))
    while len(out) < n:
        q = rng.uniform(PLAN_LOWER, PLAN_UPPER, size=(2 * n, N_JOINTS))
        out = np.vstack([out, q[model.valid(q, PLAN_LOWER, PLAN_UPPER)]])
    return out[:n]


def goal_by_ik(world: World, model: ArmCollisionModel, point: np.ndarray, rng: np.random.Generator,
               radius: float, max_tries: int = 20) -> tuple[np.ndarray | None, int]:
    """A valid configuration with the flange within ``radius`` of ``point`` by pybullet IK."""
    c, robot = world.client, world.robot
    lower, upper = list(PLAN_LOWER), list(PLAN_UPPER)
    ranges = list(PLAN_UPPER - PLAN_LOWER)
    for tries in range(1, max_tries + 1):
        rest = rng.uniform(PLAN_LOWER, PLAN_UPPER)
        world.set_joints(rest)
        q = np.asarray(pb.calculateInverseKinematics(robot, N_JOINTS - 1, list(point), lowerLimits=lower,
                                                     upperLimits=upper, jointRanges=ranges, restPoses=list(rest),
                                                     maxNumIterations=50, physicsClientId=c))[:N_JOINTS]
        flange = model.frames(q[None])[0, N_JOINTS, :3, 3]
        if np.linalg.norm(flange - point) < radius and model.valid(q[None], PLAN_LOWER, PLAN_UPPER)[0]:
            return q, tries
    return None, max_tries


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--planner", choices=("rrtstar", "rrtconnect"), default="rrtstar")
    parser.add_argument("--seed", type=int, default=1000, help="first scene seed")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the target says

    cfg = ConfigurationSamplerConfig(planner=args.planner)
    sampler = SceneSampler(SamplerConfig())
    specs = [sampler.sample(args.seed + i) for i in range(args.scenes)]

    times, base_times, fractions, base_fractions, solved, plan_times = [], [], [], [], [], []
    pooled = pooled_n = 0
    for spec in specs:
        with World(spec) as world:
            if not times:
                sample_configurations(spec, np.random.default_rng(0), cfg, world=world)  # warm-up (imports)
            t0 = time.perf_counter()
            result = sample_configurations(spec, np.random.default_rng(spec.seed), cfg, world=world)
            times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            base = uniform_baseline(spec, np.random.default_rng(spec.seed), cfg.n_states)
            base_times.append(time.perf_counter() - t0)
            hit = world.query(result.q).object_collision.any(axis=1)
            fractions.append(hit.mean())
            pooled += int(hit.sum())
            pooled_n += len(hit)
            base_fractions.append(world.query(base).object_collision.any(axis=1).mean())
            solved.append(result.stats.plans_solved / max(result.stats.plans_attempted, 1))
            plan_times.append(result.stats.planning_time)

    ms = statistics.mean(times) * 1e3
    print(f"sample_configurations ({args.planner}, {cfg.n_states} states, {args.scenes} scenes, one core): "
          f"{ms:.0f} ms/scene mean, {statistics.median(times) * 1e3:.0f} median, "
          f"{max(times) * 1e3:.0f} max (target <= 200: {200 / ms:.2f}x headroom); "
          f"planning {statistics.mean(plan_times) * 1e3:.0f} ms, plans solved exactly {statistics.mean(solved):.0%}")
    f = np.asarray(fractions)
    print(f"  states touching an object: {f.mean():.1%} mean over scenes (pooled {pooled / pooled_n:.1%}; "
          f"p10 {np.percentile(f, 10):.0%}, p90 {np.percentile(f, 90):.0%}; target 25-60%)")
    print(f"baseline uniform valid configurations: {statistics.mean(base_times) * 1e3:.1f} ms/scene, "
          f"touching an object {np.mean(base_fractions):.1%}")

    # Goals: pool rejection (exactly as sample_configurations draws them) vs pybullet IK towards
    # target points drawn the same way.
    n_goals, pool_time, ik_time, ik_found, ik_tries = 5, 0.0, 0.0, 0, 0
    scenes = specs[: min(10, len(specs))]
    for spec in scenes:
        with World(spec) as world:
            model = ArmCollisionModel.from_spec(spec)
            targets = np.array([object_centre(o, g) for o, g in zip(spec.objects, world.geometries)])
            targets[:, 2] += cfg.goal_height
            rng = np.random.default_rng(spec.seed)
            t0 = time.perf_counter()
            pool = _Pool(model, rng, cfg.goal_pool_size)
            pool.grow()
            for _ in range(n_goals):
                _draw_goal(pool, targets, rng, cfg)
            pool_time += time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(n_goals):
                point = targets[int(rng.integers(len(targets)))] + rng.normal(0.0, cfg.goal_noise, 3)
                q, tries = goal_by_ik(world, model, point, rng, cfg.goal_radius)
                ik_found += q is not None
                ik_tries += tries
            ik_time += time.perf_counter() - t0
    total = n_goals * len(scenes)
    print(f"goals: pool rejection {pool_time / total * 1e3:.1f} ms/goal (pool FK included, all found); "
          f"pybullet IK {ik_time / total * 1e3:.1f} ms/goal, {ik_found / total:.0%} found "
          f"within 20 rest poses ({ik_tries / total:.1f} IK calls/goal)")


if __name__ == "__main__":
    main()
