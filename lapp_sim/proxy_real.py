"""One proxy-real capture: a rig scene seen as a real D435 on that rig would see it.

This is the image half of the proxy-real domain (issue 14 item 2): each frame is rendered by the
second renderer (``lapp_sim.proxy_render``, OpenGL through EGL, lit from outside the training
range) from where the camera *really* stands, the calibration moved by a few mm and up to a degree,
and then carries the sensor's artefacts (``lapp_sim.sensor_artefacts``). What a recording would
hold is ``colour`` and ``depth_mm``; what its label file may say about the camera is the rig's
calibration (``calibrated_camera``), never the true pose: calibration error is part of the domain.
The ground truth (``true_camera``, ``segmentation``, the drawn ``artefacts``) is kept beside it
for labelling and for the dataset card.

``scene_labels`` writes the label file (``lapp_data.real_labels``' schema) as a careful person
would: what is on the table by category and colour name, the calibrated camera pose, the home
configuration, and for each joint state which objects (and whether the table) it touches, from
the simulator's ground truth. Object poses are left out: a person labelling a recording does not
measure them, and the real-data path must not depend on them.

Every draw comes from ``[spec.seed, PROXY_REAL_STREAM]``, so a scene's capture is remade alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from lapp_data.scene import CameraSpec, LightingSpec, SceneSpec
from lapp_data.specs import SpecError
from lapp_sim.proxy_render import EglWorld, ProxyRenderConfig, proxy_lighting, render_proxy
from lapp_sim.render import episode_segmentation
from lapp_sim.rig import RigConfig
from lapp_sim.sensor_artefacts import (
    FrameArtefacts,
    SensorArtefactConfig,
    draw_frame_artefacts,
    luminance_of,
    sensor_colour,
    sensor_depth,
)
from lapp_sim.world import World

TRUTH_SUFFIX = ".truth.json"
"""``NAME.truth.json`` beside a proxy recording ``NAME.bag``: its true scene (``SceneSpec`` JSON), which
no recording holds; read by ``planning`` (``--truth``) to pose and judge problems, never by ingest."""
PROXY_REAL_STREAM = 3
"""The scene seed's stream for the proxy capture, apart from streams 1 (frames, configurations) and
2 (twin depth noise) of ``lapp_sim.episodes``."""


@dataclass(frozen=True)
class ProxyRealConfig:
    frames_per_scene: int = 25
    """Frames per scene (the paper's real scenes have 20-30 images each)."""
    render: ProxyRenderConfig = field(default_factory=ProxyRenderConfig)
    artefacts: SensorArtefactConfig = field(default_factory=SensorArtefactConfig)

    def __post_init__(self) -> None:
        if isinstance(self.frames_per_scene, bool) or not isinstance(self.frames_per_scene, int) \
                or self.frames_per_scene < 1:
            raise SpecError(f"frames_per_scene: must be an integer >= 1, got {self.frames_per_scene!r}")


@dataclass(frozen=True)
class ProxyFrame:
    colour: np.ndarray
    """H x W x 3 uint8, as the camera delivers it (blur, exposure, white balance, noise, JPEG)."""
    depth_mm: np.ndarray
    """H x W uint16 millimetres aligned to ``colour``, 0 = no reading (the D435 model)."""
    calibrated_camera: CameraSpec
    """The rig's calibration: what a label file records as the camera."""
    true_camera: CameraSpec
    """Where the frame was rendered from (ground truth, not for the recording)."""
    segmentation: np.ndarray
    """The true mask in the episode's convention (``episode_segmentation``), for labelling."""
    lighting: LightingSpec
    artefacts: FrameArtefacts


def capture_scene(spec: SceneSpec, rig: RigConfig, config: ProxyRealConfig) -> list[ProxyFrame]:
    """``config.frames_per_scene`` proxy-real frames of ``spec`` (a scene of ``rig``)."""
    rng = np.random.default_rng([int(spec.seed), PROXY_REAL_STREAM])
    calibrated = rig.camera.camera_spec()
    frames = []
    with EglWorld(spec) as world:
        for _ in range(config.frames_per_scene):
            artefacts = draw_frame_artefacts(calibrated.pose, rng, config.artefacts)
            lighting = proxy_lighting(rng, config.render)
            true_camera = replace(calibrated, pose=artefacts.true_pose)
            rendering = render_proxy(world, true_camera, lighting)
            frames.append(ProxyFrame(
                colour=sensor_colour(rendering.rgb, artefacts, rng, config.artefacts),
                depth_mm=sensor_depth(rendering.depth, true_camera.far, rng, config.artefacts,
                                      luminance_of(rendering.rgb)),
                calibrated_camera=calibrated, true_camera=true_camera,
                segmentation=episode_segmentation(rendering.segmentation, rendering.object_ids, world.robot),
                lighting=lighting, artefacts=artefacts))
    return frames


def scene_labels(spec: SceneSpec, calibrated_camera: CameraSpec, joints: np.ndarray, joint_states: dict,
                 split: str | None = None) -> dict:
    """The label file of a proxy recording of ``spec`` (plain data for YAML; module docstring):
    ``joints`` (S x 7, radians) are the states labelled, in the order the recording's
    ``joint_states`` source (``{"topic": ...}`` or ``{"csv": ...}``) holds them; ``split``
    (``train`` / ``val`` / ``test``), the recording's dataset split as its label file pins it."""
    joints = np.atleast_2d(np.asarray(joints, dtype=np.float64))
    with World(spec) as world:
        truth = world.query(joints)
    pose = calibrated_camera.pose
    return {
        "robot": spec.robot.name,
        "objects": [{"category": obj.category, "colour": obj.colour} for obj in spec.objects],
        "frames": "all",
        "joint_states": dict(joint_states),
        "contacts": [[bool(flag) for flag in row] for row in truth.object_collision],
        "table_contacts": [bool(flag) for flag in truth.table_collision],
        "camera_pose": {"position": [float(v) for v in pose.position],
                        "orientation": [float(v) for v in pose.orientation]},
        "home": [float(v) for v in spec.robot.home],
        **({} if split is None else {"split": split}),
    }


__all__ = ["PROXY_REAL_STREAM", "TRUTH_SUFFIX", "ProxyFrame", "ProxyRealConfig", "capture_scene", "scene_labels"]
