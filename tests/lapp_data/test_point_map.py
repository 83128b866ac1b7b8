"""lapp_data.point_map: depth + camera -> base-frame points, the inverse projection, and a rendered scene."""

from __future__ import annotations

import numpy as np
import pytest

from lapp_data.point_map import (
    CAMERA_SPEC_PIXEL_CENTRE,
    DepthError,
    metres_to_depth_image,
    point_map,
    project_to_camera,
)
from lapp_data.scene import CameraSpec, ObjectSpec, Pose

LOOKING_DOWN = Pose((0.3, 0.1, 1.2), (1.0, 0.0, 0.0, 0.0))
"""Optical frame 1.2 m above the base, turned half a turn about x: z points straight down."""


def _camera(pose: Pose = LOOKING_DOWN, width: int = 64, height: int = 48) -> CameraSpec:
    return CameraSpec(width=width, height=height, fx=70.0, fy=66.0, cx=30.5, cy=25.0, pose=pose)


def test_a_constant_depth_under_a_downward_camera_is_a_horizontal_plane():
    camera = _camera()
    depth = np.full((camera.height, camera.width), 800, dtype=np.uint16)
    points, valid = point_map(depth, camera)
    assert points.shape == (48, 64, 3) and valid.all()
    rows, cols = np.mgrid[0:48, 0:64]
    c = CAMERA_SPEC_PIXEL_CENTRE
    np.testing.assert_allclose(points[..., 2], 1.2 - 0.8, atol=1e-12)
    np.testing.assert_allclose(points[..., 0], 0.3 + (cols + c - 30.5) / 70.0 * 0.8, atol=1e-12)
    np.testing.assert_allclose(points[..., 1], 0.1 - (rows + c - 25.0) / 66.0 * 0.8, atol=1e-12)


def test_a_tilted_camera_sees_the_ground_plane_at_height_zero():
    camera = CameraSpec.look_at((1.4, -0.3, 0.9), (0.3, 0.1, 0.0), 50.0, 80, 60)
    rotation, eye = camera.pose.matrix()[:3, :3], np.asarray(camera.pose.position)
    rows, cols = np.mgrid[0:60, 0:80]
    rays = np.stack([(cols + 0.5 - camera.cx) / camera.fx, (rows + 0.5 - camera.cy) / camera.fy,
                     np.ones(cols.shape)], axis=-1)
    down = (rays @ rotation.T)[..., 2]
    z_m = np.where(down < 0, -eye[2] / np.where(down < 0, down, -1.0), 0.0)  # optical depth to z = 0
    depth = metres_to_depth_image(z_m)
    points, valid = point_map(depth, camera)
    assert valid.mean() > 0.9
    # A reading off by at most 0.5 mm along a ray moves its height by less than that.
    assert np.abs(points[valid][:, 2]).max() < 0.5e-3


def test_pixel_to_point_to_pixel_is_the_identity_and_keeps_the_depth():
    camera = CameraSpec.look_at((1.0, 0.5, 1.1), (0.2, 0.0, 0.1), 45.0, 40, 30)
    rng = np.random.default_rng(3)
    depth = rng.integers(200, 4000, size=(30, 40)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0
    points, valid = point_map(depth, camera)
    pixels, z = project_to_camera(points[valid], camera)
    rows, cols = np.nonzero(valid)
    np.testing.assert_allclose(pixels, np.c_[cols, rows], atol=1e-9)
    np.testing.assert_allclose(z, depth[valid] / 1000.0, atol=1e-12)
    np.testing.assert_array_equal(metres_to_depth_image(z), depth[valid])


def test_zero_readings_are_masked_and_have_no_point():
    camera = _camera()
    depth = np.full((48, 64), 1000, dtype=np.uint16)
    depth[10:20, 5:9] = 0
    points, valid = point_map(depth, camera)
    np.testing.assert_array_equal(valid, depth > 0)
    assert np.isnan(points[~valid]).all() and np.isfinite(points[valid]).all()


def test_points_behind_the_camera_do_not_project():
    pixels, z = project_to_camera(np.array([[0.3, 0.1, 1.5], [0.3, 0.1, 0.7]]), _camera())
    assert np.isnan(pixels[0]).all() and z[0] < 0
    np.testing.assert_allclose(pixels[1], [30.0, 24.5])
    np.testing.assert_allclose(z[1], 0.5)


def test_metres_to_depth_image_drops_what_16_bits_cannot_hold():
    z = np.array([np.nan, -1.0, 0.0, 0.0004, 0.0006, 1.2344, 65.535, 65.536, np.inf])
    np.testing.assert_array_equal(metres_to_depth_image(z), [0, 0, 0, 0, 1, 1234, 65535, 0, 0])


@pytest.mark.parametrize("depth, words", [
    (np.zeros((48, 64), dtype=np.float32), "dtype float32"),
    (np.zeros((64, 48), dtype=np.uint16), "shape (64, 48)"),
])
def test_a_depth_image_that_does_not_fit_the_camera_is_refused(depth, words):
    with pytest.raises(DepthError, match=r"^depth: .*" + words.replace("(", r"\(").replace(")", r"\)")):
        point_map(depth, _camera())


def test_the_pixel_centre_is_the_renderers():
    from lapp_sim.render import PIXEL_CENTRE

    assert CAMERA_SPEC_PIXEL_CENTRE == PIXEL_CENTRE


# -- a rendered scene ---------------------------------------------------------------------------
BOX = ObjectSpec(category="cheez-it", instance=0, colour="red", rgb=(0.8, 0.1, 0.1),
                 pose=Pose((0.45, 0.08, 0.0), (0.0, 0.0, 0.3826834, 0.9238795)))
"""A single-box catalog object, turned 45 degrees about the vertical."""
TOLERANCE_M = 5e-3


@pytest.fixture
def rendered(tmp_path, monkeypatch):
    from lapp_sim.render import render
    from lapp_sim.world import World, object_geometry
    from tests.support.scenes import make_scene

    monkeypatch.setenv("LAPP_CACHE_DIR", str(tmp_path / "cache"))
    spec = make_scene((BOX,))
    with World(spec) as world:
        rendering = render(world)
        ids = {"table": world.table, "object": world.objects[0]}
    return spec, rendering, ids, object_geometry(BOX)


def test_rendered_table_points_lie_on_the_table_top(rendered):
    spec, rendering, ids, _ = rendered
    points, valid = point_map(metres_to_depth_image(rendering.depth), spec.camera)
    table = (rendering.segmentation == ids["table"]) & valid
    xy = points[table][:, :2] - np.asarray(spec.table.pose.position[:2])
    half = np.asarray(spec.table.size[:2]) / 2 - 0.01
    on_top = (np.abs(xy) <= half).all(axis=1)  # the rest is the table's front edge, seen side on
    assert table.sum() > 5000 and on_top.mean() > 0.95
    heights = points[table][on_top][:, 2]
    assert np.abs(heights - spec.table.pose.position[2]).max() < TOLERANCE_M


def test_rendered_object_points_lie_in_the_object(rendered):
    spec, rendering, ids, geometry = rendered
    (part,) = geometry.parts
    assert part.kind == "box"
    points, valid = point_map(metres_to_depth_image(rendering.depth), spec.camera)
    mine = (rendering.segmentation == ids["object"]) & valid
    assert mine.sum() > 300
    object_to_base = BOX.pose.matrix() @ Pose(part.position, part.orientation).matrix()
    base_to_part = np.linalg.inv(object_to_base)
    local = points[mine] @ base_to_part[:3, :3].T + base_to_part[:3, 3]
    outside = np.abs(local) - np.asarray(part.half_extents)
    assert outside.max() < TOLERANCE_M
    # And the points are on the box's surface, not merely inside it.
    assert np.abs(outside.max(axis=1)).max() < TOLERANCE_M
