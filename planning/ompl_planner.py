"""An OMPL planner: RRTConnect or RRT* in joint space with a collision function as the validity checker.

RRTConnect by default, RRT* selectable. A state is valid when it is within the robot's planning
bounds (``planning.robot``: the joint limits, continuous joints folded to +-pi), the arm clears
itself and the collision function does not flag it (``collides``: LACO ``C >= 0.5``, ground
truth: penetration of a forbidden body, or closer than its ``margin``). A motion is checked as
one batch: every state ``motion_resolution`` rad apart along it goes to the collision function
in a single call.

Joint space, seeding, the stop condition and simplification are ``lapp_sim.ompl_space``'s, the
same as the dataset's configuration sampling: OMPL's seed generator is re-seeded (``ompl_seed``
of ``seed``) right before each planner is built, and planning stops after ``max_iterations``
planner iterations, never after a wall-clock budget. The same seed, start and goal give the same
path in any process, whatever was planned before; ``planning.solve`` seeds each problem from its
id, so a resumed run plans a problem exactly as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from lapp_data.bounds import MAX_PLAN_ITERATIONS
from lapp_data.specs import SpecError
from lapp_sim.ompl_space import OMPL_PLANNERS, OmplJointSpace, OmplPlannerName, ompl_seed, plan_path
from planning.collision import CollisionFunction
from planning.robot import RobotModel
from planning.types import PlanResult, check_field


@dataclass(frozen=True)
class OmplPlannerConfig:
    planner: OmplPlannerName = "rrtconnect"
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
    """OMPL's seed for every plan of this planner (any int; see ``lapp_sim.ompl_space.ompl_seed``)."""

    def __post_init__(self) -> None:
        check_field(self.planner in OMPL_PLANNERS, "planner", f"must be one of {', '.join(OMPL_PLANNERS)}",
                    self.planner)
        check_field(self.motion_resolution > 0, "motion_resolution", "must be > 0 (rad)", self.motion_resolution)
        for name in ("planner_range", "rrtstar_range"):
            check_field(getattr(self, name) >= 0, name, "must be >= 0 (rad; 0 = OMPL's default)", getattr(self, name))
        for name in ("max_iterations", "rrtstar_iterations"):
            check_field(getattr(self, name) >= 1, name, "must be >= 1", getattr(self, name))
        check_field(self.rrtstar_improve_iterations >= 0, "rrtstar_improve_iterations", "must be >= 0",
                    self.rrtstar_improve_iterations)
        check_field(0 <= self.goal_bias <= 1, "goal_bias", "must lie in [0, 1]", self.goal_bias)
        for name in ("max_iterations", "rrtstar_iterations", "rrtstar_improve_iterations"):  # a tree state each
            MAX_PLAN_ITERATIONS.check(getattr(self, name), name, SpecError)


class OmplPlanner:
    """OMPL over one collision function (see the module docstring)."""

    def __init__(self, collision: CollisionFunction, robot: RobotModel, config: OmplPlannerConfig | None = None):
        self.collision = collision
        self.robot = robot
        self.config = config or OmplPlannerConfig()
        self.name = self.config.planner
        self.joint_space = OmplJointSpace(robot.plan_lower, robot.plan_upper, self.config.motion_resolution, self.valid)

    @property
    def motion_checks(self) -> int:
        """Motions checked so far, over every plan of this planner."""
        return self.joint_space.motion_checks

    def valid(self, q: np.ndarray) -> np.ndarray:
        """Valid states (B bool): bounds, self-clearance, then the collision function (one batch)."""
        q = np.atleast_2d(q)
        ok = self.robot.within_limits(q, plan_bounds=True) & ~self.robot.self_collides(q)
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = ~self.collision.collides(q[idx])
        return ok

    def plan(self, start: np.ndarray, goal: np.ndarray, init: np.ndarray | None = None) -> PlanResult:
        """Plan ``start`` -> ``goal`` (``init`` is ignored: sampling needs no initial trajectory)."""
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
        rrtstar = cfg.planner == "rrtstar"
        budget = [cfg.rrtstar_iterations if rrtstar else cfg.max_iterations]

        def out_of_budget(iteration: int, planner) -> bool:
            # RRT* hands its path to the problem definition only when solve() returns: ask its best cost
            if (rrtstar and budget[0] > iteration + cfg.rrtstar_improve_iterations
                    and math.isfinite(planner.bestCost().value())):
                budget[0] = iteration + cfg.rrtstar_improve_iterations  # found: improve a while, then stop
            return iteration > budget[0]

        found = plan_path(self.joint_space, start, goal, planner=cfg.planner, seed=ompl_seed(cfg.seed),
                          planner_range=cfg.rrtstar_range if rrtstar else cfg.planner_range,
                          goal_bias=cfg.goal_bias, simplify=cfg.simplify, stop=out_of_budget)
        if found.waypoints is None:
            path, status = np.stack([start, goal]), "failed"
        else:
            path, status = found.waypoints, "exact" if found.exact else "approximate"
        if status == "exact":
            path[0], path[-1] = start, goal
        info.update(motion_checks=self.motion_checks - checks0, iterations=min(found.iterations, budget[0]),
                    waypoints=len(path))
        return PlanResult(path=path, status=status, solved=status == "exact", plan_time=time.perf_counter() - t0,
                          info=info)
