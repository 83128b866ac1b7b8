"""The TinyRenderer renderer: camera maths, determinism, appearance, visibility, preview CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pybullet as pb
import pytest

from lapp_data.scene import CameraSpec, LightingSpec
from tests.support.scenes import make_scene


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LAPP_CACHE_DIR", str(tmp_path / "cache"))


def _world(spec):
    from lapp_sim.world import World

    return World(spec)


def _textured_scene(**table_changes):
    spec = make_scene()
    table = dataclasses.replace(spec.table, texture="checker", texture_seed=7)
    table = dataclasses.replace(table, **table_changes)
    floor = dataclasses.replace(spec.floor, texture="noise", texture_seed=11)
    return dataclasses.replace(spec, table=table, floor=floor)


def _add_marker(world, position, radius=0.012) -> int:
    c = world.client
    visual = pb.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=[1, 0, 0, 1], physicsClientId=c)
    return pb.createMultiBody(0.0, baseVisualShapeIndex=visual, basePosition=list(position), physicsClientId=c)


# -- basics ------------------------------------------------------------------------------------
def test_rendering_has_the_camera_shape_and_dtypes():
    from lapp_sim.render import render

    spec = _textured_scene()
    with _world(spec) as world:
        r = render(world)
        assert r.rgb.shape == (224, 224, 3) and r.rgb.dtype == np.uint8
        assert r.segmentation.shape == (224, 224) and r.segmentation.dtype == np.int32
        assert r.depth.shape == (224, 224) and r.depth.dtype == np.float32
        ids = set(np.unique(r.segmentation).tolist())
        assert {world.robot, world.table, world.floor} <= ids
        assert r.object_pixel_counts() == []
        assert r.pixel_count(world.robot) > 500
        assert 0.0 < r.visible_fraction(world.table) < 1.0

    wide = dataclasses.replace(spec.camera, width=96, height=64, cx=48.0, cy=32.0, fx=60.0, fy=60.0)
    with _world(spec) as world:
        r = render(world, camera=wide)
    assert r.rgb.shape == (64, 96, 3) and r.segmentation.shape == (64, 96)


def test_same_spec_renders_identical_pixels():
    from lapp_sim.render import render

    spec = _textured_scene()
    with _world(spec) as world:
        first = render(world)
        again = render(world)
    with _world(spec) as world:
        fresh = render(world)
    for other in (again, fresh):
        np.testing.assert_array_equal(first.rgb, other.rgb)
        np.testing.assert_array_equal(first.segmentation, other.segmentation)


def test_lighting_changes_pixels_not_segmentation():
    from lapp_sim.render import render

    spec = _textured_scene()
    dimmer = LightingSpec(direction=(-0.5, 0.4, 0.7), colour=(0.9, 0.85, 1.0), ambient=0.35, diffuse=0.5,
                          specular=0.0, shadow=True)
    no_shadow = dataclasses.replace(dimmer, shadow=False)
    with _world(spec) as world:
        base, lit, unshadowed = render(world), render(world, lighting=dimmer), render(world, lighting=no_shadow)
    assert np.abs(base.rgb.astype(int) - lit.rgb.astype(int)).mean() > 2.0
    assert np.count_nonzero(lit.rgb != unshadowed.rgb) > 100  # the arm casts a shadow
    np.testing.assert_array_equal(base.segmentation, lit.segmentation)


@pytest.mark.parametrize("change", [dict(texture="plain"), dict(texture="stripes"), dict(texture_seed=8),
                                    dict(rgb=(0.3, 0.5, 0.7))])
def test_table_appearance_changes_table_pixels(change):
    from lapp_sim.render import render

    with _world(_textured_scene()) as world:
        base = render(world)
        table = base.segmentation == world.table
    with _world(_textured_scene(**change)) as world:
        other = render(world)
    assert np.abs(base.rgb[table].astype(int) - other.rgb[table].astype(int)).mean() > 2.0


@pytest.mark.parametrize("texture", ["checker", "stripes", "noise"])
def test_textures_vary_around_the_base_colour(texture):
    from lapp_sim.render import texture_image

    rgb = (0.6, 0.45, 0.3)
    img = texture_image(rgb, texture, seed=3, extent_m=1.6)
    assert img.shape == (512, 512, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, texture_image(rgb, texture, seed=3, extent_m=1.6))
    assert not np.array_equal(img, texture_image(rgb, texture, seed=4, extent_m=1.6))
    mean = img.reshape(-1, 3).mean(axis=0) / 255.0
    np.testing.assert_allclose(mean, rgb, atol=0.08)
    assert img.reshape(-1, 3).std(axis=0).max() > 5.0  # an actual pattern
    assert texture_image(rgb, "plain", seed=3, extent_m=1.6) is None


def test_apply_appearance_loads_each_texture_once(tmp_path, monkeypatch):
    from lapp_sim import render as R

    loads = []
    real_load = pb.loadTexture
    monkeypatch.setattr(R.pb, "loadTexture", lambda *a, **k: loads.append(a) or real_load(*a, **k))
    spec = _textured_scene()
    with _world(spec) as world:
        first = R.apply_appearance(world)
        R.render(world)
        R.render(world)
        assert R.apply_appearance(world) == first
        assert set(first) == {world.table, world.floor}
    assert len(loads) == 2
    pngs = sorted((tmp_path / "cache" / "textures").glob("*.png"))
    assert len(pngs) == 2
    stamps = [p.stat().st_mtime_ns for p in pngs]
    with _world(spec) as world:  # a new world loads again, from the same cached files
        R.render(world)
    assert len(loads) == 4
    assert [p.stat().st_mtime_ns for p in sorted((tmp_path / "cache" / "textures").glob("*.png"))] == stamps


# -- camera maths ------------------------------------------------------------------------------
def test_look_at_camera_matches_pybullet_helpers():
    from lapp_sim.render import camera_matrices

    eye, target = (1.5, 0.1, 1.4), (0.2, -0.05, 0.0)
    cam = CameraSpec.look_at(eye, target, 42.0, 224, 224, near=0.05, far=5.0)
    view, proj = camera_matrices(cam)
    np.testing.assert_allclose(view, pb.computeViewMatrix(eye, target, (0, 0, 1)), atol=1e-5)
    np.testing.assert_allclose(proj, pb.computeProjectionMatrixFOV(42.0, 1.0, 0.05, 5.0), atol=1e-5)


def _off_centre_camera() -> CameraSpec:
    base = CameraSpec.look_at((1.5, 0.0, 1.5), (0.22, 0.0, 0.0), 42.0, 256, 224)
    return dataclasses.replace(base, fx=base.fy * 1.1, cx=0.42 * 256, cy=0.45 * 224)


_MARKERS = [(0.55, -0.3, 0.12), (0.85, 0.3, 0.05), (0.45, 0.12, 0.3), (0.9, -0.05, 0.03), (0.3, 0.45, 0.2)]


def test_matrices_reproduce_the_pinhole_projection():
    from lapp_sim.render import PIXEL_CENTRE, camera_matrices, project_points

    cam = _off_centre_camera()
    view, proj = (np.asarray(m).reshape(4, 4, order="F") for m in camera_matrices(cam))
    pts = np.asarray(_MARKERS)
    clip = np.c_[pts, np.ones(len(pts))] @ (proj @ view).T
    ndc = clip[:, :3] / clip[:, 3:]
    # Standard OpenGL window coordinates put pixel centres at +0.5.
    uv_gl = np.c_[(ndc[:, 0] + 1.0) * cam.width / 2.0, (1.0 - ndc[:, 1]) * cam.height / 2.0] - 0.5 + PIXEL_CENTRE
    np.testing.assert_allclose(uv_gl, project_points(cam, pts), atol=1e-6)
    assert np.all((-1 < ndc[:, 2]) & (ndc[:, 2] < 1))


@pytest.mark.parametrize("camera", ["look_at", "off_centre"])
def test_rendered_marker_lands_on_the_projected_pixel(camera):
    from lapp_sim.render import project_points, render

    spec = make_scene()
    cam = spec.camera if camera == "look_at" else _off_centre_camera()
    uv = project_points(cam, _MARKERS)
    assert np.all((uv > 10) & (uv < np.array([cam.width, cam.height]) - 10))
    with _world(spec) as world:
        markers = [_add_marker(world, p) for p in _MARKERS]
        r = render(world, camera=cam)
    world_to_cam = np.linalg.inv(cam.pose.matrix())
    for body, point, (u, v) in zip(markers, _MARKERS, uv):
        rows, cols = np.nonzero(r.segmentation == body)
        assert len(rows) >= 4, f"marker at {point} not rendered"
        # Pixel (row, col) covers [col, col + 1) x [row, row + 1): its centre is (col + .5, row + .5).
        # Half a pixel, not one: TinyRenderer's own half-pixel sampling offset must be compensated.
        assert abs(cols.mean() + 0.5 - u) <= 0.5 and abs(rows.mean() + 0.5 - v) <= 0.5, (point, u, v)
        z = (world_to_cam @ [*point, 1.0])[2]
        assert r.depth[rows, cols].min() == pytest.approx(z - 0.012, abs=0.01)


def test_principal_point_shifts_the_image():
    from lapp_sim.render import render

    spec = make_scene()
    cam = spec.camera
    shifted = dataclasses.replace(cam, cx=cam.cx + 20.0, cy=cam.cy - 10.0)
    with _world(spec) as world:
        a = render(world, camera=cam).segmentation
        b = render(world, camera=shifted).segmentation
    # Moving the principal point right/up by (20, -10) px moves the picture the same way.
    np.testing.assert_array_equal(a[20:-20, 20:-40], b[10:-30, 40:-20])


# -- sampled scenes ----------------------------------------------------------------------------
N_SCENES = 20
MIN_PIXELS = 10
MIN_VISIBLE_SHARE = 0.9


@pytest.mark.slow
def test_sampled_objects_are_visible():
    """Over 20 train scenes, >= 90 % of (scene, object) pairs show >= 10 pixels."""
    from lapp_sim.render import render_spec
    from lapp_sim.scene_sampler import SamplerConfig, SceneSampler

    sampler = SceneSampler(SamplerConfig())
    pairs, visible, hidden = 0, 0, []
    for seed in range(N_SCENES):
        spec = sampler.sample(seed)
        counts = render_spec(spec).object_pixel_counts()
        assert len(counts) == len(spec.objects)
        for obj, n in zip(spec.objects, counts):
            pairs += 1
            if n >= MIN_PIXELS:
                visible += 1
            else:
                hidden.append((seed, obj.category, n))
    share = visible / pairs
    print(f"\nvisible objects: {visible}/{pairs} = {share:.3f} (>= {MIN_PIXELS} px); hidden: {hidden}")
    assert share >= MIN_VISIBLE_SHARE, hidden


def test_preview_cli_writes_png_and_json(tmp_path):
    from PIL import Image

    from pipelines.preview import main, scene_seed

    out = tmp_path / "sheet" / "preview.png"
    assert main(["--seed", "3", "--scenes", "2", "--columns", "2", "--out", str(out)]) == 0
    image = Image.open(out)
    assert image.width > 2 * 224 and image.height > 224
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["args"]["scenes"] == 2 and record["sampler_config"]["category_split"] == "train"
    assert [s["seed"] for s in record["scenes"]] == [scene_seed(3, 0), scene_seed(3, 1)]
    from lapp_data.scene import SceneSpec

    for scene in record["scenes"]:
        spec = SceneSpec.from_dict(scene["spec"])
        assert spec.seed == scene["seed"]
        assert len(scene["object_pixel_counts"]) == len(spec.objects) == len(scene["objects"])
        assert scene["objects"][0].startswith(f"0 {spec.objects[0].colour} ")


def test_depth_and_mask_previews_are_readable_colours():
    from lapp_data.episode import SEGMENTATION_ROBOT
    from lapp_sim.render import DEPTH_PREVIEW_RANGE_MM, depth_preview, segmentation_preview

    near, far = DEPTH_PREVIEW_RANGE_MM
    depth = np.array([[0, near, (near + far) // 2, far, 60000]], dtype=np.uint16)
    rgb = depth_preview(depth)
    assert rgb.shape == (1, 5, 3) and rgb.dtype == np.uint8
    assert (rgb[0, 0] == 0).all()  # no reading is black
    brightness = rgb[0, 1:].astype(int).sum(axis=1)
    assert list(brightness) == sorted(brightness, reverse=True) and brightness[0] > brightness[-2]  # near is bright
    assert (rgb[0, 3] == rgb[0, 4]).all()  # beyond the range: the far colour
    mask = np.array([[0, 1, 2, SEGMENTATION_ROBOT]], dtype=np.uint16)
    colours = segmentation_preview(mask)[0]
    assert (colours[3] == 255).all() and (colours[0] == 40).all()
    assert len({tuple(c) for c in colours}) == 4  # background, two objects and the robot all differ


def test_preview_shows_depth_and_mask_beside_each_colour_tile(tmp_path):
    from PIL import Image

    from pipelines.preview import main

    out = tmp_path / "preview.png"
    assert main(["--seed", "1", "--scenes", "1", "--depth-noise", "none", "--out", str(out)]) == 0
    sheet = np.asarray(Image.open(out).convert("RGB"))
    gap, size = 4, 224
    colour, depth, mask = (sheet[gap:gap + size, gap + k * size:gap + (k + 1) * size] for k in range(3))
    assert sheet.shape[1] == 3 * size + 2 * gap
    # The mask's robot (white) lies where the depth panel reads something: it is one scene, three views.
    robot = (mask == 255).all(axis=2)
    assert robot.sum() > 500 and (depth[robot].sum(axis=1) > 0).mean() > 0.95
    assert not (colour == depth).all() and not (depth == mask).all()
