"""Inverse kinematics for task set-up: the tool tip at a point, the tool pointing along an axis.

Damped least squares on the batched numpy forward kinematics (``planning.robot``), with a
finite-difference Jacobian and a null-space pull towards a rest configuration, so solutions
seeded from nearby configurations stay on the same branch (short joint-space paths between them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lapp_sim.xarm7 import N_JOINTS
from planning.robot import RobotModel

DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class IKConfig:
    iterations: int = 150
    position_tolerance: float = 1e-3
    """m"""
    axis_tolerance_deg: float = 3.0
    damping: float = 0.02
    axis_weight: float = 0.3
    """Metres of position error one unit of axis error is worth."""
    rest_gain: float = 0.05
    max_step: float = 0.2
    """rad per iteration, largest joint change"""
    fd_step: float = 1e-5


def solve_ik(robot: RobotModel, target: np.ndarray, seed: np.ndarray, axis: np.ndarray = DOWN,
             rest: np.ndarray | None = None, config: IKConfig | None = None) -> tuple[np.ndarray, bool]:
    """A configuration with the tool tip at ``target`` and the tool along ``axis``: (q, converged)."""
    cfg = config or IKConfig()
    q = np.array(seed, dtype=np.float64)
    rest = q.copy() if rest is None else np.asarray(rest, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    eye = np.eye(N_JOINTS) * cfg.fd_step
    cos_tol = np.cos(np.radians(cfg.axis_tolerance_deg))
    w = cfg.axis_weight
    for _ in range(cfg.iterations):
        batch = np.vstack([q, q + eye])
        tips, axes = robot.tool_tip(batch), robot.tool_axis(batch)
        e_pos = target - tips[0]
        e_ax = axis - axes[0]
        if np.linalg.norm(e_pos) < cfg.position_tolerance and axes[0] @ axis > cos_tol:
            return q, bool(robot.within_limits(q)[0])
        J = np.vstack([(tips[1:] - tips[0]).T, w * (axes[1:] - axes[0]).T]) / cfg.fd_step  # 6 x 7
        e = np.concatenate([e_pos, w * e_ax])
        JJt = J @ J.T + cfg.damping ** 2 * np.eye(6)
        dq = J.T @ np.linalg.solve(JJt, e)
        J_pinv = J.T @ np.linalg.inv(JJt)
        dq += (np.eye(N_JOINTS) - J_pinv @ J) @ (cfg.rest_gain * (rest - q))
        big = np.abs(dq).max()
        if big > cfg.max_step:
            dq *= cfg.max_step / big
        q = np.clip(q + dq, robot.plan_lower, robot.plan_upper)
    tips, axes = robot.tool_tip(q), robot.tool_axis(q)
    ok = np.linalg.norm(target - tips[0]) < cfg.position_tolerance and axes[0] @ axis > cos_tol
    return q, bool(ok)


def ik_seeds(robot: RobotModel, first: list[np.ndarray], n_random: int, seed: int) -> np.ndarray:
    """IK seeds: ``first`` (e.g. the start, the capture and home configurations), then ``n_random``
    uniform within the planning bounds (a seeded stream, so the same call gives the same seeds)."""
    rng = np.random.default_rng(seed)
    rand = rng.uniform(robot.plan_lower, robot.plan_upper, size=(n_random, N_JOINTS))
    return np.vstack([np.atleast_2d(np.asarray(q, dtype=np.float64)) for q in first] + [rand])


def solve_ik_batch(robot: RobotModel, target: np.ndarray, seeds: np.ndarray, axis: np.ndarray = DOWN,
                   config: IKConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``solve_ik`` from every seed at once (each seed its own rest): (B x 7, B converged flags).

    The same iteration as ``solve_ik``, row by row, with one forward-kinematics call per iteration for
    all the seeds still running instead of one per seed: a position goal's 27 seeds cost about one."""
    cfg = config or IKConfig()
    q = np.array(np.atleast_2d(seeds), dtype=np.float64)
    rest = q.copy()
    target = np.asarray(target, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    steps = np.vstack([np.zeros(N_JOINTS), np.eye(N_JOINTS) * cfg.fd_step])  # 8 x 7: q, then q + h e_j
    cos_tol = np.cos(np.radians(cfg.axis_tolerance_deg))
    w = cfg.axis_weight
    converged = np.zeros(len(q), dtype=bool)
    running = np.arange(len(q))
    for _ in range(cfg.iterations):
        if running.size == 0:
            break
        batch = (q[running, None, :] + steps).reshape(-1, N_JOINTS)
        tips = robot.tool_tip(batch).reshape(len(running), len(steps), 3)
        axes = robot.tool_axis(batch).reshape(len(running), len(steps), 3)
        e_pos = target - tips[:, 0]
        e_ax = axis - axes[:, 0]
        done = (np.linalg.norm(e_pos, axis=1) < cfg.position_tolerance) & (axes[:, 0] @ axis > cos_tol)
        converged[running[done]] = True
        keep = ~done
        running, tips, axes, e_pos, e_ax = running[keep], tips[keep], axes[keep], e_pos[keep], e_ax[keep]
        if running.size == 0:
            break
        J = np.concatenate([(tips[:, 1:] - tips[:, :1]).transpose(0, 2, 1),
                            w * (axes[:, 1:] - axes[:, :1]).transpose(0, 2, 1)], axis=1) / cfg.fd_step  # b x 6 x 7
        e = np.concatenate([e_pos, w * e_ax], axis=1)
        Jt = J.transpose(0, 2, 1)
        JJt = J @ Jt + cfg.damping ** 2 * np.eye(6)
        dq = (Jt @ np.linalg.solve(JJt, e[:, :, None]))[:, :, 0]
        J_pinv = Jt @ np.linalg.inv(JJt)
        null = np.eye(N_JOINTS) - J_pinv @ J
        dq += (null @ (cfg.rest_gain * (rest[running] - q[running]))[:, :, None])[:, :, 0]
        big = np.abs(dq).max(axis=1)
        over = big > cfg.max_step
        dq[over] *= (cfg.max_step / big[over])[:, None]
        q[running] = np.clip(q[running] + dq, robot.plan_lower, robot.plan_upper)
    if running.size:  # out of iterations: converged only if the last step got there
        tips, axes = robot.tool_tip(q[running]), robot.tool_axis(q[running])
        converged[running] = (np.linalg.norm(target - tips, axis=1) < cfg.position_tolerance) & (axes @ axis > cos_tol)
    return q, converged & robot.within_limits(q)


def solve_ik_from_seeds(robot: RobotModel, target: np.ndarray, seeds: np.ndarray, axis: np.ndarray = DOWN,
                        config: IKConfig | None = None) -> np.ndarray:
    """Every distinct converged solution within the joint limits, one IK solve per seed (each seed its
    own rest; ``solve_ik_batch``), in seed order: K x 7 (K = 0 when none converged)."""
    found: list[np.ndarray] = []
    for q, ok in zip(*solve_ik_batch(robot, target, seeds, axis, config)):
        if ok and not any(np.abs(q - other).max() < 1e-3 for other in found):
            found.append(q)
    return np.asarray(found, dtype=np.float64).reshape(-1, N_JOINTS)
