"""Seeded sampling of complete scenes: objects on the table, camera, light and colours.

Everything random about a scene, domain randomisation included, is drawn here and
written into the ``SceneSpec``; rendering and labelling are then pure functions of the
spec. That is what makes any scene reproducible from its seed alone, and any image
re-renderable from its spec.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from lapp_data.bounds import MAX_IMAGE_SIDE, MAX_OBJECTS_PER_SCENE, MAX_PLACEMENT_ATTEMPTS
from lapp_data.colours import colour_rgb
from lapp_data.scene import (
    CameraSpec,
    FloorSpec,
    LightingSpec,
    ObjectSpec,
    Pose,
    RobotSpec,
    SceneSource,
    SceneSpec,
    TableSpec,
)
from lapp_data.specs import SpecError
from lapp_data.splits import CategorySplit, RenderSplit
from lapp_sim.catalog import categories_in_split
from lapp_sim.geometry import yaw_quat
from lapp_sim.rig import CameraPerturbationConfig, RigConfig, RigTable, perturb_pose
from lapp_sim.urdf import urdf_sha256
from lapp_sim.xarm7 import HOME

log = logging.getLogger(__name__)

TEXTURES = ("plain", "checker", "stripes", "noise")


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where objects may stand: an annular sector in front of the robot base (m, deg)."""

    min_radius: float = 0.30
    max_radius: float = 0.62
    max_bearing_deg: float = 70.0
    min_gap: float = 0.015
    """Clearance between object footprints, and between objects and the arm at home."""


@dataclass(frozen=True)
class CameraConfig:
    """The paper's fixed camera in front of the robot, with per-image jitter."""

    eye: tuple[float, float, float] = (1.5, 0.0, 1.5)
    target: tuple[float, float, float] = (0.22, 0.0, 0.12)
    """1.5 m out and 1.5 m up, looking at the workspace about 47 deg below horizontal; the
    target sits 12 cm above the table so the arm at home stays inside the frame."""
    vertical_fov_deg: float = 42.0
    width: int = 224
    height: int = 224
    eye_jitter: float = 0.04
    target_jitter: float = 0.03
    fov_jitter_deg: float = 2.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):  # before anything renders: a huge size crashed the renderer (as a rig's)
            MAX_IMAGE_SIDE.check(getattr(self, name), name, SpecError)


@dataclass(frozen=True)
class RandomisationConfig:
    ambient_range: tuple[float, float] = (0.35, 0.75)
    diffuse_range: tuple[float, float] = (0.35, 0.75)
    specular_range: tuple[float, float] = (0.0, 0.3)
    light_tint: float = 0.2
    """Each light colour channel is drawn from [1 - tint, 1]."""
    object_shade_jitter: float = 0.12
    """Rendered object colour = palette colour x U(1 - j, 1 + j), clipped to [0, 1]."""
    shadow_probability: float = 0.7


@dataclass(frozen=True)
class SamplerConfig:
    min_objects: int = 2
    max_objects: int = 5
    category_split: CategorySplit = "train"
    held_out_instances: bool = False
    """Draw instance ids from the held-out range (the unseen-instance test split)."""
    allow_repeats: bool = True
    """Allow two objects of one category in a scene (both are named by its prompt)."""
    split_name: RenderSplit = "train"
    """The render split the scenes are labelled with (``SceneSpec.render_split``)."""
    source: SceneSource = "sim"
    table_size: tuple[float, float, float] = (1.4, 1.6, 0.05)
    table_centre: tuple[float, float, float] = (0.35, 0.0, 0.0)
    max_placement_attempts: int = 200
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    randomisation: RandomisationConfig = field(default_factory=RandomisationConfig)

    def __post_init__(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError(f"SamplerConfig.min_objects/max_objects: need 1 <= min <= max, "
                             f"got {self.min_objects}, {self.max_objects}")
        # before any scene is drawn: bodies and label columns per object, placement loops nested per attempt
        MAX_OBJECTS_PER_SCENE.check(self.max_objects, "max_objects", SpecError)
        MAX_PLACEMENT_ATTEMPTS.check(self.max_placement_attempts, "max_placement_attempts", SpecError)


class PlacementError(RuntimeError):
    """The sampler could not place the requested objects without overlap."""


def _random_rgb(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(0.15, 0.95, 3))


def sample_camera(rng: np.random.Generator, cfg: CameraConfig) -> CameraSpec:
    eye = np.asarray(cfg.eye) + rng.uniform(-cfg.eye_jitter, cfg.eye_jitter, 3)
    target = np.asarray(cfg.target) + rng.uniform(-cfg.target_jitter, cfg.target_jitter, 3)
    fov = cfg.vertical_fov_deg + rng.uniform(-cfg.fov_jitter_deg, cfg.fov_jitter_deg)
    return CameraSpec.look_at(tuple(eye), tuple(target), fov, cfg.width, cfg.height)


def sample_lighting(rng: np.random.Generator, cfg: RandomisationConfig) -> LightingSpec:
    azimuth = rng.uniform(-math.pi, math.pi)
    elevation = rng.uniform(math.radians(35), math.radians(85))
    direction = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                 math.sin(elevation))
    return LightingSpec(direction=tuple(float(v) for v in direction),
                        colour=tuple(float(v) for v in rng.uniform(1.0 - cfg.light_tint, 1.0, 3)),
                        ambient=float(rng.uniform(*cfg.ambient_range)),
                        diffuse=float(rng.uniform(*cfg.diffuse_range)),
                        specular=float(rng.uniform(*cfg.specular_range)),
                        shadow=bool(rng.random() < cfg.shadow_probability))


def _shade(rgb: tuple[float, float, float], rng: np.random.Generator, jitter: float) -> tuple[float, float, float]:
    factor = rng.uniform(1.0 - jitter, 1.0 + jitter)
    return tuple(float(np.clip(c * factor, 0.0, 1.0)) for c in rgb)


class SceneSampler:
    """Draws ``SceneSpec`` s; ``sample(seed)`` is a pure function of the seed, the config and the rig."""

    def __init__(self, config: SamplerConfig | None = None, rig: RigConfig | None = None,
                 perturbation: CameraPerturbationConfig | None = None):
        """``rig`` (a real set-up, ``lapp_sim.rig``) replaces the config's table, camera and object pool:
        scenes stand on the rig's table, draw a subset of its objects (each at most once: they are
        physical objects) and are seen by its calibrated camera moved within ``perturbation``."""
        self.config = config or SamplerConfig()
        self.rig = rig
        self.perturbation = perturbation or CameraPerturbationConfig()
        if rig is None:
            self.categories = categories_in_split(self.config.category_split)
            self.table = RigTable(size=self.config.table_size, centre=self.config.table_centre[:2],
                                  height=self.config.table_centre[2])
        else:
            self.categories = rig.categories()
            self.table = rig.table
        if not self.categories:
            raise ValueError(f"SamplerConfig.category_split: no categories in split {self.config.category_split!r}")
        self._urdf_sha = urdf_sha256()

    def frame_camera(self, rng: np.random.Generator) -> CameraSpec:
        """A camera of one frame: the config's look-at camera jittered, or the rig's calibration perturbed."""
        if self.rig is None:
            return sample_camera(rng, self.config.camera)
        return self.rig.camera.camera_spec(perturb_pose(self.rig.camera.pose.pose(), rng, self.perturbation))

    def _draw_objects(self, rng: np.random.Generator) -> np.ndarray:
        """Indices into ``self.categories`` of one scene's objects, in scene order."""
        cfg = self.config
        if self.rig is not None:
            # a rig holds fewer objects than min_objects: every scene shows all of them
            pool = len(self.categories)
            n = int(rng.integers(min(cfg.min_objects, pool), min(cfg.max_objects, pool) + 1))
            return rng.choice(pool, size=n, replace=False)
        n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
        if not cfg.allow_repeats and n > len(self.categories):
            raise ValueError(f"cannot place {n} distinct categories from {len(self.categories)}")
        return rng.choice(len(self.categories), size=n, replace=cfg.allow_repeats)

    def sample(self, seed: int) -> SceneSpec:
        cfg = self.config
        rng = np.random.default_rng(seed)
        chosen = self._draw_objects(rng)
        rand = cfg.randomisation
        objects = []
        for index in chosen:
            category = self.categories[int(index)]
            colour = str(rng.choice(category.palette))
            objects.append(ObjectSpec(category=category.name,
                                      instance=category.sample_instance(rng, held_out=cfg.held_out_instances),
                                      colour=colour, rgb=_shade(category.rgb or colour_rgb(colour), rng,
                                                                 rand.object_shade_jitter),
                                      pose=Pose((0.0, 0.0, 0.0))))
        spec = SceneSpec(
            source=cfg.source, seed=int(seed),
            robot=RobotSpec(name="xarm7", urdf_sha256=self._urdf_sha, base_pose=Pose((0.0, 0.0, 0.0)),
                            home=tuple(float(v) for v in HOME)),
            table=TableSpec(size=self.table.size, pose=Pose(self.table.top_centre), rgb=_random_rgb(rng),
                            texture=str(rng.choice(TEXTURES)), texture_seed=int(rng.integers(0, 2**31))),
            floor=FloorSpec(rgb=_random_rgb(rng), texture=str(rng.choice(TEXTURES)),
                            texture_seed=int(rng.integers(0, 2**31))),
            objects=tuple(objects), camera=self.frame_camera(rng), lighting=sample_lighting(rng, rand),
            render_split=cfg.split_name)
        return self._place(spec, rng)

    def _place(self, spec: SceneSpec, rng: np.random.Generator) -> SceneSpec:
        """Poses for every object: no footprint overlap, and clear of the arm at home."""
        # pybullet only where scenes are placed: importing it prints its build time, which a command
        # that only reads scenes (ingest_real's one-line errors) must not
        from lapp_sim.world import World, object_geometry

        ws = self.config.workspace
        radii = [object_geometry(o).footprint_radius() for o in spec.objects]
        placed: list[tuple[float, float]] = [None] * len(radii)  # type: ignore[list-item]
        todo = list(range(len(radii)))
        for _ in range(self.config.max_placement_attempts):
            for i in todo:
                placed[i] = self._free_spot(i, radii, placed, rng)
            posed = tuple(replace(o, pose=Pose((x, y, spec.table.pose.position[2]), yaw_quat(rng.uniform(-math.pi, math.pi))))
                          for o, (x, y) in zip(spec.objects, placed))
            candidate = replace(spec, objects=posed)
            with World(candidate) as world:
                home_clearance = world.query(np.asarray(candidate.robot.home)).object_distance[0]
            todo = [i for i, d in enumerate(home_clearance) if d < ws.min_gap]
            if not todo:
                return candidate
        raise PlacementError(f"scene seed {spec.seed}: could not place {len(radii)} objects clear of the arm "
                             f"after {self.config.max_placement_attempts} attempts")

    def _free_spot(self, i: int, radii: list[float], placed: list, rng: np.random.Generator) -> tuple[float, float]:
        ws = self.config.workspace
        for _ in range(self.config.max_placement_attempts):
            # Uniform over the annular sector's area, not over radius.
            r = math.sqrt(rng.uniform(ws.min_radius**2, ws.max_radius**2))
            bearing = math.radians(rng.uniform(-ws.max_bearing_deg, ws.max_bearing_deg))
            x, y = r * math.cos(bearing), r * math.sin(bearing)
            clear = all(p is None or j == i or math.hypot(x - p[0], y - p[1]) > radii[i] + radii[j] + ws.min_gap
                        for j, p in enumerate(placed))
            if clear and self.table.holds(x, y, radii[i]):  # a rig's table may not cover the whole sector
                return (x, y)
        raise PlacementError(f"no free spot for object {i} (footprint radius {radii[i]:.3f} m)")
