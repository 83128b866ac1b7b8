"""Scene sources for problems: a dataset's test scenes, its held-out recordings, or fresh scenes.

Scenes come from a dataset's simulated test splits (``scenes_from_shards``, read with
``lapp_data.dataset.LappDataset``), from its held-out recordings posed in their true scenes
(``scenes_from_truth``) or, without a dataset, are sampled fresh from the held-out (test)
classes with the world's scene sampler (render split ``unseen_class``). ``ProblemScenes`` holds
either and hands scenes to ``planning.problems.ProblemGenerator`` by key. A dataset scene's
camera frame (``ProblemScenes.frame``) is its first ``images`` row: the colour image, and for an
RGB-D model the aligned depth, the camera (intrinsics, ``camera_to_base``) and the capture
joints; sampled scenes have none (they are rendered).

One bad scene is that scene's problem, not the run's: a dataset scene whose spec will not load
(its ``scene_json``, or with ``--truth`` its missing or bad ``NAME.truth.json``) keeps its place in
the list as an ``UnusableScene``, so every other problem draws the scene it draws without it, and a
problem drawn on it raises ``SceneUnusableError`` when it is generated (a ``generation_error`` row,
``planning.solve``). Only a dataset with no usable scene at all is refused (``SceneSourceError``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from lapp_data.cli import UserInputError, one_line
from lapp_data.columns import as_numpy
from lapp_data.dataset import LappDataset, read_shard
from lapp_data.image_codec import decode_colour
from lapp_data.scene import SceneSpec
from lapp_data.shard_schema import DEPTH_UNITS_M
from lapp_data.specs import read_document_text
from lapp_data.splits import SIM_TEST_SPLITS
from lapp_model import RgbdFrame, frame_from_encoded
from lapp_sim.proxy_real import TRUTH_SUFFIX
from lapp_sim.real_episodes import EPISODE_PREFIX
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler

RGBD_FRAME_COLUMNS = ("data", "depth", "depth_units", "intrinsics", "camera_to_base", "capture_joints")
"""The ``images`` columns (shard schema 2) an RGB-D model's frame is read from."""


class SceneSourceError(UserInputError, ValueError):
    """A dataset (and truth folder) that gives no scene to plan on; the message names the flag."""


class SceneUnusableError(ValueError):
    """A problem drawn on a dataset scene whose spec could not be loaded (``UnusableScene``)."""

    def __init__(self, scene_id: str, reason: str):
        super().__init__(f"scene {scene_id} could not be loaded: {reason}")
        self.scene_id, self.reason = scene_id, reason

    def __reduce__(self):  # picklable (a worker's exception may cross to the parent)
        return type(self), (self.scene_id, self.reason)


@dataclass(frozen=True)
class UnusableScene:
    """The place of a dataset scene whose spec could not be loaded, and why (one line)."""

    reason: str


Scene = tuple[str, "SceneSpec | UnusableScene"]
"""(scene_id, spec), or (scene_id, why it cannot be used)."""


def scenes_from_shards(directory: Path | str) -> list[Scene]:
    """(scene_id, spec) of every simulated test-split scene of a dataset, in scene-id order.

    A scene whose ``scene_json`` does not load is an ``UnusableScene`` in its place; none usable
    (or none at all) is a ``SceneSourceError``.
    """
    scenes = _dataset_scenes(directory, SIM_TEST_SPLITS)
    if not scenes:
        raise SceneSourceError(f"--scenes {directory}: no scene in the test splits ({', '.join(SIM_TEST_SPLITS)})")
    return _usable_or_refused(sorted(scenes, key=lambda x: x[0]), f"--scenes {directory}", "test scene")


def scenes_from_truth(directory: Path | str, truth: Path | str) -> list[Scene]:
    """(scene_id, true spec) of every held-out recording (``real_test``) of a dataset, in scene-id order.

    A recording's scene in the shards is what its label file says (no object poses); its true scene
    (``make_proxy_real``'s ``NAME.truth.json`` in ``truth``) is what a problem needs to be posed and
    judged in, so the two are joined by the recording's name (``lapp_sim.real_episodes.real_scene_id``).
    A recording without a usable true scene (missing, unreadable, or of other objects) is an
    ``UnusableScene`` in its place; none usable (or no recording) is a ``SceneSourceError``.
    """
    recorded = _dataset_scenes(directory, ["real_test"])
    if not recorded:
        raise SceneSourceError(f"--scenes {directory}: no recording in the real_test split (label files' split: "
                               f"test)")
    scenes = []
    for scene_id, spec in sorted(recorded, key=lambda x: x[0]):
        if isinstance(spec, UnusableScene):  # its label file's scene_json: unusable however true its scene
            scenes.append((scene_id, spec))
            continue
        try:
            scenes.append((scene_id, _true_scene(scene_id, spec, Path(truth))))
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            scenes.append((scene_id, UnusableScene(one_line(exc))))
    return _usable_or_refused(scenes, f"--truth {truth}", "recording")


def _dataset_scenes(directory: Path | str, splits: Sequence[str]) -> list[Scene]:
    """(scene_id, spec or ``UnusableScene``) of the scenes in ``splits``, in table order: what
    ``LappDataset.scene_specs`` reads, with each scene's failure kept to that scene."""
    dataset = LappDataset.open(directory)
    table = dataset.scenes(splits, ["scene_id", "scene_json"])
    scenes = []
    for sid, text in zip(as_numpy(table, "scene_id"), as_numpy(table, "scene_json"), strict=True):
        try:  # scene_specs' source name, so a good scene loads exactly as it does there
            scenes.append((sid, SceneSpec.from_json(text, f"{dataset.root.name}: scene {sid}")))
        except (ValueError, TypeError, RecursionError) as exc:  # a bad (or null) scene_json
            scenes.append((sid, UnusableScene(one_line(exc))))
    return scenes


def _true_scene(scene_id: str, recorded: SceneSpec, truth: Path) -> SceneSpec:
    """A recording's true scene from ``truth``, checked against its label file's objects."""
    path = truth / f"{scene_id.removeprefix(EPISODE_PREFIX)}{TRUTH_SUFFIX}"
    if not path.is_file():
        raise ValueError(f"--truth {truth}: no {path.name} for recording {scene_id}")
    # size bounded (MAX_DOCUMENT_BYTES) before it is read whole; a failure is a SpecError (ValueError) naming it
    true = SceneSpec.from_json(read_document_text(path, "the true scene", str(path)), str(path))
    if true.categories != recorded.categories:
        raise ValueError(f"{path}: objects {list(true.categories)}, but recording {scene_id} is labelled "
                         f"{list(recorded.categories)}")
    return true


def _usable_or_refused(scenes: list[Scene], flag: str, what: str) -> list[Scene]:
    """``scenes``, unless not one of them is usable: then one line naming the first reason."""
    bad = [entry.reason for _, entry in scenes if isinstance(entry, UnusableScene)]
    if len(bad) < len(scenes):
        return scenes
    more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
    raise SceneSourceError(f"{flag}: no usable {what}, nothing to plan: {bad[0]}{more}")


class ProblemScenes:
    """Scenes for problems: a fixed list (from a dataset), or fresh held-out-class scenes by seed."""

    def __init__(self, scenes: Sequence[Scene] | None = None, sampler_config=None,
                 shard_dir: Path | str | None = None):
        self.scenes = list(scenes) if scenes is not None else None
        self._sampler = None
        self._sampler_config = sampler_config
        self.shard_dir = shard_dir
        """Where the scenes came from: their recorded camera images are read from there."""

    @cached_property
    def _dataset(self) -> LappDataset:
        return LappDataset.open(self.shard_dir)

    def frame(self, scene_id: str, depth: bool = False) -> RgbdFrame | None:
        """The dataset's first camera frame of a scene (None for sampled scenes: render them).

        ``depth``: with the aligned depth, the camera and the capture joints (an RGB-D model's
        input; a row without them gives a frame without them, which such a model refuses, naming
        what is missing); otherwise the colour image alone.
        """
        if self.shard_dir is None:
            return None
        if not depth:
            data = self._dataset.scene_image(scene_id)
            if data is None:
                return None
            colour = decode_colour(data, f"{self.shard_dir}: scene {scene_id} image")
            return RgbdFrame(colour=colour, depth_mm=None, camera=None, capture_joints=None)
        row = self._first_image_row(scene_id, RGBD_FRAME_COLUMNS)
        return None if row is None else _rgbd_frame(row, f"{self.shard_dir}: scene {scene_id} image {row['image_id']}")

    def _first_image_row(self, scene_id: str, columns: Sequence[str]) -> dict | None:
        index = self._dataset.shard_of_scene.get(scene_id)
        if index is None:
            return None
        table = read_shard(self._dataset.shards["images"][index], ["image_id", *columns],
                           filters=[("scene_id", "=", scene_id)])
        if not table.num_rows:
            return None
        return table.sort_by([("image_id", "ascending")]).slice(0, 1).to_pylist()[0]

    def unusable(self) -> list[tuple[str, str]]:
        """(scene_id, why) of each listed scene that could not be loaded (``UnusableScene``)."""
        return [(sid, entry.reason) for sid, entry in self.scenes or () if isinstance(entry, UnusableScene)]

    def get(self, key: int) -> tuple[str, SceneSpec]:
        """Scene ``key`` (of the list, cyclically; else sampled with seed ``key``); an unusable one raises
        ``SceneUnusableError``."""
        if self.scenes is not None:
            scene_id, entry = self.scenes[key % len(self.scenes)]
            if isinstance(entry, UnusableScene):
                raise SceneUnusableError(scene_id, entry.reason)
            return scene_id, entry
        if self._sampler is None:
            cfg = self._sampler_config or SamplerConfig(category_split="held_out", split_name="unseen_class")
            self._sampler = SceneSampler(cfg)
        seed = int(key)
        return f"sampled-{self._sampler.config.category_split}-{seed}", self._sampler.sample(seed)

    def __len__(self) -> int:
        return len(self.scenes) if self.scenes is not None else 2**31 - 1


def _rgbd_frame(row: dict, where: str) -> RgbdFrame:
    """An ``images`` row (``RGBD_FRAME_COLUMNS``) as an RGB-D model's frame; null columns stay unknown."""
    if row["depth"] is not None:
        units = row["depth_units"]
        if units is None or not math.isclose(units, DEPTH_UNITS_M, rel_tol=1e-6):
            raise ValueError(f"{where}: depth_units is {units!r}, expected {DEPTH_UNITS_M} (millimetres)")
    pose = None if row["camera_to_base"] is None else np.asarray(row["camera_to_base"], dtype=np.float64)
    joints = None if row["capture_joints"] is None else np.asarray(row["capture_joints"], dtype=np.float64)
    return frame_from_encoded(row["data"], row["depth"], np.asarray(row["intrinsics"], dtype=np.float64), pose,
                              joints, where)


__all__ = ["RGBD_FRAME_COLUMNS", "ProblemScenes", "Scene", "SceneSourceError", "SceneUnusableError", "UnusableScene",
           "scenes_from_shards", "scenes_from_truth"]
