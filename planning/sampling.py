"""A sampling planner: OMPL in joint space with a collision function as the validity checker.

RRTConnect by default, RRT* selectable. A state is valid when it is within the planning bounds
(``lapp_sim.configurations.PLAN_LOWER/UPPER``: the limits, continuous joints folded to +-pi), the
arm clears itself (``planning.robot``) and the collision function does not flag it
(``collides``: LACO ``C >= 0.5``, ground truth: penetration of a forbidden body, or closer than
its ``margin``). A motion is checked as one batch: every state ``motion_resolution`` rad apart
along it goes to the collision function in a single call (OMPL's own per-state callbacks are
bypassed by a custom ``MotionValidator``, as in ``lapp_sim.configurations``).

Determinism follows ``lapp_sim.configurations``: OMPL's process-wide seed generator is re-seeded
(with a non-zero seed, ``ompl_seed``) right before each planner is built, and planning stops
after ``max_iterations`` planner iterations (counted by the termination condition), never after
a wall-clock budget. The same seed, start and goal give the same path in any process, whatever
was planned before; ``planning.runner`` seeds each problem from its id, so a resumed run plans
a problem exactly as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from lapp_sim.configurations import OmplJointSpace, ompl_log_level, ompl_state_to_array, seed_ompl
from planning.collision import CollisionFunction
from planning.robot import RobotModel
from planning.types import PlanResult, check_field

SAMPLING_PLANNERS = ("rrtconnect", "rrtstar")


@dataclass(frozen=True)
class SamplingConfig:
    planner: Literal["rrtconnect", "rrtstar"] = "rrtconnect"
    motion_resolution: float = 0.03
    """Joint-space distance (rad, Euclidean) between the states checked along a motion."""
    planner_range: float = 0.6
    """Longest tree extension (rad); 0 = OMPL's default."""
    max_iterations: int = 4000
    """RRTConnect stops at its first solution or after this many iterations."""
    rrtstar_iterations: int = 6000
    """RRT* gives up after this many iterations without a solution."""
    rrtstar_improve_iterations: int = 300
    """RRT* keeps improving its solution this many iterations after it first reaches the goal."""
    goal_bias: float = 0.2
    rrtstar_range: float = 0.2
    """RRT* extension length (rad): shorter than RRTConnect's, its one tree must creep up to goals near objects."""
    simplify: bool = True
    """Shortcut the solution with OMPL's ``PathSimplifier.reduceVertices`` (checked motions)."""
    seed: int = 0
    """OMPL's seed for every plan of this planner (any int; see ``ompl_seed``)."""

    def __post_init__(self) -> None:
        check_field(self.planner in SAMPLING_PLANNERS, "planner", f"must be one of {', '.join(SAMPLING_PLANNERS)}",
                    self.planner)
        check_field(self.motion_resolution > 0, "motion_resolution", "must be > 0 (rad)", self.motion_resolution)
        for name in ("planner_range", "rrtstar_range"):
            check_field(getattr(self, name) >= 0, name, "must be >= 0 (rad; 0 = OMPL's default)", getattr(self, name))
        for name in ("max_iterations", "rrtstar_iterations"):
            check_field(getattr(self, name) >= 1, name, "must be >= 1", getattr(self, name))
        check_field(self.rrtstar_improve_iterations >= 0, "rrtstar_improve_iterations", "must be >= 0",
                    self.rrtstar_improve_iterations)
        check_field(0 <= self.goal_bias <= 1, "goal_bias", "must lie in [0, 1]", self.goal_bias)


OMPL_SEED_RANGE = 2**31 - 1
"""OMPL seeds are positive 32-bit values; kept below 2^31 like ``lapp_sim.configurations``."""


def ompl_seed(seed: int) -> int:
    """A seed OMPL honours, from any int: ``1 + seed mod (2^31 - 1)``.

    ``ompl.util.RNG.setSeed(0)`` is no re-seeding at all once any OMPL RNG exists ("seed cannot
    be 0"; the process-wide seed generator just goes on), so a planner seeded with 0 drew
    different paths in every process and after every earlier plan. Never hand OMPL a 0.
    """
    return 1 + int(seed) % OMPL_SEED_RANGE


class SamplingPlanner:
    """OMPL over one collision function (see the module docstring)."""

    def __init__(self, collision: CollisionFunction, robot: RobotModel, config: SamplingConfig | None = None):
        self.collision = collision
        self.robot = robot
        self.config = config or SamplingConfig()
        self.name = self.config.planner
        self.motion_checks = 0
        self.state_checks = 0
        self.joint_space = OmplJointSpace(self, robot.plan_lower, robot.plan_upper, self.config.motion_resolution)
        self.si = self.joint_space.si

    # -- validity ----------------------------------------------------------------------------
    def valid(self, q: np.ndarray) -> np.ndarray:
        """Valid states (B bool): bounds, self-clearance, then the collision function (one batch)."""
        q = np.atleast_2d(q)
        ok = self.robot.within_limits(q, plan_bounds=True) & ~self.robot.self_collides(q)
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = ~self.collision.collides(q[idx])
        return ok

    def _state_valid(self, state) -> bool:
        self.state_checks += 1
        return bool(self.valid(ompl_state_to_array(state)[None])[0])

    def motion_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The straight motion ``a`` (valid) -> ``b``: states every ``motion_resolution``, ``b`` included,
        checked as one batch."""
        self.motion_checks += 1
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / self.config.motion_resolution))
        states = a + (b - a) * (np.arange(1, n + 1)[:, None] / n)
        return bool(self.valid(states).all())

    # -- planning ----------------------------------------------------------------------------
    def plan(self, start: np.ndarray, goal: np.ndarray, init: np.ndarray | None = None) -> PlanResult:
        """Plan ``start`` -> ``goal`` (``init`` is ignored: sampling needs no initial trajectory)."""
        from ompl import base as ob
        from ompl import geometric as og

        cfg = self.config
        t0 = time.perf_counter()
        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        info = dict(config=asdict(cfg))
        bad = [name for name, q in (("start", start), ("goal", goal)) if not self.valid(q[None])[0]]
        if bad:
            info.update(motion_checks=0, iterations=0)
            return PlanResult(path=np.stack([start, goal]), status="invalid_" + "_".join(bad), solved=False,
                              plan_time=time.perf_counter() - t0, info=info)
        checks0 = self.motion_checks
        with ompl_log_level("LOG_WARN"):
            seed_ompl(ompl_seed(cfg.seed))  # before the planner and everything it allocates
            pdef = self.joint_space.problem(start, goal)
            if cfg.planner == "rrtstar":
                planner = og.RRTstar(self.si)
                planner.setGoalBias(cfg.goal_bias)
                budget = [cfg.rrtstar_iterations]
            else:
                planner = og.RRTConnect(self.si)
                budget = [cfg.max_iterations]
            extension = cfg.rrtstar_range if cfg.planner == "rrtstar" else cfg.planner_range
            if extension > 0:
                planner.setRange(extension)
            planner.setProblemDefinition(pdef)
            planner.setup()
            used = [0]
            improve = cfg.rrtstar_improve_iterations

            def out_of_budget() -> bool:
                used[0] += 1
                # RRT* hands its path to the problem definition only when solve() returns: ask its best cost
                if (cfg.planner == "rrtstar" and budget[0] > used[0] + improve
                        and math.isfinite(planner.bestCost().value())):
                    budget[0] = used[0] + improve  # found: improve a while, then stop
                return used[0] > budget[0]

            planner.solve(ob.PlannerTerminationCondition(out_of_budget))
            exact = bool(pdef.hasExactSolution())
            if not pdef.hasSolution():
                path = np.stack([start, goal])
                status = "failed"
            else:
                solution = pdef.getSolutionPath()
                if cfg.simplify and solution.getStateCount() > 2:
                    og.PathSimplifier(self.si).reduceVertices(solution, solution.getStateCount())
                path = np.array([ompl_state_to_array(st) for st in solution.getStates()])
                status = "exact" if exact else "approximate"
            planner.clear()
        if status == "exact":
            path[0], path[-1] = start, goal
        info.update(motion_checks=self.motion_checks - checks0, iterations=min(used[0], budget[0]),
                    waypoints=len(path))
        return PlanResult(path=path, status=status, solved=status == "exact", plan_time=time.perf_counter() - t0,
                          info=info)
