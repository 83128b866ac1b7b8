"""The paper's real-robot case as a user plans it: a reach problem's goal as a user gives it, and the truth's verdict.

``planning.problems`` poses ``reach_1lang`` problems in a scene (a start and a tool-tip goal on either side
of one object, the straight path through it, the prompt naming it) as joint configurations in the scene's
world frame. A user of ``planning.plan`` gives a prompt in their own words and a tool-tip position in the
robot base frame instead; ``user_prompt`` and ``position_goal`` turn a problem into those. ``judge_plan``
is the scene's ground truth on what ``planning.plan`` returned (``planning.judge`` on the timed
trajectory, every sample densified), with what a user's goal adds: the tool tip where it was asked, every
sample within the scaled velocity and acceleration limits. ``planning.plan_frames`` (the DVC stage) and
``planning.example`` (the example's check) both judge this way.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lapp_sim.world import World
from planning.ik import DOWN
from planning.judge import JudgeConfig, judge
from planning.problems import Problem
from planning.robot import RobotModel
from planning.scene_plan import JointGoal, Plan, PositionGoal

TASK = "reach_1lang"
"""The paper's real-robot case: a reach whose straight path goes through the one object the prompt allows."""
USER_PROMPT = "you may touch the {}"
"""A problem's prompt (its object's name, ``planning.problems.naming_prompt``) as a user says it."""


def user_prompt(naming: str) -> str:
    return USER_PROMPT.format(naming)


def position_goal(problem: Problem) -> PositionGoal:
    """The problem's tool-tip goal (``info["tool_goal"]``, in the scene's world frame) in the robot base frame,
    the tool pointing down (as the problem's goal joints have it)."""
    world_from_base = problem.scene.robot.base_pose.matrix()
    tip = np.linalg.inv(world_from_base) @ np.append(np.asarray(problem.info["tool_goal"], dtype=np.float64), 1.0)
    axis = world_from_base[:3, :3].T @ DOWN
    return PositionGoal(tuple(tip[:3].tolist()), tuple(axis.tolist()))


def within_dynamics(result: Plan) -> bool:
    """Every sample of the plan's trajectory within its scaled velocity and acceleration limits."""
    traj = result.trajectory
    return bool((np.abs(traj.qd) <= traj.velocity_limit + 1e-9).all()
                and (np.abs(traj.qdd) <= traj.acceleration_limit + 1e-9).all())


def judge_plan(problem: Problem, result: Plan, world: World, goal: JointGoal | PositionGoal,
               tip_tolerance: float, config: JudgeConfig | None = None) -> dict:
    """The true scene's verdict on a plan of ``problem`` (the module docstring): ``success``, ``reason`` and
    what was measured. A plan without a trajectory fails with its own status."""
    verdict = dict(success=False, reason=result.reason, violation=False,
                   through_target=False, tip_error_m=None, within_dynamics=None)
    if not result.ok:
        return verdict
    reached = replace(problem, goal=np.asarray(result.goal, dtype=np.float64))
    truth = judge(reached, result.trajectory.q, world, config)
    verdict.update(reason=truth.reason, violation=truth.violation, through_target=truth.through_target,
                   within_dynamics=within_dynamics(result), success=truth.success)
    if isinstance(goal, PositionGoal):
        tip = RobotModel.in_base_frame().tool_tip(result.trajectory.q[-1])[0]
        verdict["tip_error_m"] = float(np.linalg.norm(tip - np.asarray(goal.position)))
        if verdict["success"] and not verdict["tip_error_m"] <= tip_tolerance:
            verdict.update(success=False, reason=f"the tool tip ends {verdict['tip_error_m'] * 1000:.1f} mm from "
                                                 f"the goal position (tolerance {tip_tolerance * 1000:g} mm)")
    if verdict["success"] and not verdict["within_dynamics"]:
        verdict.update(success=False, reason="a sample exceeds the scaled velocity or acceleration limits")
    return verdict


__all__ = ["TASK", "USER_PROMPT", "judge_plan", "position_goal", "user_prompt", "within_dynamics"]
