"""The objectness target marks the patches where the renderer actually drew the objects."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LAPP_CACHE_DIR", str(tmp_path / "cache"))


def test_object_centre_patches_hold_the_rendered_objects():
    from lapp_model.rgb.image_targets import object_patch_targets
    from lapp_sim.render import render
    from lapp_sim.scene_sampler import SceneSampler
    from lapp_sim.world import World

    grid, hits, total = 8, 0, 0
    sampler = SceneSampler()
    for seed in range(6):
        spec = sampler.sample(seed)
        target = object_patch_targets(spec, grid).reshape(grid, grid)
        with World(spec) as world:
            seg = render(world).segmentation
            bodies = list(world.objects)
        h, w = seg.shape
        for body in bodies:
            rows, cols = np.nonzero(seg == body)
            if not len(rows):
                continue  # hidden behind the arm or another object
            total += 1
            # the patch holding most of the object's pixels is marked (or, for an object cut by a
            # patch border, a neighbour of it)
            cells = np.bincount((rows * grid // h) * grid + cols * grid // w, minlength=grid * grid)
            r, c = divmod(int(cells.argmax()), grid)
            hits += bool(target[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2].any())
        assert target.sum() <= len(spec.objects)
    assert total >= 15 and hits / total >= 0.9


def test_scenes_without_object_poses_have_no_target():
    import dataclasses

    from lapp_model.rgb.image_targets import object_patch_targets
    from lapp_sim.scene_sampler import SceneSampler

    spec = SceneSampler().sample(0)
    unposed = dataclasses.replace(spec, objects=tuple(dataclasses.replace(o, pose=None) for o in spec.objects))
    assert object_patch_targets(unposed, 8) is None
