"""One simulated scene -> one MCAP episode: sample, render (colour, depth, mask), query configurations, label.

This is the unit of work of ``pipelines.sim_render``; it lives here so that a notebook or
another pipeline can make a single episode without the command line. Every random choice
derives from the scene seed, so an episode can be remade alone and comes out identical.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from lapp_data.bounds import MAX_FRAMES_PER_SCENE
from lapp_data.episode import Episode, EpisodeWriter
from lapp_data.scene import SceneSpec
from lapp_data.specs import SpecError, to_dict
from lapp_data.splits import SimRenderSplit
from lapp_sim.depth_noise import DepthNoiseConfig, apply_depth_noise
from lapp_sim.geometry import pose_matrix
from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations
from lapp_sim.render import episode_segmentation, render
from lapp_sim.rig import CameraPerturbationConfig, RigConfig
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler, sample_lighting
from lapp_sim.world import World

SPLIT_OBJECTS: dict[SimRenderSplit, dict] = {
    "train": dict(category_split="train", held_out_instances=False, source="sim"),
    "unseen_instance": dict(category_split="train", held_out_instances=True, source="sim"),
    "unseen_class": dict(category_split="held_out", held_out_instances=False, source="sim"),
    "twin": dict(category_split="real_twin", held_out_instances=False, source="twin", min_objects=3),
}
"""Which objects each render split draws: the paper's train classes, their held-out
instances, the held-out classes, and the real-world YCB twins (3-5 objects, as the paper's
sim-to-real scenes)."""


@dataclass(frozen=True)
class EpisodeConfig:
    split: SimRenderSplit = "train"
    frames_per_scene: int = 1
    """Images per scene; frames after the first get a fresh camera (jitter, or with a rig a fresh
    perturbation of its calibration) and light."""
    image_format: Literal["png", "jpeg"] = "png"
    scene_entities: bool = True
    """Also write ``/scene/entities`` so the 3-D scene opens in Foxglove."""
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    configurations: ConfigurationSamplerConfig = field(default_factory=ConfigurationSamplerConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    """How the stored depth departs from the renderer's exact depth (D435-like by default;
    ``DepthNoiseConfig.none()`` for perfect depth)."""
    rig: RigConfig | None = None
    """A real set-up (``sim_render --rig FILE``, twin split only): its table, calibrated camera and
    objects replace the sampler's (``SceneSampler``); None renders the split as without rigs."""
    camera_perturbation: CameraPerturbationConfig = field(default_factory=CameraPerturbationConfig)
    """How far each frame's camera departs from the rig's calibration (with a rig only)."""

    def __post_init__(self) -> None:
        # an episode without an image cannot be written; refuse the config before any scene is rendered
        if isinstance(self.frames_per_scene, bool) or self.frames_per_scene < 1:
            raise ValueError(f"{type(self).__name__}.frames_per_scene: must be >= 1, got {self.frames_per_scene}")
        MAX_FRAMES_PER_SCENE.check(self.frames_per_scene, "frames_per_scene", SpecError)  # held in memory per scene
        if self.rig is not None and self.split != "twin":
            raise ValueError(f"{type(self).__name__}.rig: a rig renders the twin split only, got split {self.split!r}")

    def sampler_config(self) -> SamplerConfig:
        return replace(self.sampler, split_name=self.split, **SPLIT_OBJECTS[self.split])

    def scene_sampler(self) -> SceneSampler:
        return SceneSampler(self.sampler_config(), rig=self.rig, perturbation=self.camera_perturbation)

    def record(self) -> dict:
        """The config as plain data, for its hash and the run summary. Without a rig the rig's fields
        are left out, so that a config hashes as it did before rigs existed and the episodes of
        every rig-less run (their producer's ``config_hash``) stay byte for byte what they were."""
        data = to_dict(self)
        if self.rig is None:
            del data["rig"], data["camera_perturbation"]
        return data


@dataclass
class EpisodeResult:
    index: int
    path: str
    n_states: int
    n_touching: int
    """States in which the arm touches at least one object."""
    seconds: dict[str, float]
    """Time per phase of making it; empty for an episode read back from disk."""

    @classmethod
    def of_episode(cls, index: int, episode: Episode) -> EpisodeResult:
        """The counts of an episode already on disk, as ``make_episode`` reports them, so a
        resumed run can describe the episodes it kept exactly as those it rendered."""
        return cls(index=index, path=str(episode.path), n_states=episode.num_states,
                   n_touching=touching_states(episode.object_collision), seconds={})


def touching_states(object_collision: np.ndarray) -> int:
    """How many rows (states) of an S x N collision table touch at least one object."""
    return int(np.asarray(object_collision, dtype=bool).any(axis=1).sum())


def scene_seed(seed: int, split: str, index: int) -> int:
    """Scene ``index`` of a run: independent of every other scene and of the worker count."""
    split_code = list(SPLIT_OBJECTS).index(split)
    return int(np.random.SeedSequence([seed, split_code, index]).generate_state(1)[0])


DEPTH_NOISE_STREAM = 2
"""The scene seed's stream for the depth noise (``[spec.seed, DEPTH_NOISE_STREAM]``), apart from
stream 1 (frame jitter, configurations), so adding or changing depth noise moves no other draw:
colour images, states and labels are those the same seed gave before depth existed."""


def stored_depth(depth_m: np.ndarray, far: float, config: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The ``/camera/depth`` image of a rendering's metric depth: uint16 mm through the noise model,
    0 = no reading.

    Pixels where nothing was hit (``render`` reads the camera's ``far`` there) become inf first, so
    they are no reading under every config, the perfect one included.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    return apply_depth_noise(np.where(depth_m >= np.float32(far), np.float32(np.inf), depth_m), config, rng)


def _encode(rgb: np.ndarray, fmt: str) -> bytes:
    from PIL import Image  # heavy: imported when a frame is encoded

    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG" if fmt == "png" else "JPEG", quality=92)
    return buffer.getvalue()


def _entities(world: World, spec: SceneSpec):
    out = []
    for index, (obj, geometry) in enumerate(zip(spec.objects, world.geometries)):
        mesh = geometry.to_trimesh()
        mesh.apply_transform(pose_matrix(obj.pose.position, obj.pose.orientation))
        out.append((f"object_{index}_{obj.category.replace(' ', '_')}", mesh, (*obj.rgb, 1.0)))
    return out


def make_episode(index: int, seed: int, config: EpisodeConfig, path: Path, producer: dict[str, str],
                 sampler: SceneSampler | None = None) -> EpisodeResult:
    seconds: dict[str, float] = {}
    tick = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        seconds[name] = seconds.get(name, 0.0) + now - tick
        tick = now

    sampler = sampler or config.scene_sampler()
    spec = sampler.sample(scene_seed(seed, config.split, index))
    rng = np.random.default_rng([spec.seed, 1])
    noise_rng = np.random.default_rng([spec.seed, DEPTH_NOISE_STREAM])
    capture_joints = np.asarray(spec.robot.home, dtype=np.float64)  # World builds the arm at home and renders it there
    lap("sample_scene")
    with World(spec) as world:
        lap("build_world")
        frames = []
        for frame in range(config.frames_per_scene):
            camera = spec.camera if frame == 0 else sampler.frame_camera(rng)
            lighting = spec.lighting if frame == 0 else sample_lighting(rng, config.sampler.randomisation)
            rendering = render(world, camera, lighting)
            frames.append((_encode(rendering.rgb, config.image_format), camera,
                           stored_depth(rendering.depth, camera.far, config.depth_noise, noise_rng),
                           episode_segmentation(rendering.segmentation, rendering.object_ids, world.robot)))
        lap("render")
        sampled = sample_configurations(spec, rng, config.configurations, world=world)
        lap("configurations")
        labels = world.query(sampled.q)
        lap("labels")
        entities = _entities(world, spec) if config.scene_entities else None
    with EpisodeWriter(path, spec, producer) as writer:
        for data, camera, depth_mm, segmentation in frames:
            writer.write_image(data, config.image_format, camera=camera, depth_mm=depth_mm,
                               segmentation=segmentation, capture_joints=capture_joints)
        writer.write_states(sampled.q, labels)
        if entities:
            writer.write_scene_entities(entities)
    lap("write")
    touching = touching_states(labels.object_collision)
    return EpisodeResult(index=index, path=str(path), n_states=len(sampled.q), n_touching=touching, seconds=seconds)


__all__ = ["DEPTH_NOISE_STREAM", "EpisodeConfig", "EpisodeResult", "SPLIT_OBJECTS", "make_episode", "scene_seed",
           "stored_depth", "touching_states"]
