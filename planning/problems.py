"""Tasks and seeded problem generation.

Tasks (paper section 4.5):

- ``reach_nolang``: reach a goal configuration avoiding every object (empty prompt);
- ``reach_1lang``: the same, where the one object blocking the direct path is allowed by the
  prompt (which names it: its category, with its colour where the category repeats);
- ``push_1lang``: push an object forward; the prompt names it (contact is desired), the
  trajectory is initialised through it, and success is judged by a physics run;
- ``push_seen_class`` / ``push_held_out_class``: ``push_1lang`` whose target is drawn among the
  scene's objects of a class the models trained on (``lapp_sim.catalog`` split other than
  ``held_out``: seen instances and unseen instances of seen classes) / of a held-out class, so the
  two are reported apart: a LACO that cannot ground a held-out class's name fails (or, with
  ``planning.unknown_names``, refuses) there alone, and the seen-class figure is the paper's push;
- ``reach_1lang_wrong`` (a control, not in the paper): ``reach_1lang``'s problem with a prompt
  that names another object of the scene, so the blocking object is forbidden: the planner must
  go around it or report failure. A planner (or a LACO) that ignores the prompt, or passes through
  whatever blocks it, fails here while it succeeds on ``reach_1lang``.

Every problem is blocked: the straight joint-space path from start to goal penetrates an object
(``min_penetration`` deep at least), and for ``reach_1lang`` exactly one object, the one the
prompt names, while every other object stays untouched. ``reach_1lang_wrong`` draws exactly
``reach_1lang``'s geometry (the same random stream: problem ``i`` of both is the same scene, start
and goal) and keeps it only when another object of the scene can be named alone; its prompt names
one of those, drawn from the task's own stream. Start and goal are valid: within the
joint limits, free of self-collision, ``clearance`` away from every object (the tool is in no
object) and from the table.

Construction: pick a target object; put tool-tip points on either side of it (reach: at
``reach_height`` of its height, ``reach_gap`` beyond its footprint, in a random horizontal
direction; push: ``push_height`` above the table, behind the object along the radial push
direction and ``push_travel`` past its back face); solve IK for the tool pointing down (the
goal seeded from the start, so the two lie on one branch); check as above. Push problems also
need a free lane ahead of the object and, with ``verify_push``, a physics run of the initial
trajectory that pushes the object ``success_push`` forward.

Scenes come from ``planning.scenes.ProblemScenes`` (a dataset's test scenes, or fresh held-out
class scenes). Problem ``i`` of a task and seed is a pure function of (task, seed, i) and the
scene list.
"""

from __future__ import annotations

import json
import logging
import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from lapp_data.scene import Pose, SceneSpec
from lapp_sim.catalog import get_category
from lapp_sim.scene_sampler import SamplerConfig
from lapp_sim.xarm7 import HOME, TOOL_RADIUS
from planning.collision import GroundTruthCollision, GroundTruthConfig, allowed_for_prompt
from planning.ik import DOWN, IKConfig, solve_ik
from planning.path import densify, straight_line
from planning.physics import PhysicsConfig, execute_path
from planning.robot import RobotModel
from planning.scenes import ProblemScenes

log = logging.getLogger(__name__)

TASKS = ("reach_nolang", "reach_1lang", "push_1lang", "reach_1lang_wrong", "push_seen_class", "push_held_out_class")
"""Appended, never reordered: a task's index seeds its problems."""
TASK_SUMMARIES = {
    "reach_nolang": "reach with no object allowed",
    "reach_1lang": "reach where the prompt allows one object",
    "push_1lang": "push the one allowed object",
    "reach_1lang_wrong": "reach_1lang with a prompt naming another object (a control)",
    "push_seen_class": "push_1lang, the target of a class the models trained on",
    "push_held_out_class": "push_1lang, the target of a held-out class",
}
"""Each task in a few words (the CLIs' help), in ``TASKS`` order."""
PUSH_TASKS = ("push_1lang", "push_seen_class", "push_held_out_class")
"""The tasks whose goal is a push (planned through the target, judged by a physics run)."""
TARGET_CLASSES = {"push_seen_class": False, "push_held_out_class": True}
"""Tasks whose target is drawn among one group of classes: whether that is the held-out classes."""
GEOMETRY_TASK = {"reach_1lang_wrong": "reach_1lang"}
"""Tasks that draw another task's problems (scene, start, goal) and change only the prompt."""


class ProblemGenerationError(RuntimeError):
    """No valid problem could be made within the attempt budget."""


@dataclass(frozen=True)
class ProblemConfig:
    n_waypoints: int = 10
    """Waypoints of the initial trajectory (LAPP-TrajOpt's ``n_waypoints``)."""
    max_step: float = 0.4
    """The planner's velocity bound; the straight start-goal path must respect it with room to spare."""
    step_slack: float = 0.6
    """The start-goal difference of any joint is at most this share of ``(n_waypoints-1) * max_step``."""
    clearance: float = 0.03
    """Start and goal keep this far (m) from every object and from the table (push: from all but the target)."""
    min_penetration: float = 0.03
    """The straight path must penetrate its blocking object at least this deep (m)."""
    check_step: float = 0.02
    """Joint spacing (rad) of the dense checks during generation."""
    reach_height: tuple[float, float] = (0.3, 0.7)
    """Reach: tool-tip height range as a fraction of the target's height."""
    reach_min_height: float = 0.04
    reach_gap: tuple[float, float] = (0.03, 0.07)
    """Reach: gap (m) between the tool and the target's footprint at the start and at the goal."""
    reach_radius: tuple[float, float] = (0.22, 0.72)
    """Tool-tip points must lie this far from the robot base, horizontally (m)."""
    push_height: float = 0.035
    """Push: tool-tip height above the table (m): above ``d_safe`` so the table stays free."""
    push_gap: float = 0.03
    """Push: gap (m) between the tool and the target's back face at the start."""
    push_travel: float = 0.09
    """Push: how far (m) the tool's front travels past the target's initial back face."""
    push_max_angle_deg: float = 20.0
    """Push: direction = radial (away from the base) rotated by up to this much."""
    push_min_height: float = 0.045
    push_max_footprint: float = 0.09
    push_lane_clearance: float = 0.04
    """Push: other objects keep this far (m) from the target's swept footprint."""
    verify_push: bool = True
    """Push: keep only problems whose initial trajectory pushes the target ``success_push`` in physics."""
    success_push: float = 0.05
    verify_margin: float = 0.01
    """The initial push must beat ``success_push`` by this much (m): problems solvable with room to spare."""
    attempts_per_scene: int = 12
    max_scenes_per_problem: int = 40


@dataclass
class Problem:
    problem_id: str
    task: str
    seed: int
    scene_id: str
    scene: SceneSpec
    prompt: str
    allowed: tuple[int, ...]
    start: np.ndarray
    goal: np.ndarray
    init: np.ndarray
    """The initial trajectory (n_waypoints x 7): the straight joint path, or for push the IK path
    of the tool through the target."""
    target: int
    """The blocking object (reach) or the object to push."""
    push_direction: tuple[float, float, float] | None = None
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dict(problem_id=self.problem_id, task=self.task, seed=self.seed, scene_id=self.scene_id,
                    scene=self.scene.to_dict(), prompt=self.prompt, allowed=list(self.allowed),
                    start=self.start.tolist(), goal=self.goal.tolist(), init=self.init.tolist(), target=self.target,
                    push_direction=None if self.push_direction is None else list(self.push_direction),
                    info=self.info)

    @staticmethod
    def from_dict(d: dict) -> Problem:
        return Problem(problem_id=d["problem_id"], task=d["task"], seed=int(d["seed"]), scene_id=d["scene_id"],
                       scene=SceneSpec.from_dict(d["scene"]), prompt=d["prompt"], allowed=tuple(d["allowed"]),
                       start=np.asarray(d["start"]), goal=np.asarray(d["goal"]), init=np.asarray(d["init"]),
                       target=int(d["target"]),
                       push_direction=None if d.get("push_direction") is None else tuple(d["push_direction"]),
                       info=d.get("info", {}))


# -- geometry of scene objects ------------------------------------------------------------------

@dataclass(frozen=True)
class _ObjectShape:
    centre: np.ndarray  # footprint centre on the table (3,)
    height: float
    footprint: float  # radius of the origin-centred enclosing circle
    vertices: np.ndarray  # world vertices V x 3


def _object_shapes(gt: GroundTruthCollision) -> list[_ObjectShape]:
    out = []
    for obj, geom in zip(gt.spec.objects, gt.world.geometries):
        mesh = geom.to_trimesh()
        t = Pose(obj.pose.position, obj.pose.orientation).matrix()
        v = mesh.vertices @ t[:3, :3].T + t[:3, 3]
        out.append(_ObjectShape(centre=np.asarray(obj.pose.position, dtype=np.float64),
                                height=float(v[:, 2].max() - obj.pose.position[2]),
                                footprint=float(geom.footprint_radius()), vertices=v))
    return out


def sampled_scenes(task: str | None) -> SamplerConfig | None:
    """Fresh scenes for a task without a dataset: held-out-class scenes (``ProblemScenes``' default), but
    training-class scenes for ``push_seen_class``, which held-out-class scenes could never serve."""
    if TARGET_CLASSES.get(task) is False:
        return SamplerConfig(category_split="train", split_name="train")
    return None


def is_held_out_class(category: str) -> bool:
    """Whether ``category`` is a held-out class (``lapp_sim.catalog`` split ``held_out``); a name the
    catalog does not know (a user's own object) counts as held out: no default model trained on it."""
    try:
        return get_category(category).split == "held_out"
    except ValueError:
        return True


def naming_prompt(spec: SceneSpec, index: int) -> str | None:
    """A prompt that allows exactly object ``index`` (category, or colour + category), or None."""
    obj = spec.objects[index]
    for prompt in (obj.category, f"{obj.colour} {obj.category}"):
        if allowed_for_prompt(spec, prompt) == (index,):
            return prompt
    return None


def _stable_seed(*parts) -> int:
    return zlib.crc32(json.dumps([str(p) for p in parts]).encode()) & 0x7FFFFFFF


def problem_id(task: str, seed: int, index: int) -> str:
    """The id of problem ``index`` of ``task`` under ``seed`` (also the name of its recording)."""
    return f"{task}-s{seed}-{index:04d}"


# -- the generator ------------------------------------------------------------------------------

class ProblemGenerator:
    """Seeded problems of one task (see the module docstring)."""

    def __init__(self, task: str, seed: int = 0, scenes: ProblemScenes | None = None,
                 config: ProblemConfig | None = None, gt_config: GroundTruthConfig | None = None,
                 ik_config: IKConfig | None = None, physics_config=None):
        if task not in TASKS:
            raise ValueError(f"task {task!r}: expected one of {', '.join(TASKS)}")
        self.task = task
        self.seed = int(seed)
        self.scenes = scenes or ProblemScenes(sampler_config=sampled_scenes(task))
        self.config = config or ProblemConfig()
        self.gt_config = gt_config or GroundTruthConfig()
        self.ik_config = ik_config or IKConfig()
        self.physics_config = physics_config
        self.stats = dict(scenes=0, attempts=0, rejected={})
        self._eligible: list[int] | None = None
        self._prompt_rng: np.random.Generator | None = None
        """The wrong-prompt control's draw of the object its prompt names: the task's own stream per
        problem, apart from the geometry's (``problem`` sets it)."""

    def _reject(self, why: str) -> None:
        self.stats["rejected"][why] = self.stats["rejected"].get(why, 0) + 1

    def problems(self, n: int) -> Iterator[Problem]:
        for i in range(n):
            yield self.problem(i)

    def problem(self, index: int) -> Problem:
        cfg = self.config
        geometry = GEOMETRY_TASK.get(self.task, self.task)
        rng = np.random.default_rng([self.seed, TASKS.index(geometry), index])
        self._prompt_rng = np.random.default_rng([self.seed, TASKS.index(self.task), index])
        keys = self._eligible_keys()
        n_scenes = len(self.scenes) if keys is None else len(keys)
        offset = int(rng.integers(0, n_scenes)) if self.scenes.scenes is not None else None
        for k in range(cfg.max_scenes_per_problem):
            if offset is not None:
                key = offset + k if keys is None else keys[(offset + k) % len(keys)]
            else:
                key = _stable_seed("planning", geometry, self.seed, index, k)
            scene_id, spec = self.scenes.get(key)
            self.stats["scenes"] += 1
            problem = self._from_scene(scene_id, spec, rng, index)
            if problem is not None:
                return problem
        raise ProblemGenerationError(f"task {self.task}, seed {self.seed}, problem {index}: no valid problem in "
                                     f"{cfg.max_scenes_per_problem} scenes (rejections: {self.stats['rejected']})")

    def _eligible_keys(self) -> list[int] | None:
        """For a task whose target is of one group of classes, on a dataset's scene list: the places of the
        scenes holding such an object (a list ordered by render split may hold none of them for many
        scenes in a row, which a window of ``max_scenes_per_problem`` scenes from a random place would
        miss); None for every other task and for sampled scenes."""
        if self.task not in TARGET_CLASSES or self.scenes.scenes is None:
            return None
        if self._eligible is None:
            wanted = TARGET_CLASSES[self.task]
            self._eligible = [i for i, (_, spec) in enumerate(self.scenes.scenes)
                              if isinstance(spec, SceneSpec)
                              and any(is_held_out_class(o.category) == wanted for o in spec.objects)]
            if not self._eligible:
                raise ProblemGenerationError(f"task {self.task}: none of the {len(self.scenes)} scenes has an object "
                                             f"of {'a held-out' if wanted else 'a seen'} class")
        return self._eligible

    def _from_scene(self, scene_id: str, spec: SceneSpec, rng: np.random.Generator, index: int) -> Problem | None:
        if not spec.objects:
            self._reject("empty scene")
            return None
        with GroundTruthCollision(spec, allowed=(), config=self.gt_config) as gt:
            robot = RobotModel(spec)
            shapes = _object_shapes(gt)
            for _ in range(self.config.attempts_per_scene):
                self.stats["attempts"] += 1
                if self.task in TARGET_CLASSES:
                    candidates = [i for i, o in enumerate(spec.objects)
                                  if is_held_out_class(o.category) == TARGET_CLASSES[self.task]]
                    if not candidates:
                        self._reject("no object of the task's classes")
                        return None
                    target = int(candidates[int(rng.integers(len(candidates)))])
                else:
                    target = int(rng.integers(len(spec.objects)))
                if self.task in PUSH_TASKS:
                    found = self._push(spec, gt, robot, shapes, target, rng)
                else:
                    found = self._reach(spec, gt, robot, shapes, target, rng)
                if found is not None:
                    prompt, start, goal, init, info, direction = found
                    pid = problem_id(self.task, self.seed, index)
                    return Problem(problem_id=pid, task=self.task, seed=self.seed, scene_id=scene_id, scene=spec,
                                   prompt=prompt, allowed=allowed_for_prompt(spec, prompt), start=start, goal=goal,
                                   init=init, target=target, push_direction=direction, info=info)
        return None

    # -- shared checks ------------------------------------------------------------------------
    def _endpoint_ok(self, gt: GroundTruthCollision, robot: RobotModel, q: np.ndarray,
                     skip: int | None = None) -> bool:
        """Within the planning bounds, no self-collision, ``clearance`` from objects and table."""
        cfg = self.config
        if not robot.within_limits(q, plan_bounds=True)[0]:
            self._reject("endpoint outside limits")
            return False
        if robot.self_collides(q)[0] or gt.world.self_collision(q)[0]:
            self._reject("endpoint self-collision")
            return False
        d = gt.distances(q[None])[0]  # objects in scene order (allowed=()), then the table
        if skip is not None:
            d = np.delete(d, skip)
        if d.min() < cfg.clearance:
            self._reject("endpoint too close")
            return False
        return True

    def _ik(self, robot: RobotModel, point: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        q, ok = solve_ik(robot, point, seed, DOWN, rest=HOME, config=self.ik_config)
        if not ok:
            self._reject("ik failed")
            return None
        return q

    def _steps_ok(self, start: np.ndarray, goal: np.ndarray) -> bool:
        cfg = self.config
        if np.abs(goal - start).max() > cfg.step_slack * (cfg.n_waypoints - 1) * cfg.max_step:
            self._reject("start-goal too far in joint space")
            return False
        return True

    # -- reach -------------------------------------------------------------------------------
    def _reach(self, spec, gt, robot, shapes, target, rng):
        cfg = self.config
        one_lang = self.task in ("reach_1lang", "reach_1lang_wrong")
        prompt = naming_prompt(spec, target) if one_lang else ""
        if prompt is None:
            self._reject("target not nameable")
            return None
        shape = shapes[target]
        theta = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(theta), math.sin(theta), 0.0])
        height = max(cfg.reach_min_height, rng.uniform(*cfg.reach_height) * shape.height)
        reach = shape.footprint + TOOL_RADIUS + rng.uniform(*cfg.reach_gap)
        base = shape.centre + np.array([0.0, 0.0, height])
        p_start, p_goal = base + reach * u, base - reach * u
        for p in (p_start, p_goal):
            r = float(np.hypot(p[0], p[1]))
            if not cfg.reach_radius[0] <= r <= cfg.reach_radius[1]:
                self._reject("point out of reach")
                return None
        start = self._ik(robot, p_start, HOME)
        if start is None:
            return None
        goal = self._ik(robot, p_goal, start)
        if goal is None or not self._steps_ok(start, goal):
            return None
        if not (self._endpoint_ok(gt, robot, start) and self._endpoint_ok(gt, robot, goal)):
            return None
        dense = densify(np.stack([start, goal]), cfg.check_step)
        if robot.self_collides(dense).any():
            self._reject("straight path self-collision")
            return None
        d = gt.distances(dense)  # S x (N + 1): objects, then table
        d_obj, d_table = d[:, :-1], d[:, -1]
        if (d_table < 0).any():
            self._reject("straight path hits the table")
            return None
        depth = d_obj.min(axis=0)
        if depth[target] > -cfg.min_penetration:
            self._reject("straight path not blocked by the target")
            return None
        if one_lang and (np.delete(depth, target) < 0).any():
            self._reject("straight path hits another object")
            return None
        info = dict(penetration=float(-depth[target]), blocking=[int(i) for i in np.flatnonzero(depth < 0)],
                    tool_start=p_start.tolist(), tool_goal=p_goal.tolist())
        if self.task == "reach_1lang_wrong":
            # last, after every draw of reach_1lang's geometry, so problem i of both tasks stays one problem
            prompt = self._wrong_prompt(spec, target)
            if prompt is None:
                return None
            info["named"] = allowed_for_prompt(spec, prompt)[0]
        return prompt, start, goal, straight_line(start, goal, cfg.n_waypoints), info, None

    def _wrong_prompt(self, spec: SceneSpec, target: int) -> str | None:
        """A prompt that allows exactly one object other than ``target`` (drawn among those), or None."""
        prompts = [p for j in range(len(spec.objects)) if j != target and (p := naming_prompt(spec, j)) is not None]
        if not prompts:
            self._reject("no other object nameable")
            return None
        return prompts[int(self._prompt_rng.integers(len(prompts)))]

    # -- push --------------------------------------------------------------------------------
    def _push(self, spec, gt, robot, shapes, target, rng):
        cfg = self.config
        shape = shapes[target]
        if shape.height < cfg.push_min_height or shape.footprint > cfg.push_max_footprint:
            self._reject("target not pushable")
            return None
        prompt = naming_prompt(spec, target)
        if prompt is None:
            self._reject("target not nameable")
            return None
        c = shape.centre
        bearing = math.atan2(c[1], c[0]) + math.radians(rng.uniform(-cfg.push_max_angle_deg, cfg.push_max_angle_deg))
        u = np.array([math.cos(bearing), math.sin(bearing), 0.0])
        rel = shape.vertices[:, :2] - c[:2]
        back = float(np.max(-(rel @ u[:2])))
        # lane: nothing within the target's swept footprint (plus clearance) ahead of it
        for j, other in enumerate(shapes):
            if j == target:
                continue
            v = other.centre[:2] - c[:2]
            along = float(np.clip(v @ u[:2], 0.0, cfg.push_travel + 0.03))
            gap = float(np.linalg.norm(v - along * u[:2])) - other.footprint - shape.footprint
            if gap < cfg.push_lane_clearance:
                self._reject("push lane blocked")
                return None
        z = spec.table.pose.position[2] + cfg.push_height
        contact = c - (back + TOOL_RADIUS) * u
        p_start = contact - cfg.push_gap * u
        p_goal = contact + cfg.push_travel * u
        p_start[2] = p_goal[2] = z
        tips = p_start + np.linspace(0.0, 1.0, cfg.n_waypoints)[:, None] * (p_goal - p_start)
        path = []
        seed = HOME
        for p in tips:
            q = self._ik(robot, p, seed)
            if q is None:
                return None
            path.append(q)
            seed = q
        init = np.array(path)
        start, goal = init[0], init[-1]
        if np.abs(np.diff(init, axis=0)).max() > cfg.step_slack * cfg.max_step or not self._steps_ok(start, goal):
            self._reject("push path too fast")
            return None
        if not (self._endpoint_ok(gt, robot, start) and self._endpoint_ok(gt, robot, goal, skip=target)):
            return None
        dense = densify(init, cfg.check_step)
        if robot.self_collides(dense).any():
            self._reject("push path self-collision")
            return None
        d = gt.distances(dense)
        others = np.delete(d, target, axis=1)  # other objects and the table
        if (others < self.gt_config.d_safe).any():
            self._reject("push path near another object or the table")
            return None
        if d[:, target].min() > -cfg.min_penetration:
            self._reject("push path does not reach the target")
            return None
        info = dict(tool_start=p_start.tolist(), tool_goal=p_goal.tolist(), back_extent=back)
        direction = tuple(float(v) for v in u)
        if cfg.verify_push:
            outcome = execute_path(spec, init, target, direction, self.physics_config or PhysicsConfig())
            info["init_push"] = outcome.displacement
            if outcome.displacement < cfg.success_push + cfg.verify_margin or outcome.other_contacts:
                self._reject("initial push fails in physics")
                return None
        return prompt, start, goal, init, info, direction


__all__ = [
    "GEOMETRY_TASK",
    "TASKS",
    "TASK_SUMMARIES",
    "Problem",
    "ProblemConfig",
    "ProblemGenerationError",
    "ProblemGenerator",
    "naming_prompt",
    "problem_id",
]
