"""Collision functions: one protocol, answered by the simulator's ground truth or by LACO.

A collision function is conditioned on one scene and one prompt. For a batch of joint
configurations ``q`` (B x 7, radians) it answers:

- ``prob(q)`` (B,): the probability that ``q`` collides with something the prompt does not
  allow (an object outside the allowed set, or the table): LACO's ``y_l``;
- ``prob_and_grad(q)`` (B,), (B, 7): the same and its gradient w.r.t. the joints;
- ``collides(q)`` (B,) bool: the binary decision (``prob >= threshold``; exact flags for the
  ground truth), which sampling planners use as their validity checker;
- ``constraints(q)`` -> ``ConstraintValues``: rows ``g(q) <= 0`` with their joint gradients,
  which LAPP-TrajOpt linearises. LACO gives one row, ``C(o, q, l) - 0.5``; the ground truth
  gives rows ``d_safe - dist(q)``, the classic TrajOpt constraint: by default one per pair of
  convex shapes (an arm link's primitive, a part of a forbidden body or the table), the
  ``max_pairs`` closest, or one per (body, link) or per body (``GroundTruthConfig.rows``).

``GroundTruthCollision`` is the paper's "Built-In Collision" row: the allowed set comes from the
prompt by the same language rules as the dataset labels (``lapp_data.language``), distances and
their gradients (link Jacobians) from the pybullet ``World``. Its ``prob`` is a logistic
function of the smallest signed distance to a forbidden body, ``sigmoid(-d / temperature)``,
so ``prob > 0.5`` exactly when the arm penetrates a forbidden body, like the binary flags.

``LacoCollision`` wraps an exported LACO model (``lapp_model.load``), conditioned once on what
the model reads and the prompt (the predictor caches the context): an RGB model (``kind``
``"rgb"``) on the colour image, an RGB-D model (``"rgbd"``) on the whole ``RgbdFrame`` (colour,
aligned depth, the camera's pose in the robot base frame, the arm's configuration at capture).
Every call is one batched network call over all its configurations, gradients by autograd.

Self-collision is not part of ``y_l`` (LACO never learned it); planners check it with their
robot model (``planning.robot``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import pybullet as pb

from lapp_data.language import allowed_objects, parse_prompt
from lapp_data.scene import Pose
from lapp_model import RgbdFrame
from lapp_sim.catalog import vocabulary
from lapp_sim.episodes import DEPTH_NOISE_STREAM, stored_depth
from lapp_sim.kinematics import check_joints
from lapp_sim.render import render, render_spec
from lapp_sim.world import World, WorldConfig
from lapp_sim.xarm7 import N_JOINTS
from planning.types import check_field

if TYPE_CHECKING:
    from lapp_data.scene import CameraSpec, SceneSpec
    from lapp_model import LacoModel, LacoPredictor, RgbdLacoModel
    from lapp_sim.depth_noise import DepthNoiseConfig

log = logging.getLogger(__name__)

BASE_LINK = -1
GROUND_TRUTH_ROWS = ("pairs", "links", "bodies")
"""What one TrajOpt constraint row of the ground truth is (``GroundTruthConfig.rows``)."""


@dataclass(frozen=True)
class ConstraintValues:
    """Constraint rows ``g(q) <= 0`` for B configurations: ``value`` B x K, ``grad`` B x K x 7."""

    value: np.ndarray
    grad: np.ndarray

    def __post_init__(self) -> None:
        if self.value.ndim != 2 or self.grad.shape != (*self.value.shape, N_JOINTS):
            raise ValueError(f"ConstraintValues: value must be (B, K) and grad (B, K, {N_JOINTS}); got "
                             f"{self.value.shape} and {self.grad.shape}")


@runtime_checkable
class CollisionFunction(Protocol):
    """What planners ask of a collision function (see the module docstring)."""

    name: str
    n_constraints: int
    """K: constraint rows per configuration."""

    def prob(self, q) -> np.ndarray: ...

    def prob_and_grad(self, q) -> tuple[np.ndarray, np.ndarray]: ...

    def collides(self, q) -> np.ndarray: ...

    def constraints(self, q) -> ConstraintValues: ...


def allowed_for_prompt(spec: SceneSpec, prompt: str) -> tuple[int, ...]:
    """Indices of the scene objects the prompt allows, by the dataset's labelling rules."""
    return allowed_objects(parse_prompt(prompt, vocabulary()), [o.category for o in spec.objects],
                           [o.colour for o in spec.objects])


# -- ground truth ------------------------------------------------------------------------------

@dataclass(frozen=True)
class GroundTruthConfig:
    d_safe: float = 0.03
    """TrajOpt's safety distance (m): the constraint is ``d_safe - dist(q) <= 0`` per forbidden body.
    TrajOpt stops once every row is within ``ctol`` (1 cm), i.e. 2 cm clear at the constrained states;
    with 2 cm (1 cm after ``ctol``) a 0.4 rad segment dipped 2 mm into an object between its sub-steps
    (1 of 40 reach problems); with 3 cm: 165/165 (the same as 6 sub-steps at 2 cm, at 35 states per call)."""
    check_distance: float = 0.10
    """Distances (and gradients) are exact below this (m), reported as this above it: bodies
    further away are inactive in the constraint (``d_safe - check_distance < 0``) and cost time."""
    margin: float = 0.0
    """``collides`` flags configurations closer than this (m) to a forbidden body; 0 = penetration,
    the label rule. A small positive margin makes a sampling planner keep clear between its checks."""
    temperature: float = 0.005
    """Length scale (m) of ``prob = sigmoid(-min distance / temperature)``."""
    rows: str = "pairs"
    """What one TrajOpt constraint row is. ``"pairs"`` (TrajOpt's choice): one row per pair of
    convex shapes (arm link primitive, part of a forbidden body) within ``check_distance``, the
    ``max_pairs`` closest per configuration; every row is then a smooth distance, so the linear
    model stays accurate where the closest part or link switches (with one row per body the min
    over parts has kinks that the trust region cannot step over: the improvement ratio stays below
    ``c`` at any step size). ``"links"``: one row per (body, moving link); ``"bodies"``: one per body
    (its closest point, ``World.distance_gradients``)."""
    max_pairs: int = 24
    """Rows per configuration with ``rows="pairs"`` (the closest pairs; unused rows are inactive)."""

    def __post_init__(self) -> None:
        check_field(self.d_safe >= 0, "d_safe", "must be >= 0 (m)", self.d_safe)
        check_field(self.check_distance > self.d_safe, "check_distance",
                    f"must exceed d_safe ({self.d_safe} m), or every constraint row stays violated", self.check_distance)
        check_field(self.margin >= 0, "margin", "must be >= 0 (m)", self.margin)
        check_field(self.temperature > 0, "temperature", "must be > 0 (m)", self.temperature)
        check_field(self.rows in GROUND_TRUTH_ROWS, "rows", f"must be one of {', '.join(GROUND_TRUTH_ROWS)}", self.rows)
        check_field(self.max_pairs >= 1, "max_pairs", "must be >= 1", self.max_pairs)


class GroundTruthCollision:
    """The simulator's ground truth for one scene and prompt (see the module docstring).

    Owns a pybullet ``World`` of the scene (closed by ``close()`` or a ``with`` block).
    """

    name = "ground_truth"

    def __init__(self, spec: SceneSpec, prompt: str = "", config: GroundTruthConfig | None = None,
                 allowed: tuple[int, ...] | None = None):
        self.spec = spec
        self.prompt = prompt
        self.config = config or GroundTruthConfig()
        self.allowed = tuple(allowed) if allowed is not None else allowed_for_prompt(spec, prompt)
        bad = [i for i in self.allowed if not 0 <= i < len(spec.objects)]
        if bad:
            raise ValueError(f"GroundTruthCollision.allowed: object indices {bad} not in the scene "
                             f"({len(spec.objects)} objects)")
        self.world: World = World(spec, WorldConfig(distance_cap=self.config.check_distance))
        self.forbidden = tuple(i for i in range(len(spec.objects)) if i not in self.allowed)
        """Object indices the prompt does not allow (the table is forbidden too)."""
        self.bodies = [self.world.objects[i] for i in self.forbidden] + [self.world.table]
        """pybullet bodies of the constraint rows: forbidden objects, then the table (last)."""
        self.body_names = [f"{i}:{spec.objects[i].colour} {spec.objects[i].category}" for i in self.forbidden]
        self.body_names.append("table")
        self.links = [i for i in self.world.link_indices if i != BASE_LINK]
        """Moving links (pybullet indices: link1..link7, tool)."""
        self.n_constraints = {"pairs": self.config.max_pairs, "links": len(self.bodies) * len(self.links),
                              "bodies": len(self.bodies)}[self.config.rows]
        self.calls = 0
        self.states_queried = 0

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> GroundTruthCollision:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- distances ------------------------------------------------------------------------
    def _count(self, q: np.ndarray) -> None:
        self.calls += 1
        self.states_queried += len(q)

    def distances(self, q, cap: float | None = None) -> np.ndarray:
        """Signed distance from the moving arm to every forbidden body (B x K), capped at ``cap``."""
        q = check_joints(q)
        self._count(q)
        cap = self.config.check_distance if cap is None else cap
        w = self.world
        out = np.full((len(q), len(self.bodies)), cap, dtype=np.float64)
        for row, config in enumerate(q):
            w.set_joints(config)
            for col, body in enumerate(self.bodies):
                for point in pb.getClosestPoints(w.robot, body, cap, physicsClientId=w.client):
                    if point[3] != BASE_LINK and point[8] < out[row, col]:
                        out[row, col] = point[8]
        return out

    def distance_gradients(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (B x K) and their joint gradients (B x K x 7), from the world's
        link Jacobians (``World.distance_gradients``)."""
        q = check_joints(q)
        self._count(q)
        g = self.world.distance_gradients(q, self.bodies)
        return g.distance, g.gradient

    def link_distance_gradients(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Per (forbidden body, moving link) pair: signed distance B x (K * L) (body-major) and its
        joint gradient B x (K * L) x 7, ``n . J_link(p)`` at the closest point as in
        ``World.distance_gradients``; pairs beyond ``check_distance`` read the cap, gradient 0."""
        q = check_joints(q)
        self._count(q)
        w, c = self.world, self.world.client
        cap = self.config.check_distance
        n_links = len(self.links)
        slot = {link: k for k, link in enumerate(self.links)}
        dist = np.full((len(q), len(self.bodies) * n_links), cap, dtype=np.float64)
        grad = np.zeros((*dist.shape, N_JOINTS), dtype=np.float64)
        for row, config in enumerate(q):
            w.set_joints(config)
            joints = [float(v) for v in config]
            frames: dict[int, tuple] = {}
            for col, body in enumerate(self.bodies):
                best: dict[int, tuple] = {}
                for pt in pb.getClosestPoints(w.robot, body, cap, physicsClientId=c):
                    link = pt[3]
                    if link != BASE_LINK and (link not in best or pt[8] < best[link][8]):
                        best[link] = pt
                for link, pt in best.items():
                    r = col * n_links + slot[link]
                    dist[row, r] = pt[8]
                    grad[row, r] = w.contact_gradient(pt, joints, frames)
        return dist, grad

    def pair_distance_gradients(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The ``max_pairs`` closest (arm shape, forbidden-body part) pairs of every configuration:
        signed distances B x P (ascending; the cap where fewer pairs are within ``check_distance``)
        and joint gradients B x P x 7."""
        q = check_joints(q)
        self._count(q)
        w, c = self.world, self.world.client
        cap = self.config.check_distance
        n = self.config.max_pairs
        dist = np.full((len(q), n), cap, dtype=np.float64)
        grad = np.zeros((len(q), n, N_JOINTS), dtype=np.float64)
        for row, config in enumerate(q):
            w.set_joints(config)
            points = [pt for body in self.bodies for pt in pb.getClosestPoints(w.robot, body, cap, physicsClientId=c)
                      if pt[3] != BASE_LINK]
            points.sort(key=lambda pt: pt[8])
            joints = [float(v) for v in config]
            frames: dict[int, tuple] = {}
            for k, pt in enumerate(points[:n]):
                dist[row, k] = pt[8]
                grad[row, k] = w.contact_gradient(pt, joints, frames)
        return dist, grad

    # -- the protocol ---------------------------------------------------------------------
    def collides(self, q) -> np.ndarray:
        """Exact flags: closer than ``margin`` (default: penetrating) to a forbidden body."""
        margin = self.config.margin
        return (self.distances(q, cap=max(margin, 0.0) + 1e-4) < margin).any(axis=1)

    def prob(self, q) -> np.ndarray:
        d = self.distances(q).min(axis=1)
        return _sigmoid(-d / self.config.temperature)

    def prob_and_grad(self, q) -> tuple[np.ndarray, np.ndarray]:
        d, g = self.distance_gradients(q)
        idx = d.argmin(axis=1)
        rows = np.arange(len(d))
        p = _sigmoid(-d[rows, idx] / self.config.temperature)
        grad = (-(p * (1.0 - p)) / self.config.temperature)[:, None] * g[rows, idx]
        return p, grad

    def constraints(self, q) -> ConstraintValues:
        rows = self.config.rows
        d, g = (self.pair_distance_gradients(q) if rows == "pairs" else
                self.link_distance_gradients(q) if rows == "links" else self.distance_gradients(q))
        return ConstraintValues(value=self.config.d_safe - d, grad=-g)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=np.float64)))


# -- LACO --------------------------------------------------------------------------------------

LACO_CONSTRAINTS = ("prob", "logit")
"""LACO's TrajOpt row (``LacoCollision.constraint``)."""


class LacoCollision:
    """An exported LACO model conditioned on one (image, prompt) (see the module docstring).

    ``constraint="prob"`` gives the paper's row ``C - threshold``; ``"logit"`` the equivalent
    ``logit(C) - logit(threshold)``, whose gradient does not vanish where ``C`` saturates.
    """

    name = "laco"
    n_constraints = 1

    def __init__(self, predictor: LacoPredictor, prompt: str = "", threshold: float = 0.5,
                 constraint: str = "prob"):
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"LacoCollision.threshold must be in (0, 1); got {threshold}")
        if constraint not in LACO_CONSTRAINTS:
            raise ValueError(f"LacoCollision.constraint must be one of {', '.join(LACO_CONSTRAINTS)}; got "
                             f"{constraint!r}")
        self.predictor = predictor
        self.prompt = prompt
        self.threshold = float(threshold)
        self.constraint_kind = constraint
        self.calls = 0
        self.states_queried = 0

    @classmethod
    def from_model(cls, model: LacoModel | RgbdLacoModel, frame: RgbdFrame | np.ndarray, prompt: str,
                   chunk_size: int | None = None, **kwargs) -> LacoCollision:
        """Condition ``model`` once on ``frame`` and ``prompt``, on what the model reads.

        An RGB model takes the colour image: an H x W x 3 uint8 array or an ``RgbdFrame``'s
        ``colour``. An RGB-D model takes the ``RgbdFrame`` itself; given a bare colour image, or a
        frame without depth, pose or capture joints, it raises ``ScenePointsError`` saying what is
        missing (never a silent zero).
        """
        if model.kind == "rgbd":
            return cls(model.condition(frame, prompt, chunk_size=chunk_size), prompt=prompt, **kwargs)
        image = np.asarray(frame.colour if isinstance(frame, RgbdFrame) else frame)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"LacoCollision.from_model: image must be H x W x 3 uint8; got {image.shape} "
                             f"{image.dtype}")
        return cls(model.condition(image, prompt, chunk_size=chunk_size), prompt=prompt, **kwargs)

    def _count(self, q) -> np.ndarray:
        q = check_joints(q)
        self.calls += 1
        self.states_queried += len(q)
        return q

    def prob(self, q) -> np.ndarray:
        q = self._count(q)
        return self.predictor.prob(q).double().cpu().numpy()

    def prob_and_grad(self, q) -> tuple[np.ndarray, np.ndarray]:
        q = self._count(q)
        p, g = self.predictor.prob_and_grad(q)
        return p.double().cpu().numpy(), g.double().cpu().numpy()

    def collides(self, q) -> np.ndarray:
        return self.prob(q) >= self.threshold

    def constraints(self, q) -> ConstraintValues:
        p, g = self.prob_and_grad(q)
        if self.constraint_kind == "prob":
            return ConstraintValues(value=(p - self.threshold)[:, None], grad=g[:, None, :])
        eps = 1e-6
        pc = np.clip(p, eps, 1.0 - eps)
        value = np.log(pc / (1.0 - pc)) - np.log(self.threshold / (1.0 - self.threshold))
        return ConstraintValues(value=value[:, None], grad=(g / (pc * (1.0 - pc))[:, None])[:, None, :])


def scene_frame(spec: SceneSpec, world: World | None = None,
                depth_noise: DepthNoiseConfig | None = None) -> RgbdFrame:
    """The scene's camera frame with the robot at its home configuration, rendered.

    ``depth_noise``: also the aligned depth, stored as ``sim_render`` stores it (uint16 mm through
    the noise model, drawn from the scene seed's depth-noise stream, so the frame is the one the
    scene's episode holds), the camera's pose in the robot base frame, and the capture joints (the
    home configuration the arm is rendered at). None: the colour image alone (an RGB model's input).
    """
    if world is None:
        rendering = render_spec(spec)
    else:
        world.set_joints(np.asarray(spec.robot.home))
        rendering = render(world)
    if depth_noise is None:
        return RgbdFrame(colour=rendering.rgb, depth_mm=None, camera=None, capture_joints=None)
    rng = np.random.default_rng([spec.seed, DEPTH_NOISE_STREAM])
    return RgbdFrame(colour=rendering.rgb, depth_mm=stored_depth(rendering.depth, spec.camera.far, depth_noise, rng),
                     camera=camera_in_base(spec), capture_joints=np.asarray(spec.robot.home, dtype=np.float64))


def camera_in_base(spec: SceneSpec) -> CameraSpec:
    """The scene's camera with its pose in the robot base frame (the spec's is in the world frame)."""
    base_from_world = np.linalg.inv(spec.robot.base_pose.matrix())
    return replace(spec.camera, pose=Pose.from_matrix(base_from_world @ spec.camera.pose.matrix()))
