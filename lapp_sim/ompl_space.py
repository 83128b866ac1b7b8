"""OMPL in the arm's joint space: everything data generation and planning take from OMPL, once.

``lapp_sim.joint_states`` plans paths through a scene to pick the dataset's joint states, and
``planning.ompl_planner`` plans a problem against a collision function. Both plan the same way:

- **Joint space**: ``ob.RealVectorStateSpace(7)`` within the bounds the caller gives (the
  xArm7's ``PLAN_LOWER``/``PLAN_UPPER``). Validity is a numpy batch function: a state is one
  row, and a motion is one batch of the states every ``motion_resolution`` rad along it
  (``motion_states``), checked by a custom ``MotionValidator`` instead of one OMPL callback
  per state.
- **Seeding**: OMPL's process-wide seed generator is re-seeded right before each planner is
  built (``seed_ompl``); every OMPL RNG created afterwards (the planner's, its state
  sampler's, its nearest-neighbour structure's, the path simplifier's) draws its seed from
  it. The same seed, start and goal give the same path in any process, whatever was planned
  before. ``RNG.setSeed(0)`` is no re-seeding at all once any OMPL RNG exists, so
  ``seed_ompl`` refuses seeds OMPL would ignore, and ``ompl_seed`` maps any int to one it
  honours.
- **Stop condition**: ``stop(iteration, planner)``, asked by the planner's own loop once per
  iteration (no checker thread: the condition has no period), so the count is as
  deterministic as the planner; or a wall-clock ``time_limit``, which is not.
- **Simplification**: OMPL's ``PathSimplifier.reduceVertices``, at most one motion check per
  waypoint (planner output rather than the tree's zig-zag).

This assumes no other thread uses OMPL meanwhile: the seed generator is process-global.
"""

from __future__ import annotations

import contextlib
import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lapp_sim.xarm7 import N_JOINTS

OMPL_PLANNERS = ("rrtconnect", "rrtstar")
OmplPlannerName = Literal["rrtconnect", "rrtstar"]

OMPL_SEED_RANGE = 2**31 - 1
"""OMPL seeds are positive 32-bit values; LAPP keeps them in ``1 .. 2^31 - 1``."""

BatchValidity = Callable[[np.ndarray], np.ndarray]
"""B x 7 joint states -> B bools (valid)."""
StopRule = Callable[[int, object], bool]
"""(iterations so far, including this one; the OMPL planner) -> stop now?"""


def ompl_seed(seed: int) -> int:
    """A seed OMPL honours, from any int: ``1 + seed mod (2^31 - 1)``, never 0."""
    return 1 + int(seed) % OMPL_SEED_RANGE


def seed_ompl(seed: int) -> None:
    """Re-seed OMPL's process-wide seed generator; RNGs created afterwards are deterministic.

    ``seed`` must lie in ``1 .. 2^31 - 1`` (``ompl_seed`` makes one from any int): OMPL ignores
    a 0 without failing, and the planner would then draw different paths in every process.
    OMPL logs an error once seeds were handed out ("changing seed now will not lead to
    deterministic sampling"): true of RNG objects that already exist, not of those each plan
    creates afterwards, so the message is silenced.
    """
    from ompl import util as ou  # heavy: ompl, only where a plan is made

    if not 1 <= seed <= OMPL_SEED_RANGE:
        raise ValueError(f"OMPL seed {seed}: must lie in 1..{OMPL_SEED_RANGE} (OMPL ignores 0; see ompl_seed)")
    with _ompl_log_level("LOG_NONE"):
        ou.RNG.setSeed(int(seed))


@contextlib.contextmanager
def _ompl_log_level(level_name: str):
    """OMPL logs every plan at INFO: quieter while we plan, restored afterwards."""
    from ompl import util as ou  # heavy: ompl, only where a plan is made

    previous = ou.getLogLevel()
    ou.setLogLevel(getattr(ou, level_name))
    try:
        yield
    finally:
        ou.setLogLevel(previous)


def ompl_state_to_array(state) -> np.ndarray:
    return np.array([state[i] for i in range(N_JOINTS)])


def motion_states(a: np.ndarray, b: np.ndarray, resolution: float) -> np.ndarray:
    """The states every ``resolution`` rad (Euclidean) along the straight motion ``a`` -> ``b``,
    ``a`` excluded (it is valid already) and ``b`` included: at least one."""
    n = max(1, math.ceil(float(np.linalg.norm(b - a)) / resolution))
    return a + (b - a) * (np.arange(1, n + 1)[:, None] / n)


class OmplJointSpace:
    """OMPL's 7-D joint space, its validity checks answered by numpy batch functions.

    ``valid`` checks OMPL's single states; ``motion_valid`` (default ``valid``) the states of a
    motion, all in one call (``motion_states``), counted in ``motion_checks``. OMPL keeps the
    checker and the validator alive from C++, out of sight of Python's garbage collector, so
    they hold this object weakly: a strong reference would leak every joint space.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, motion_resolution: float, valid: BatchValidity,
                 motion_valid: BatchValidity | None = None):
        from ompl import base as ob  # heavy: ompl, only where a plan is made

        self.valid = valid
        self.motion_valid = motion_valid or valid
        self.motion_resolution = motion_resolution
        self.motion_checks = 0
        space = ob.RealVectorStateSpace(N_JOINTS)
        bounds = ob.RealVectorBounds(N_JOINTS)
        for i in range(N_JOINTS):
            bounds.setLow(i, float(lower[i]))
            bounds.setHigh(i, float(upper[i]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        me = weakref.ref(self)
        si.setStateValidityChecker(lambda state: me()._state_valid(state))
        # The same resolution for anything that still checks motions OMPL's discrete way.
        si.setStateValidityCheckingResolution(motion_resolution / space.getMaximumExtent())

        class _BatchMotionValidator(ob.MotionValidator):
            def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 - OMPL's name
                return me()._motion_valid(ompl_state_to_array(s1), ompl_state_to_array(s2))

        self._validator = _BatchMotionValidator(si)
        si.setMotionValidator(self._validator)
        si.setup()
        self.space, self.si = space, si
        # Allocated once: the bindings free a State but not its values, so each leaks 56 bytes.
        self._start, self._goal = space.allocState(), space.allocState()

    def _state_valid(self, state) -> bool:
        return bool(self.valid(ompl_state_to_array(state)[None])[0])

    def _motion_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        self.motion_checks += 1
        return bool(self.motion_valid(motion_states(a, b, self.motion_resolution)).all())

    def problem(self, start: np.ndarray, goal: np.ndarray):
        """An ``ompl.base.ProblemDefinition`` from ``start`` to ``goal`` (7-vectors)."""
        from ompl import base as ob  # heavy: ompl, only where a plan is made

        pdef = ob.ProblemDefinition(self.si)
        for i in range(N_JOINTS):
            self._start[i] = float(start[i])
            self._goal[i] = float(goal[i])
        pdef.setStartAndGoalStates(self._start, self._goal)
        return pdef


@dataclass(frozen=True, eq=False)
class JointSpacePath:
    """What one OMPL plan found."""

    waypoints: np.ndarray | None
    """K x 7 solution path (simplified if asked), start first; None when there is none."""
    exact: bool
    """Whether it reaches the goal (otherwise it is OMPL's approximate path, or none)."""
    iterations: int
    """Times the stop rule was asked (0 with a ``time_limit``)."""


def plan_path(space: OmplJointSpace, start: np.ndarray, goal: np.ndarray, *, planner: OmplPlannerName, seed: int,
              planner_range: float, goal_bias: float, simplify: bool, stop: StopRule | None = None,
              time_limit: float | None = None) -> JointSpacePath:
    """One plan ``start`` -> ``goal`` in ``space`` with a fresh, freshly seeded OMPL planner.

    ``planner``: ``og.RRTConnect`` or ``og.RRTstar`` (``goal_bias`` applies to RRT* only);
    ``planner_range``: longest extension (rad), 0 = OMPL's choice. It stops when ``stop`` says
    so, or after ``time_limit`` seconds (give exactly one; see the module docstring).
    """
    # heavy: ompl, only where a plan is made
    from ompl import base as ob
    from ompl import geometric as og

    if (stop is None) == (time_limit is None):
        raise ValueError("plan_path: give exactly one of stop (deterministic) and time_limit (wall clock)")
    if planner not in OMPL_PLANNERS:
        raise ValueError(f"planner {planner!r}: expected one of {', '.join(OMPL_PLANNERS)}")
    with _ompl_log_level("LOG_WARN"):
        seed_ompl(seed)  # before the planner and everything it allocates
        pdef = space.problem(start, goal)
        if planner == "rrtstar":
            ompl_planner = og.RRTstar(space.si)
            ompl_planner.setGoalBias(goal_bias)
        else:
            ompl_planner = og.RRTConnect(space.si)
        if planner_range > 0:
            ompl_planner.setRange(planner_range)
        ompl_planner.setProblemDefinition(pdef)
        ompl_planner.setup()
        iterations = [0]
        if time_limit is not None:
            condition = ob.timedPlannerTerminationCondition(time_limit)
        else:
            def out_of_budget() -> bool:
                iterations[0] += 1
                return stop(iterations[0], ompl_planner)

            condition = ob.PlannerTerminationCondition(out_of_budget)
        ompl_planner.solve(condition)
        exact = bool(pdef.hasExactSolution())
        waypoints = None
        if pdef.hasSolution():
            path = pdef.getSolutionPath()
            if simplify and path.getStateCount() > 2:
                # Its RNG is created after the re-seeding above: as deterministic as the planner.
                og.PathSimplifier(space.si).reduceVertices(path, path.getStateCount())
            waypoints = np.array([ompl_state_to_array(st) for st in path.getStates()])
        ompl_planner.clear()
    return JointSpacePath(waypoints=waypoints, exact=exact, iterations=iterations[0])
