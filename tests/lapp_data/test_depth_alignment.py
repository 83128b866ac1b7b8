"""lapp_data.depth_alignment against a plain per-pixel loop, the identity, and bad input; the one
conversion of bag intrinsics to a CameraSpec."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lapp_data.depth_alignment import PinholeIntrinsics, RigidTransform, align_depth_to_colour, camera_spec
from lapp_data.point_map import DepthError, project_to_camera
from lapp_data.scene import Pose

D435_DEPTH = PinholeIntrinsics(width=640, height=480, fx=386.2, fy=385.7, cx=319.4, cy=241.3)
D435_COLOUR = PinholeIntrinsics(width=424, height=240, fx=307.9, fy=308.4, cx=213.6, cy=121.2)
BASELINE = RigidTransform(rotation=Rotation.from_rotvec(np.radians(2.0) * np.array([0.3, 0.9, 0.3])
                                                        / np.linalg.norm([0.3, 0.9, 0.3])).as_matrix(),
                          translation=np.array([0.015, 0.0004, -0.0006]))
"""15 mm to the side and turned 2 degrees: enough parallax to hide background behind the near plane."""


def _scaled(intrinsics: PinholeIntrinsics, factor: float) -> PinholeIntrinsics:
    return PinholeIntrinsics(width=round(intrinsics.width * factor), height=round(intrinsics.height * factor),
                             fx=intrinsics.fx * factor, fy=intrinsics.fy * factor,
                             cx=intrinsics.cx * factor, cy=intrinsics.cy * factor)


def _two_planes(intrinsics: PinholeIntrinsics, near_mm: int = 600, far_mm: int = 1500) -> np.ndarray:
    """A far wall, a slanted near board in the middle, and a few holes (mm, 16UC1)."""
    h, w = intrinsics.height, intrinsics.width
    rows, cols = np.mgrid[0:h, 0:w]
    depth = np.full((h, w), far_mm, dtype=np.float64) + 0.2 * rows * (480 / h)
    board = (cols > w * 0.35) & (cols < w * 0.7) & (rows > h * 0.3) & (rows < h * 0.75)
    depth[board] = near_mm + 0.3 * (cols[board] - w * 0.35) * (640 / w)
    depth[(rows // 7 + cols // 11) % 17 == 0] = 0
    return np.rint(depth).astype(np.uint16)


def _reference(depth, depth_units, d: PinholeIntrinsics, c: PinholeIntrinsics, extrinsic: RigidTransform,
               pc: float = 0.0):
    """The alignment written out pixel by pixel, with the module docstring's rules."""
    r = [[float(v) for v in row] for row in extrinsic.rotation]
    t = [float(v) for v in extrinsic.translation]
    nearest = {}
    writes = {}
    for row in range(d.height):
        for col in range(d.width):
            if depth[row, col] == 0:
                continue
            z = float(depth[row, col]) * depth_units
            u, v = col + pc, row + pc

            def to_colour(du, dv, u=u, v=v, z=z):
                x = (u + du - d.cx) / d.fx * z
                y = (v + dv - d.cy) / d.fy * z
                p = [r[i][0] * x + r[i][1] * y + r[i][2] * z + t[i] for i in range(3)]
                if not p[2] > 0:
                    return p[2], None
                return p[2], (c.fx * p[0] / p[2] + c.cx - pc, c.fy * p[1] / p[2] + c.cy - pc)

            z_c, _ = to_colour(0.0, 0.0)
            z_a, a = to_colour(-0.5, -0.5)
            z_b, b = to_colour(0.5, 0.5)
            if not (z_c > 0 and z_a > 0 and z_b > 0):
                continue
            x0, x1 = math.ceil(min(a[0], b[0])), math.ceil(max(a[0], b[0])) - 1
            y0, y1 = math.ceil(min(a[1], b[1])), math.ceil(max(a[1], b[1])) - 1
            for y in range(max(y0, 0), min(y1, c.height - 1) + 1):
                for x in range(max(x0, 0), min(x1, c.width - 1) + 1):
                    writes.setdefault((y, x), set()).add(z_c)
                    if (y, x) not in nearest or z_c < nearest[(y, x)]:
                        nearest[(y, x)] = z_c
    out = np.zeros((c.height, c.width), dtype=np.uint16)
    for (y, x), z_c in nearest.items():
        mm = round(z_c * 1000.0)
        out[y, x] = mm if 0 < mm <= 65535 else 0
    contested = sum(1 for zs in writes.values() if max(zs) - min(zs) > 0.1)
    return out, contested


@pytest.mark.parametrize("depth_scale, colour_scale", [(0.25, 0.25), (0.125, 0.5)],
                         ids=["depth finer than colour", "colour finer than depth"])
def test_alignment_equals_a_per_pixel_loop(depth_scale, colour_scale):
    d, c = _scaled(D435_DEPTH, depth_scale), _scaled(D435_COLOUR, colour_scale)
    depth = _two_planes(d)
    expected, contested = _reference(depth, 0.001, d, c, BASELINE)
    aligned = align_depth_to_colour(depth, encoding="16UC1", depth_units=0.001, depth_intrinsics=d,
                                    colour_intrinsics=c, depth_to_colour=BASELINE)
    assert contested > 5, "the scene must make the z-buffer choose between the two planes"
    assert aligned.shape == (c.height, c.width) and aligned.dtype == np.uint16
    np.testing.assert_array_equal(aligned, expected)
    assert 0.7 < (aligned > 0).mean() < 1.0


def test_full_size_alignment_puts_both_planes_where_they_belong():
    depth = _two_planes(D435_DEPTH)
    aligned = align_depth_to_colour(depth, encoding="16UC1", depth_units=0.001, depth_intrinsics=D435_DEPTH,
                                    colour_intrinsics=D435_COLOUR, depth_to_colour=BASELINE)
    assert aligned.shape == (240, 424) and (aligned > 0).mean() > 0.85
    values = aligned[aligned > 0]
    near, far = values[values < 1000], values[values >= 1000]
    assert near.size > 0.1 * values.size and far.size > 0.5 * values.size
    # The 2 degree turn changes depth by at most tan(2 deg) x the lateral extent plus the baseline.
    assert 550 < near.min() and near.max() < 850 and 1400 < far.min() and far.max() < 1700


@pytest.mark.parametrize("encoding", ["16UC1", "mono16"])
def test_identical_cameras_return_the_input(encoding):
    d = _scaled(D435_DEPTH, 0.25)
    depth = _two_planes(d)
    same = RigidTransform(rotation=np.eye(3), translation=np.zeros(3))
    aligned = align_depth_to_colour(depth, encoding=encoding, depth_units=0.001, depth_intrinsics=d,
                                    colour_intrinsics=d, depth_to_colour=same)
    np.testing.assert_array_equal(aligned, depth)


def test_camera_spec_sees_a_point_where_the_camera_info_K_does():
    """K (OpenCV: pixel 0's centre at 0) and the CameraSpec made from it put a 3-D point in the same pixel."""
    k = D435_COLOUR
    pose = Pose((0.4, -0.2, 1.1), tuple(Rotation.from_euler("xyz", [2.6, 0.1, -0.3]).as_quat()))
    spec = camera_spec(k, pose)
    assert (spec.width, spec.height, spec.fx, spec.fy) == (k.width, k.height, k.fx, k.fy)
    assert (spec.cx, spec.cy) == (k.cx + 0.5, k.cy + 0.5)
    rng = np.random.default_rng(0)
    optical = np.c_[rng.uniform(-0.4, 0.4, (50, 2)), rng.uniform(0.5, 2.0, 50)]
    world = optical @ pose.matrix()[:3, :3].T + pose.matrix()[:3, 3]
    by_k = np.c_[k.fx * optical[:, 0] / optical[:, 2] + k.cx, k.fy * optical[:, 1] / optical[:, 2] + k.cy]
    np.testing.assert_allclose(project_to_camera(world, spec).pixels, by_k, atol=1e-9)
    assert (np.rint(project_to_camera(world, spec).pixels) == np.rint(by_k)).all()


def test_distorted_depth_intrinsics_are_refused():
    d = PinholeIntrinsics(**{**_scaled(D435_DEPTH, 0.125).__dict__, "distortion_model": "plumb_bob",
                             "distortion": (0.1, 0.0, 0.0, 0.0, 0.0)})
    with pytest.raises(DepthError, match=r"^depth_intrinsics\.distortion: the depth stream must be undistorted, "
                                         r"got plumb_bob \[0\.1, 0\.0, 0\.0, 0\.0, 0\.0\]"):
        _align(depth_intrinsics=d)


def test_depth_units_and_32FC1_metres_are_converted_to_millimetres():
    d = _scaled(D435_DEPTH, 0.25)
    same = RigidTransform(rotation=np.eye(3), translation=np.zeros(3))
    tenths = _two_planes(d, near_mm=6000, far_mm=15000)  # a D405-style 0.1 mm unit
    aligned = align_depth_to_colour(tenths, encoding="16UC1", depth_units=0.0001, depth_intrinsics=d,
                                    colour_intrinsics=d, depth_to_colour=same)
    np.testing.assert_array_equal(aligned, np.rint(tenths * 0.0001 * 1000.0).astype(np.uint16))

    metres = (_two_planes(d) / 1000.0).astype(np.float32)
    metres[0, :5] = [np.nan, np.inf, -1.0, 0.0, 0.25]
    aligned = align_depth_to_colour(metres, encoding="32FC1", depth_units=None, depth_intrinsics=d,
                                    colour_intrinsics=d, depth_to_colour=same)
    expected = np.rint(np.nan_to_num(metres.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * 1000)
    np.testing.assert_array_equal(aligned, np.clip(expected, 0, None).astype(np.uint16))


# -- bad input ------------------------------------------------------------------------------------
def _align(depth=None, encoding="16UC1", depth_units=0.001, depth_intrinsics=None, colour_intrinsics=None,
           depth_to_colour=BASELINE):
    d = depth_intrinsics or _scaled(D435_DEPTH, 0.125)
    return align_depth_to_colour(_two_planes(d) if depth is None else depth, encoding=encoding,
                                 depth_units=depth_units, depth_intrinsics=d,
                                 colour_intrinsics=colour_intrinsics or _scaled(D435_COLOUR, 0.25),
                                 depth_to_colour=depth_to_colour)


@pytest.mark.parametrize("units, message", [
    (0.0, "depth_units: must be positive metres per unit, got 0.0"),
    (-0.001, "depth_units: must be positive metres per unit, got -0.001"),
    (float("nan"), "depth_units: must be positive metres per unit, got nan"),
    (None, "depth_units: missing"),
])
def test_unusable_depth_units_are_refused(units, message):
    with pytest.raises(DepthError, match="^" + message.replace(".", r"\.")):
        _align(depth_units=units)


@pytest.mark.parametrize("rotation, words", [
    (np.diag([1.0, 1.0, -1.0]), "det = -1"),
    (np.eye(3) * 1.00001, "not a rotation"),
    (Rotation.from_rotvec([0.0, 0.03, 0.0]).as_matrix() + np.array([[0, 2e-6, 0], [0, 0, 0], [0, 0, 0]]),
     "not a rotation"),
    (np.eye(2), "must be a finite 3 x 3 matrix"),
])
def test_an_extrinsic_that_is_not_a_rotation_is_refused(rotation, words):
    with pytest.raises(DepthError, match=r"^depth_to_colour\.rotation: .*" + words):
        _align(depth_to_colour=RigidTransform(rotation=rotation, translation=np.zeros(3)))


def test_an_almost_rotation_within_the_tolerance_is_accepted():
    rotation = np.eye(3) + np.array([[0, 1e-7, 0], [-1e-7, 0, 0], [0, 0, 0]])
    _align(depth_to_colour=RigidTransform(rotation=rotation, translation=np.zeros(3)))


def test_a_depth_image_of_another_size_than_its_intrinsics_is_refused():
    with pytest.raises(DepthError, match=r"^depth: shape \(60, 81\) does not match depth_intrinsics' 60 x 80"):
        _align(depth=np.zeros((60, 81), dtype=np.uint16))


@pytest.mark.parametrize("field, value", [("width", 0), ("fx", -1.0), ("cy", float("inf"))])
def test_impossible_intrinsics_are_refused(field, value):
    bad = PinholeIntrinsics(**{**_scaled(D435_COLOUR, 0.25).__dict__, field: value})
    with pytest.raises(DepthError, match=rf"^colour_intrinsics\.{field}: .*got {value}"):
        _align(colour_intrinsics=bad)


@pytest.mark.parametrize("encoding, dtype, units, words", [
    ("16UC1", np.float32, 0.001, "encoding: 16UC1 depth must be uint16"),
    ("32FC1", np.uint16, None, "encoding: 32FC1 depth must be float32"),
    ("32FC1", np.float32, 0.001, "depth_units: 32FC1 depth is in metres and takes none, got 0.001"),
    ("mono8", np.uint16, 0.001, "encoding: unknown depth encoding 'mono8'"),
])
def test_encodings_must_match_the_data(encoding, dtype, units, words):
    with pytest.raises(DepthError, match="^" + words.replace(".", r"\.")):
        _align(depth=np.zeros((60, 80), dtype=dtype), encoding=encoding, depth_units=units)
