"""LAPP-TrajOpt: sequential convex optimisation with l1 penalties and a trust region.

Schulman et al. 2013, Algorithm 1, with the paper's hyperparameters (appendix table) as
defaults. The trajectory is ``n_waypoints`` joint configurations ``X`` (T x 7) with the start
and the goal fixed; the cost is the sum of squared steps ``sum_t |x_{t+1} - x_t|^2``; joint
limits and the per-step velocity bound ``|x_{t+1} - x_t| <= max_step`` are linear and kept as
hard constraints; the collision rows ``g(s) <= 0`` of the collision function (LACO:
``C(o, s, l) - 0.5``; ground truth: ``d_safe - dist(s)`` per forbidden body) and the arm's
self-clearance are penalised, ``mu * sum |g|^+``, and linearised at every convexification:

    g(s) ~ g(s_k) + dg/ds(s_k) . (s - s_k)

They are evaluated not only at the free waypoints but at ``substeps - 1`` interpolated states
inside every segment, ``s = (1 - a) x_t + a x_{t+1}``, which keeps the model linear in ``X``;
all of these states go to the collision function as one batch per iteration.

The convex subproblem (a second-order cone program for ECOS) is built once, with cvxpy
Parameters for everything that changes (the linearisation ``W0, W1, b``, the trust-region
centre and size, the penalty, the start and the goal), and is re-solved; it is DPP, so cvxpy
compiles it once and only re-maps parameter values. Subproblems are cached by shape and reused
across problems of the same size.

Algorithm (``mu`` penalty, ``s`` trust-box half-width on every joint of every waypoint)::

    for penalty iteration:            (at most penalty_iterations)
      for convexify iteration:        (at most convexify_iterations)
        linearise g at X_k (one batched collision call; reused from the accepted candidate)
        for trust iteration:          (at most trust_iterations)
          X = argmin model(X) s.t. hard constraints, |X - X_k| <= s
          evaluate g at X (one batched call); ratio = TrueImprove / ModelImprove
          if ratio > c: accept X, s *= tau+, break    else: s *= tau-
          if s < xtol: stop this penalty round
        stop convexifying if the model or the merit improves by < ftol or the step is < xtol
      if max g(X_k) <= ctol: converged
      else mu *= k, and the trust box is restored to at least min_trust_box
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from lapp_data.bounds import MAX_SOLVER_ITERATIONS, MAX_SQP_ITERATIONS, MAX_SUBSTEPS, MAX_WAYPOINTS
from lapp_data.specs import SpecError
from lapp_sim.xarm7 import JOINT_LOWER, JOINT_UPPER, N_JOINTS
from planning.collision import CollisionFunction
from planning.path import straight_line
from planning.robot import RobotModel
from planning.types import PlanResult

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrajOptConfig:
    """LAPP-TrajOpt settings; the defaults are the paper's (appendix, TrajOpt hyperparameters)."""

    n_waypoints: int = 10
    max_step: float = 0.4
    """Velocity bound: |x_{t+1} - x_t| <= max_step (rad) per joint and step."""
    mu0: float = 2.0
    """Initial penalty coefficient."""
    s0: float = 0.01
    """Initial trust-box half-width (rad)."""
    c: float = 0.75
    """Step acceptance: TrueImprove / ModelImprove > c."""
    tau_plus: float = 1.1
    tau_minus: float = 0.5
    k: float = 10.0
    """Penalty increase factor."""
    ftol: float = 1e-4
    xtol: float = 1e-4
    ctol: float = 0.01
    solver: str = "ECOS"
    penalty_iterations: int = 5
    convexify_iterations: int = 5
    trust_iterations: int = 2
    min_trust_box: float = 1e-4
    substeps: int = 4
    """Each segment is split into this many pieces; the states at the interior cuts are
    constrained too (1 = waypoints only)."""
    self_collision: bool = True
    """Penalise the arm's self-clearance (``planning.robot``) like the collision rows."""
    solver_max_iters: int = 100

    def __post_init__(self) -> None:
        if self.n_waypoints < 3:
            raise ValueError(f"TrajOptConfig.n_waypoints must be >= 3 (start, goal and a free one); got "
                             f"{self.n_waypoints}")
        if self.substeps < 1:
            raise ValueError(f"TrajOptConfig.substeps must be >= 1; got {self.substeps}")
        if not 0 < self.tau_minus < 1 < self.tau_plus:
            raise ValueError("TrajOptConfig: need 0 < tau_minus < 1 < tau_plus")
        for name in ("max_step", "mu0", "s0", "k", "min_trust_box"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrajOptConfig.{name} must be > 0; got {getattr(self, name)}")
        # before a subproblem is built: its variables and rows are sized by these, its loops count by them
        for name, bound in (("n_waypoints", MAX_WAYPOINTS), ("substeps", MAX_SUBSTEPS),
                            ("penalty_iterations", MAX_SQP_ITERATIONS), ("convexify_iterations", MAX_SQP_ITERATIONS),
                            ("trust_iterations", MAX_SQP_ITERATIONS), ("solver_max_iters", MAX_SOLVER_ITERATIONS)):
            bound.check(getattr(self, name), name, SpecError)


def state_layout(n_waypoints: int, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The constrained states: segment index ``t`` (S,) and fraction ``a`` (S,), ``s = (1-a) x_t + a x_{t+1}``.

    Every free waypoint (``a = 0``, ``t >= 1``) and ``substeps - 1`` states inside every segment;
    the fixed start and goal are not constrained (nothing can change them).
    """
    t_idx, frac = [], []
    for t in range(n_waypoints - 1):
        for j in range(substeps):
            if t == 0 and j == 0:
                continue
            t_idx.append(t)
            frac.append(j / substeps)
    return np.asarray(t_idx, dtype=np.int64), np.asarray(frac, dtype=np.float64)


class ConvexSubproblem:
    """The DPP convex subproblem of one trajectory shape, built once and re-solved.

    ``rows_t`` (m,) is the segment of each linearised row: row ``r`` models
    ``W0[r] . X[t_r] + W1[r] . X[t_r + 1] + b[r]``.
    """

    builds = 0
    """How many subproblems were ever built in this process (tests check the cache)."""

    def __init__(self, n_waypoints: int, rows_t: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 max_step: float):
        import cvxpy as cp  # heavy: cvxpy, only when LAPP-TrajOpt builds a subproblem

        T, m = n_waypoints, len(rows_t)
        self.shape = (T, m)
        self.X = cp.Variable((T, N_JOINTS), name="X")
        self.xk = cp.Parameter((T, N_JOINTS), name="x_k")
        self.trust = cp.Parameter(nonneg=True, name="trust")
        self.mu = cp.Parameter(nonneg=True, name="mu")
        self.start = cp.Parameter(N_JOINTS, name="start")
        self.goal = cp.Parameter(N_JOINTS, name="goal")
        self.W0 = cp.Parameter((m, N_JOINTS), name="W0")
        self.W1 = cp.Parameter((m, N_JOINTS), name="W1")
        self.b = cp.Parameter(m, name="b")
        X = self.X
        rows_t = np.asarray(rows_t, dtype=np.int64)
        linear = (cp.sum(cp.multiply(self.W0, X[rows_t]), axis=1)
                  + cp.sum(cp.multiply(self.W1, X[rows_t + 1]), axis=1) + self.b)
        steps = X[1:] - X[:-1]
        self.cost = cp.sum_squares(steps)
        # |g|^+ through a slack: mu * sum(pos(linear)) would multiply two parameter expressions (not DPP)
        self.slack = cp.Variable(m, nonneg=True, name="slack")
        self.objective = self.cost + self.mu * cp.sum(self.slack)
        constraints = [self.slack >= linear, X[0] == self.start, X[T - 1] == self.goal,
                       X >= np.broadcast_to(lower, (T, N_JOINTS)), X <= np.broadcast_to(upper, (T, N_JOINTS)),
                       steps <= max_step, steps >= -max_step,
                       X - self.xk <= self.trust, self.xk - X <= self.trust]
        self.problem = cp.Problem(cp.Minimize(self.objective), constraints)
        if not self.problem.is_dpp():  # pragma: no cover - a programming error, not an input error
            raise RuntimeError("ConvexSubproblem: the subproblem is not DPP; it would be recompiled per solve")
        self.n_solves = 0
        ConvexSubproblem.builds += 1

    def compile(self, solver: str) -> float:
        """Solve once with neutral parameters so that cvxpy's one-time DPP compilation happens now,
        not inside the first plan; returns the seconds it took."""
        t0 = time.perf_counter()
        T, m = self.shape
        self.W0.value = np.zeros((m, N_JOINTS))
        self.W1.value = np.zeros((m, N_JOINTS))
        self.b.value = -np.ones(m)
        self.xk.value = np.zeros((T, N_JOINTS))
        self.trust.value, self.mu.value = 1.0, 1.0
        self.start.value = self.goal.value = np.zeros(N_JOINTS)
        self.problem.solve(solver=solver)
        self.compile_time = time.perf_counter() - t0
        return self.compile_time

    def solve(self, solver: str, max_iters: int) -> tuple[np.ndarray | None, float, str]:
        """Solve with the current parameter values: (X or None, model value, status)."""
        import cvxpy as cp  # heavy: cvxpy, only when LAPP-TrajOpt solves

        self.n_solves += 1
        try:
            self.problem.solve(solver=solver, max_iters=max_iters, ignore_dpp=False)
        except cp.error.SolverError as exc:
            return None, np.inf, f"solver_error: {exc}"
        status = self.problem.status
        if status not in ("optimal", "optimal_inaccurate") or self.X.value is None:
            return None, np.inf, str(status)
        return np.array(self.X.value), float(self.problem.value), str(status)


_SUBPROBLEMS: dict[tuple, ConvexSubproblem] = {}


def subproblem_for(n_waypoints: int, rows_t: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   max_step: float, solver: str = "ECOS") -> ConvexSubproblem:
    """The cached subproblem of this shape (built and compiled on first use)."""
    key = (n_waypoints, tuple(int(t) for t in rows_t), tuple(np.round(lower, 9)), tuple(np.round(upper, 9)),
           float(max_step))
    sub = _SUBPROBLEMS.get(key)
    if sub is None:
        sub = _SUBPROBLEMS[key] = ConvexSubproblem(n_waypoints, rows_t, lower, upper, max_step)
        sub.compile(solver)
    return sub


@dataclass
class _Linearisation:
    values: np.ndarray  # S x K
    grads: np.ndarray  # S x K x 7


class TrajOpt:
    """LAPP-TrajOpt over one collision function (and the robot's self-clearance)."""

    name = "trajopt"

    def __init__(self, collision: CollisionFunction, robot: RobotModel | None = None,
                 config: TrajOptConfig | None = None):
        self.collision = collision
        self.config = config or TrajOptConfig()
        cfg = self.config
        if cfg.self_collision and robot is None:
            raise ValueError("TrajOpt: self_collision=True needs a RobotModel (planning.robot.RobotModel(spec))")
        self.robot = robot
        self.t_idx, self.frac = state_layout(cfg.n_waypoints, cfg.substeps)
        self.n_rows_per_state = collision.n_constraints + (1 if cfg.self_collision else 0)
        rows_t = np.repeat(self.t_idx, self.n_rows_per_state)
        self.lower, self.upper = JOINT_LOWER.copy(), JOINT_UPPER.copy()
        self.subproblem = subproblem_for(cfg.n_waypoints, rows_t, self.lower, self.upper, cfg.max_step, cfg.solver)
        self.evaluations = 0

    # -- pieces ------------------------------------------------------------------------------
    def states(self, X: np.ndarray) -> np.ndarray:
        """The constrained states of trajectory ``X`` (S x 7)."""
        a = self.frac[:, None]
        return (1.0 - a) * X[self.t_idx] + a * X[self.t_idx + 1]

    def evaluate(self, X: np.ndarray) -> _Linearisation:
        """Constraint values and gradients at every constrained state: one batched call."""
        self.evaluations += 1
        s = self.states(X)
        cv = self.collision.constraints(s)
        values, grads = cv.value, cv.grad
        if self.config.self_collision:
            sv, sg = self.robot.self_constraint(s)
            values = np.concatenate([values, sv[:, None]], axis=1)
            grads = np.concatenate([grads, sg[:, None, :]], axis=1)
        return _Linearisation(np.asarray(values, dtype=np.float64), np.asarray(grads, dtype=np.float64))

    @staticmethod
    def cost(X: np.ndarray) -> float:
        return float(np.sum(np.diff(X, axis=0) ** 2))

    def merit(self, X: np.ndarray, lin: _Linearisation, mu: float) -> float:
        return self.cost(X) + mu * float(np.maximum(lin.values, 0.0).sum())

    def _set_linearisation(self, X: np.ndarray, lin: _Linearisation) -> None:
        sub = self.subproblem
        k = self.n_rows_per_state
        a = np.repeat(self.frac, k)[:, None]
        t = np.repeat(self.t_idx, k)
        g = lin.grads.reshape(-1, N_JOINTS)
        w0, w1 = (1.0 - a) * g, a * g
        b = lin.values.reshape(-1) - np.einsum("rj,rj->r", w0, X[t]) - np.einsum("rj,rj->r", w1, X[t + 1])
        sub.W0.value, sub.W1.value, sub.b.value = w0, w1, b
        sub.xk.value = X

    # -- the algorithm -------------------------------------------------------------------------
    def plan(self, start: np.ndarray, goal: np.ndarray, init: np.ndarray | None = None) -> PlanResult:
        cfg = self.config
        sub = self.subproblem
        t_start = time.perf_counter()
        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        X = straight_line(start, goal, cfg.n_waypoints) if init is None else np.array(init, dtype=np.float64)
        if X.shape != (cfg.n_waypoints, N_JOINTS):
            raise ValueError(f"TrajOpt.plan: init must have shape ({cfg.n_waypoints}, {N_JOINTS}); got {X.shape}")
        X[0], X[-1] = start, goal
        X = np.clip(X, self.lower, self.upper)
        sub.start.value, sub.goal.value = start, goal
        mu, s = cfg.mu0, cfg.s0
        t0 = time.perf_counter()
        lin = self.evaluate(X)
        eval_time = time.perf_counter() - t0
        merit = self.merit(X, lin, mu)
        rows: list[dict] = []
        status = "penalty_limit"
        step = 0
        solve_total = 0.0
        for i_pen in range(cfg.penalty_iterations):
            for i_cvx in range(cfg.convexify_iterations):
                self._set_linearisation(X, lin)
                sub.mu.value = mu
                converged = False
                for i_tr in range(cfg.trust_iterations):
                    sub.trust.value = s
                    t0 = time.perf_counter()
                    X_new, model_value, solver_status = sub.solve(cfg.solver, cfg.solver_max_iters)
                    solve_time = time.perf_counter() - t0
                    solve_total += solve_time
                    row = dict(iteration=step, penalty_iteration=i_pen, convexify_iteration=i_cvx,
                               trust_iteration=i_tr, mu=mu, solve_time=solve_time, solver_status=solver_status)
                    step += 1
                    if X_new is None:
                        s *= cfg.tau_minus
                        row.update(accepted=False, ratio=float("nan"), merit=merit, model_merit=float("nan"),
                                   candidate_merit=float("nan"), trust_size=s, eval_time=0.0,
                                   **_violation(lin.values))
                        rows.append(row)
                        if s < cfg.xtol:
                            converged = True
                            break
                        continue
                    X_new[0], X_new[-1] = start, goal
                    model_improve = merit - model_value
                    t0 = time.perf_counter()
                    lin_new = self.evaluate(X_new)
                    eval_time = time.perf_counter() - t0
                    merit_new = self.merit(X_new, lin_new, mu)
                    true_improve = merit - merit_new
                    ratio = true_improve / model_improve if model_improve > 1e-12 else float("nan")
                    accepted = bool(model_improve > 1e-12 and ratio > cfg.c)
                    step_size = float(np.abs(X_new - X).max())
                    if accepted:
                        X, lin, merit = X_new, lin_new, merit_new
                        s *= cfg.tau_plus
                    else:
                        s *= cfg.tau_minus
                    row.update(accepted=accepted, ratio=ratio, merit=merit, model_merit=model_value,
                               candidate_merit=merit_new, true_improve=true_improve, model_improve=model_improve,
                               step_size=step_size, trust_size=s, eval_time=eval_time, **_violation(lin.values))
                    rows.append(row)
                    if model_improve < cfg.ftol or (accepted and (abs(true_improve) < cfg.ftol
                                                                  or step_size < cfg.xtol)):
                        converged = True
                        break
                    if accepted:
                        break
                    if s < cfg.xtol:
                        converged = True
                        break
                s = max(s, cfg.min_trust_box / cfg.tau_minus * 1.5)
                if converged:
                    break
            if float(lin.values.max(initial=-np.inf)) <= cfg.ctol:
                status = "converged"
                break
            mu *= cfg.k
            merit = self.merit(X, lin, mu)
        violation = _violation(lin.values)
        return PlanResult(path=X, status=status, solved=status == "converged",
                          plan_time=time.perf_counter() - t_start, iterations=rows,
                          info=dict(solves=len(rows), evaluations=self.evaluations, final_mu=mu, final_trust=s,
                                    solve_time=solve_total, cost=self.cost(X), **violation,
                                    config=asdict(cfg)))


def _violation(values: np.ndarray) -> dict:
    pos = np.maximum(values, 0.0)
    return dict(violation=float(pos.max(initial=0.0)), total_violation=float(pos.sum()))
