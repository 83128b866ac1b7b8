"""Where ``python -m planning.plan`` takes its one frame from: a ``FrameSource``.

A source reads one ``SourcedFrame``: the ``lapp_model.RgbdFrame`` LACO is conditioned on (colour,
aligned depth, the camera's pose in the robot base frame, the capture joints), the scene it comes
with when it has one (for the recording's table and objects; None for a camera), and a description
for ``plan.json``. ``EpisodeFrame`` reads frame ``K`` of an episode MCAP (``sim_render``'s, or a
real recording ``ingest_real`` wrote). A ROS bag recording or a live RealSense camera is one more
class with a ``read`` (issue 27's later parts); the planner never knows which it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from lapp_data.cli import UserInputError
from lapp_data.episode import read_episode
from lapp_data.image_codec import decode_colour
from lapp_data.shards import CAMERA_POSE_SOURCE, NOMINAL_CAMERA_POSE
from lapp_model import frame_from_arrays

if TYPE_CHECKING:
    from lapp_data.scene import SceneSpec
    from lapp_model import RgbdFrame


class FrameSourceError(UserInputError, ValueError):
    """A frame source cannot give the frame asked for (no such frame index, ...)."""


@dataclass(frozen=True)
class SourcedFrame:
    frame: RgbdFrame
    scene: SceneSpec | None
    """The scene the frame was taken in, when the source has one (the recording draws its table and objects)."""
    description: dict
    """What ``plan.json`` says the frame was: its source, file, index, and what it lacks."""


class FrameSource(Protocol):
    """One frame for one plan."""

    def read(self) -> SourcedFrame: ...


@dataclass(frozen=True)
class EpisodeFrame:
    """Frame ``index`` of the episode at ``path``: its camera pose moved into the robot base frame
    (none when the episode's producer says the pose is the rig's nominal one, as the shards leave it)."""

    path: Path
    index: int

    def read(self) -> SourcedFrame:
        episode = read_episode(Path(self.path))
        if not 0 <= self.index < len(episode.images):
            raise FrameSourceError(f"{self.path}: --frame {self.index}: the episode has {len(episode.images)} "
                                   f"frame(s) (0..{len(episode.images) - 1})")
        image = episode.images[self.index]
        camera = image.camera
        pose_known = episode.producer.get(CAMERA_POSE_SOURCE) != NOMINAL_CAMERA_POSE
        camera_to_base = (np.linalg.inv(episode.scene.robot.base_pose.matrix()) @ camera.pose.matrix()
                          if pose_known else None)
        colour = decode_colour(image.data, f"{self.path}: frame {self.index}: colour")
        capture = None if image.capture_joints is None else np.asarray(image.capture_joints, dtype=np.float64)
        frame = frame_from_arrays(colour, image.depth_mm, np.array([camera.fx, camera.fy, camera.cx, camera.cy]),
                                  camera_to_base, capture)
        lacks = [name for name, value in (("depth", image.depth_mm), ("camera pose", camera_to_base),
                                          ("capture joints", capture)) if value is None]
        return SourcedFrame(frame=frame, scene=episode.scene,
                            description=dict(source="episode", path=str(self.path), frame=self.index,
                                             episode_sha256=episode.sha256, source_kind=episode.scene.source,
                                             lacks=lacks))


__all__ = ["EpisodeFrame", "FrameSource", "FrameSourceError", "SourcedFrame"]
