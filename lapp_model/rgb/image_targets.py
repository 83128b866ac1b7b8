"""Where the objects are in the image: a training-only target for from-scratch image towers.

LACO learns what the image says about collisions only through the collision labels. A
pretrained CLIP tower already encodes objects; a tower trained from scratch on a few
hundred scenes does not, and the collision loss alone never teaches it: with nothing
useful in the image tokens the state token learns to ignore them, and without the state
token looking the tokens get no gradient. (Measured on the default dataset: every
from-scratch variant scored what a network given *no* image scores.) An auxiliary
per-patch "is an object's centre here" target, from the scene's own camera and object
poses, breaks that deadlock. It is used in training only and is not part of the model.
"""

from __future__ import annotations

import numpy as np

from lapp_data.scene import SceneSpec


def object_patch_targets(scene: SceneSpec, grid: int, lift: float = 0.04) -> np.ndarray | None:
    """``(grid * grid,)`` float32, 1 where a patch holds the projection of an object's
    centre (its pose lifted by ``lift`` metres: poses sit on the table), row-major like
    the ViT's patch tokens. ``None`` when no object has a pose (real scenes): such images
    simply get no auxiliary loss."""
    cam = scene.camera
    points = [np.asarray(o.pose.position, dtype=np.float64) + (0.0, 0.0, lift)
              for o in scene.objects if o.pose is not None]
    if not points:
        return None
    camera_from_world = np.linalg.inv(cam.pose.matrix())
    p = (camera_from_world[:3, :3] @ np.stack(points).T).T + camera_from_world[:3, 3]
    target = np.zeros(grid * grid, dtype=np.float32)
    front = p[:, 2] > 1e-6
    u = cam.fx * p[front, 0] / p[front, 2] + cam.cx
    v = cam.fy * p[front, 1] / p[front, 2] + cam.cy
    inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    col = (u[inside] / cam.width * grid).astype(int)
    row = (v[inside] / cam.height * grid).astype(int)
    target[row * grid + col] = 1.0
    return target


def image_patch_targets(scene_json: dict[str, str], image_scene: list[str], grid: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Targets for every image of a dataset: ``(n_images, grid * grid)`` and a ``(n_images,)``
    mask of the images that have one. Scenes are parsed once each."""
    per_scene: dict[str, np.ndarray | None] = {}
    targets = np.zeros((len(image_scene), grid * grid), dtype=np.float32)
    has = np.zeros(len(image_scene), dtype=bool)
    for i, sid in enumerate(image_scene):
        if sid not in per_scene:
            per_scene[sid] = object_patch_targets(SceneSpec.from_json(scene_json[sid], f"scene {sid}"), grid)
        if per_scene[sid] is not None:
            targets[i], has[i] = per_scene[sid], True
    return targets, has
