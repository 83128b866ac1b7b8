"""One simulated scene -> one MCAP episode: sample, render, query configurations, label.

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

from lapp_data.episode import Episode, EpisodeWriter
from lapp_data.scene import SceneSpec
from lapp_data.splits import SimRenderSplit
from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations
from lapp_sim.render import render
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler, sample_camera, sample_lighting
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
    """Images per scene; frames after the first get a fresh camera jitter and light."""
    image_format: Literal["png", "jpeg"] = "png"
    scene_entities: bool = True
    """Also write ``/scene/entities`` so the 3-D scene opens in Foxglove."""
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    configurations: ConfigurationSamplerConfig = field(default_factory=ConfigurationSamplerConfig)

    def __post_init__(self) -> None:
        # an episode without an image cannot be written; refuse the config before any scene is rendered
        if isinstance(self.frames_per_scene, bool) or self.frames_per_scene < 1:
            raise ValueError(f"{type(self).__name__}.frames_per_scene: must be >= 1, got {self.frames_per_scene}")

    def sampler_config(self) -> SamplerConfig:
        return replace(self.sampler, split_name=self.split, **SPLIT_OBJECTS[self.split])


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


def _encode(rgb: np.ndarray, fmt: str) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG" if fmt == "png" else "JPEG", quality=92)
    return buffer.getvalue()


def _entities(world: World, spec: SceneSpec):
    from lapp_sim.geometry import pose_matrix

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

    sampler = sampler or SceneSampler(config.sampler_config())
    spec = sampler.sample(scene_seed(seed, config.split, index))
    rng = np.random.default_rng([spec.seed, 1])
    lap("sample_scene")
    with World(spec) as world:
        lap("build_world")
        frames = []
        for frame in range(config.frames_per_scene):
            camera = spec.camera if frame == 0 else sample_camera(rng, config.sampler.camera)
            lighting = spec.lighting if frame == 0 else sample_lighting(rng, config.sampler.randomisation)
            frames.append((_encode(render(world, camera, lighting).rgb, config.image_format), camera))
        lap("render")
        sampled = sample_configurations(spec, rng, config.configurations, world=world)
        lap("configurations")
        labels = world.query(sampled.q)
        lap("labels")
        entities = _entities(world, spec) if config.scene_entities else None
    with EpisodeWriter(path, spec, producer) as writer:
        for data, camera in frames:
            writer.write_image(data, config.image_format, camera=camera)
        writer.write_states(sampled.q, labels)
        if entities:
            writer.write_scene_entities(entities)
    lap("write")
    touching = touching_states(labels.object_collision)
    return EpisodeResult(index=index, path=str(path), n_states=len(sampled.q), n_touching=touching, seconds=seconds)


__all__ = ["EpisodeConfig", "EpisodeResult", "SPLIT_OBJECTS", "make_episode", "scene_seed", "touching_states"]
