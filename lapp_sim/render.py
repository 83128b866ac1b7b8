"""Headless rendering of a ``World`` with pybullet's TinyRenderer (CPU, no display).

Rendering is a pure function of the ``SceneSpec``: the camera (OpenCV pose + pinhole
intrinsics), the light and the table/floor appearance are all read from the spec, where
the sampler has already drawn every bit of domain randomisation. The same spec therefore
always gives the same pixels.

Camera conventions
------------------
``CameraSpec.pose`` is the optical frame in the world, OpenCV style (x right, y down,
z forward). OpenGL (and pybullet's view matrix) uses x right, y up, z backward, so the
view matrix is ``diag(1, -1, -1, 1) @ inv(pose)``.

Pixel coordinates follow the convention that makes ``CameraSpec.look_at``'s
``cx = width / 2`` the exact image centre: the image spans ``u in [0, width]``,
``v in [0, height]`` (v down), and pixel ``(row, col)`` covers ``[col, col + 1) x
[row, row + 1)``, its centre at ``(col + 0.5, row + 0.5)``. A world point that projects
to ``(u, v) = K (X / Z)`` therefore lands in pixel ``(floor(v), floor(u))``. (Strict
OpenCV puts pixel centres at integers; set ``PIXEL_CENTRE`` to 0 for that.) Off-centre
principal points and ``fx != fy`` are supported exactly (an off-axis frustum).

``camera_matrices`` gives the exact matrices for a standard OpenGL rasteriser (pixel
centres at half-integer window coordinates). TinyRenderer samples at integer window
coordinates and flips rows with ``height - 1 - j``, i.e. with those matrices its picture
lands half a pixel right of and half a pixel above where it belongs; ``render`` compensates (``camera_matrices(...,
renderer=pb.ER_TINY_RENDERER)``) so the rendered pixels follow the convention above.

Textures
--------
Table and floor textures (``checker``, ``stripes``, ``noise``; ``plain`` is the bare
colour) are procedural images generated in numpy from ``(rgb, texture, texture_seed)``,
a variation around the base colour, written once as PNG into the cache (named by a hash
of what determines their pixels) and applied with ``loadTexture`` + ``changeVisualShape``.
Pattern sizes (checker cell, stripe period, noise feature) are drawn in metres, so a
checker square on the 8 m floor and on the 1.6 m table top are comparable in size.
"""

from __future__ import annotations

import hashlib
import io
import logging
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from lapp_data.cache import cache_dir
from lapp_data.episode import SEGMENTATION_ROBOT
from lapp_data.files import write_bytes_atomic
from lapp_data.point_map import CAMERA_SPEC_PIXEL_CENTRE
from lapp_data.scene import DEFAULT_FLOOR, DEFAULT_LIGHTING, CameraSpec, LightingSpec
from lapp_sim.world import World

log = logging.getLogger(__name__)

TEXTURE_SIZE = 512
"""Texture images are TEXTURE_SIZE x TEXTURE_SIZE pixels (1.6 cm per texel on the 8 m floor)."""
TEXTURE_VERSION = 1
"""Part of every cached texture's name: bump it when ``texture_image`` changes."""
FLOOR_EXTENT = 8.0
"""Side length (m) of the floor box ``World`` builds (half extents 4 x 4)."""
LIGHT_DISTANCE = 3.0
"""How far (m) along ``LightingSpec.direction`` TinyRenderer places the light for shadows."""

PIXEL_CENTRE = CAMERA_SPEC_PIXEL_CENTRE
"""The ``u`` (``v``) coordinate of the centre of pixel column (row) 0 (``CameraSpec``'s convention)."""

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


# -- camera ----------------------------------------------------------------------------------
def view_matrix(camera: CameraSpec) -> np.ndarray:
    """4 x 4 world -> OpenGL-camera transform (row-major numpy)."""
    cam_to_world = camera.pose.matrix()
    return _GL_FROM_CV @ np.linalg.inv(cam_to_world)


def projection_matrix(camera: CameraSpec, renderer: int | None = None) -> np.ndarray:
    """4 x 4 OpenGL projection reproducing the pinhole ``K`` of ``camera`` (row-major).

    With OpenGL camera coordinates ``(x, y, z)`` (OpenCV ``X = x, Y = -y, Z = -z``) and
    ``u' = u + 0.5 - PIXEL_CENTRE`` (``v'`` alike), ``u = fx X / Z + cx`` maps to
    ``x_ndc = 2 u' / W - 1`` and ``v = fy Y / Z + cy`` to ``y_ndc = 1 - 2 v' / H`` (row 0
    at the top of the image). ``renderer=pb.ER_TINY_RENDERER`` adds TinyRenderer's
    sampling offset (see the module docstring).
    """
    w, h = float(camera.width), float(camera.height)
    n, f = float(camera.near), float(camera.far)
    cx = camera.cx + 0.5 - PIXEL_CENTRE
    cy = camera.cy + 0.5 - PIXEL_CENTRE
    if renderer == pb.ER_TINY_RENDERER:
        cx, cy = cx - 0.5, cy + 0.5
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * camera.fx / w
    p[0, 2] = 1.0 - 2.0 * cx / w
    p[1, 1] = 2.0 * camera.fy / h
    p[1, 2] = 2.0 * cy / h - 1.0
    p[2, 2] = -(f + n) / (f - n)
    p[2, 3] = -2.0 * f * n / (f - n)
    p[3, 2] = -1.0
    return p


def _column_major(m: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(m).flatten(order="F")]


def camera_matrices(camera: CameraSpec, renderer: int | None = None) -> tuple[list[float], list[float]]:
    """pybullet's ``(viewMatrix, projectionMatrix)``: column-major 16-float lists.

    Exact for a standard OpenGL rasteriser; pass ``renderer=pb.ER_TINY_RENDERER`` for the
    matrices ``render`` gives TinyRenderer (half a pixel apart, see the module docstring).
    """
    return _column_major(view_matrix(camera)), _column_major(projection_matrix(camera, renderer))


def project_points(camera: CameraSpec, points) -> np.ndarray:
    """OpenCV pinhole projection of world points (N x 3) to pixel coordinates (N x 2, u v).

    Points behind the camera get NaN.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    world_to_cam = np.linalg.inv(camera.pose.matrix())
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    uv = np.full((len(pts), 2), np.nan)
    front = cam[:, 2] > 0
    hom = cam[front] @ camera.intrinsic_matrix().T
    uv[front] = hom[:, :2] / hom[:, 2:3]
    return uv


# -- textures -------------------------------------------------------------------------------
def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Bilinearly interpolated value noise in [-1, 1] with ``cells`` lattice cells across,
    periodic so it tiles."""
    lattice = rng.uniform(-1.0, 1.0, (cells, cells))
    coords = np.arange(size) * cells / size
    i0 = np.floor(coords).astype(int)
    t = coords - i0
    t = t * t * (3.0 - 2.0 * t)  # smoothstep
    i1 = (i0 + 1) % cells
    rows0, rows1 = lattice[i0], lattice[i1]
    ty = t[:, None]
    rows = rows0 * (1.0 - ty) + rows1 * ty
    tx = t[None, :]
    return rows[:, i0] * (1.0 - tx) + rows[:, i1] * tx


def texture_image(rgb, texture: str, seed: int, extent_m: float, size: int = TEXTURE_SIZE) -> np.ndarray | None:
    """The procedural texture (size x size x 3 uint8) for a surface ``extent_m`` across.

    A variation around ``rgb``: every pixel is ``rgb`` scaled by a factor near 1 (clipped),
    so the mean colour stays close to the spec's colour. ``plain`` gives ``None``.
    """
    if texture == "plain":
        return None
    rng = np.random.default_rng([int(seed), 0x7E47])
    base = np.asarray(rgb, dtype=np.float64).reshape(1, 1, 3)
    yy, xx = np.mgrid[0:size, 0:size] * (extent_m / size)  # metres across the face
    if texture == "checker":
        cell = rng.uniform(0.08, 0.25)
        contrast = rng.uniform(0.15, 0.35)
        angle = rng.choice([0.0, np.pi / 4.0])
        u = np.cos(angle) * xx + np.sin(angle) * yy
        v = -np.sin(angle) * xx + np.cos(angle) * yy
        parity = (np.floor(u / cell) + np.floor(v / cell)) % 2
        factor = 1.0 + contrast * (2.0 * parity - 1.0)
    elif texture == "stripes":
        period = rng.uniform(0.05, 0.3)
        duty = rng.uniform(0.3, 0.7)
        contrast = rng.uniform(0.15, 0.35)
        angle = rng.uniform(0.0, np.pi)
        u = np.cos(angle) * xx + np.sin(angle) * yy
        phase = rng.uniform(0.0, 1.0)
        on = ((u / period + phase) % 1.0) < duty
        factor = 1.0 + contrast * np.where(on, 1.0, -1.0)
    elif texture == "noise":
        contrast = rng.uniform(0.15, 0.35)
        feature = rng.uniform(0.05, 0.25)  # metres per lattice cell of the coarsest octave
        cells = max(2, int(round(extent_m / feature)))
        field = np.zeros((size, size))
        amplitude, total = 1.0, 0.0
        for octave in range(3):
            c = min(cells * 2**octave, size)
            field += amplitude * _smooth_noise(rng, size, c)
            total += amplitude
            amplitude *= 0.5
        field /= total
        field /= max(np.abs(field).max(), 1e-9)
        factor = 1.0 + contrast * field
    else:
        raise ValueError(f"texture: unknown texture {texture!r}; expected plain, checker, stripes or noise")
    factor = np.asarray(factor)[..., None]
    # Dark base colours have no room to get darker: shift them up a little so the pattern shows.
    img = np.clip(base * factor + (factor - 1.0) * 0.15 * (base.max() < 0.2), 0.0, 1.0)
    return np.round(img * 255.0).astype(np.uint8)


def save_png(rgb: np.ndarray, path) -> Path:
    """Write an H x W x 3 (or x 4) uint8 image atomically (``lapp_data.files``)."""
    from PIL import Image  # heavy: imported when a texture is first written

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buffer, format="PNG")
    write_bytes_atomic(Path(path), buffer.getvalue())
    return Path(path)


def texture_path(rgb, texture: str, seed: int, extent_m: float) -> Path | None:
    """The cached PNG of a procedural texture (written on first use); ``None`` for plain.

    The file is named by a hash of everything that determines its pixels (the generator
    version, kind, colour, seed, extent and size), so a cached texture costs nothing to
    find; bump ``TEXTURE_VERSION`` whenever ``texture_image`` changes.
    """
    if texture == "plain":
        return None
    key = repr((TEXTURE_VERSION, str(texture), tuple(float(c) for c in rgb), int(seed), float(extent_m),
                TEXTURE_SIZE))
    path = cache_dir("textures") / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.png"
    if not path.exists():
        save_png(texture_image(rgb, texture, seed, extent_m), path)
    return path


# -- appearance ------------------------------------------------------------------------------
_APPLIED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
"""world -> {body: texture id} for worlds whose table/floor textures are loaded."""


def apply_appearance(world) -> dict[int, int]:
    """Load and apply the table and floor textures of ``world.spec`` (idempotent).

    Returns ``{body id: texture id}`` for the textured bodies. Textures live in the
    world's pybullet client, so they are remembered per ``World`` object and loaded once.
    """
    if world in _APPLIED:
        return _APPLIED[world]
    spec = world.spec
    c = world.client
    floor = spec.floor or DEFAULT_FLOOR
    surfaces = [(world.table, spec.table.rgb, spec.table.texture, spec.table.texture_seed,
                 float(max(spec.table.size[0], spec.table.size[1]))),
                (world.floor, floor.rgb, floor.texture, floor.texture_seed, FLOOR_EXTENT)]
    applied: dict[int, int] = {}
    for body, rgb, texture, seed, extent in surfaces:
        path = texture_path(rgb, texture, seed, extent)
        if path is None:
            continue
        tex = pb.loadTexture(str(path), physicsClientId=c)
        if tex < 0:
            raise RuntimeError(f"pybullet could not load texture {path}")
        # The texture carries the colour; white keeps TinyRenderer from tinting it twice.
        pb.changeVisualShape(body, -1, rgbaColor=[1.0, 1.0, 1.0, 1.0], textureUniqueId=tex, physicsClientId=c)
        applied[body] = tex
    _APPLIED[world] = applied
    return applied


# -- rendering -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rendering:
    rgb: np.ndarray
    """H x W x 3 uint8."""
    segmentation: np.ndarray
    """H x W int32 body ids; -1 is background."""
    depth: np.ndarray
    """H x W float32 metric depth along the optical axis (m); ``far`` where nothing was hit."""
    object_ids: tuple[int, ...]
    """Body ids of the scene objects, in scene order."""

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    def pixel_count(self, body_id: int) -> int:
        """How many pixels show ``body_id`` (occlusion and the frame edge included)."""
        return int(np.count_nonzero(self.segmentation == body_id))

    def visible_fraction(self, body_id: int) -> float:
        """Share of the image's pixels that show ``body_id`` (not of the object's own area)."""
        return self.pixel_count(body_id) / float(self.segmentation.size)

    def object_pixel_counts(self) -> list[int]:
        """Visible pixels per scene object, in scene order."""
        counts = np.bincount(self.segmentation[self.segmentation >= 0].ravel(),
                             minlength=max(self.object_ids, default=-1) + 1)
        return [int(counts[b]) for b in self.object_ids]


def lighting_kwargs(lighting: LightingSpec) -> dict:
    return dict(lightDirection=[float(v) for v in lighting.direction],
                lightColor=[float(v) for v in lighting.colour],
                lightDistance=LIGHT_DISTANCE,
                lightAmbientCoeff=float(lighting.ambient),
                lightDiffuseCoeff=float(lighting.diffuse),
                lightSpecularCoeff=float(lighting.specular),
                shadow=int(bool(lighting.shadow)))


def depth_buffer_to_metres(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """pybullet's depth buffer (``getCameraImage``'s, in [0, 1], non-linear) -> z-depth in metres.

    The buffer holds OpenGL window depth for the projection with clip planes ``near`` and
    ``far`` (``CameraSpec.near/far``); inverting it gives the distance along the optical axis
    (not along the pixel's ray). A buffer value of 1 (nothing hit) gives ``far``.
    """
    if not 0 < near < far:
        raise ValueError(f"near/far: need 0 < near < far, got {near}, {far}")
    zbuf = np.asarray(buffer, dtype=np.float64)
    return far * near / (far - (far - near) * zbuf)


def episode_segmentation(segmentation: np.ndarray, object_ids, robot_id: int) -> np.ndarray:
    """pybullet's segmentation (body ids, -1 = nothing hit) -> the episode's ``/camera/segmentation``
    convention: H x W uint16, 0 = table/floor/background, ``k + 1`` = scene object ``k``,
    ``SEGMENTATION_ROBOT`` (65535) = the robot (``lapp_data.episode``'s schema).

    One table lookup: body id ``b`` reads entry ``b + 1``, so ``-1`` reads entry 0 (background), and
    every body that is neither an object nor the robot (table, floor) stays 0.
    """
    seg = np.asarray(segmentation, dtype=np.int64)
    object_ids = [int(b) for b in object_ids]
    size = max([int(seg.max(initial=-1)), int(robot_id), *object_ids]) + 2
    lookup = np.zeros(size, dtype=np.uint16)
    lookup[np.asarray(object_ids, dtype=np.int64) + 1] = np.arange(1, len(object_ids) + 1, dtype=np.uint16)
    lookup[int(robot_id) + 1] = SEGMENTATION_ROBOT
    return lookup[seg + 1]


def render(world, camera: CameraSpec | None = None, lighting: LightingSpec | None = None,
           renderer: int = pb.ER_TINY_RENDERER) -> Rendering:
    """Render ``world`` with TinyRenderer (or ``renderer``: the proxy-real domain's OpenGL through
    the EGL plugin, ``lapp_sim.proxy_render``); camera and light default to ``world.spec``'s."""
    camera = camera or world.spec.camera
    lighting = lighting or world.spec.lighting or DEFAULT_LIGHTING
    apply_appearance(world)
    view, proj = camera_matrices(camera, renderer=renderer)
    w, h, rgba, depth, seg = pb.getCameraImage(
        camera.width, camera.height, viewMatrix=view, projectionMatrix=proj,
        renderer=renderer, physicsClientId=world.client, **lighting_kwargs(lighting))
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
    seg = np.asarray(seg, dtype=np.int32).reshape(h, w)
    metric = depth_buffer_to_metres(np.asarray(depth).reshape(h, w), float(camera.near), float(camera.far))
    metric = metric.astype(np.float32)
    return Rendering(rgb=np.ascontiguousarray(rgba[..., :3]), segmentation=seg, depth=metric,
                     object_ids=tuple(int(b) for b in world.objects))


def render_spec(spec, camera: CameraSpec | None = None, lighting: LightingSpec | None = None) -> Rendering:
    """Build the scene's ``World``, render it and close it again."""
    with World(spec) as world:
        return render(world, camera, lighting)


# -- false-colour views of an episode's depth and segmentation ------------------------------
DEPTH_PREVIEW_RANGE_MM = (1400, 3000)
"""Depths mapped onto the preview's colour ramp: the default camera sees the table at 1.5-3 m
(and the D435 model reads nothing past 3 m)."""
_DEPTH_RAMP = np.array([[253, 231, 37], [94, 201, 98], [33, 145, 140], [59, 82, 139], [68, 1, 84]], dtype=np.float64)
"""Near (yellow) to far (purple), a viridis-like ramp: readable in grey and by colour-blind readers."""
_MASK_PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                          [145, 30, 180], [70, 240, 240], [240, 50, 230]], dtype=np.uint8)


def depth_preview(depth_mm: np.ndarray, range_mm: tuple[int, int] = DEPTH_PREVIEW_RANGE_MM) -> np.ndarray:
    """A ``/camera/depth`` image (uint16 mm, 0 = no reading) as H x W x 3 colours; no reading is black."""
    depth = np.asarray(depth_mm, dtype=np.float64)
    near, far = range_mm
    t = np.clip((depth - near) / (far - near), 0.0, 1.0) * (len(_DEPTH_RAMP) - 1)
    low = np.minimum(t.astype(np.int64), len(_DEPTH_RAMP) - 2)
    frac = (t - low)[..., None]
    rgb = _DEPTH_RAMP[low] * (1 - frac) + _DEPTH_RAMP[low + 1] * frac
    rgb[depth == 0] = 0
    return rgb.astype(np.uint8)


def segmentation_preview(mask: np.ndarray) -> np.ndarray:
    """A ``/camera/segmentation`` image as H x W x 3: background dark grey, the robot white,
    object ``k`` (mask value ``k + 1``) in the ``k``-th palette colour."""
    mask = np.asarray(mask)
    rgb = np.full((*mask.shape, 3), 40, dtype=np.uint8)
    objects = (mask > 0) & (mask != SEGMENTATION_ROBOT)
    rgb[objects] = _MASK_PALETTE[(mask[objects].astype(np.int64) - 1) % len(_MASK_PALETTE)]
    rgb[mask == SEGMENTATION_ROBOT] = 255
    return rgb


__all__ = [
    "DEPTH_PREVIEW_RANGE_MM", "Rendering", "apply_appearance", "camera_matrices", "depth_preview",
    "episode_segmentation", "lighting_kwargs", "project_points", "projection_matrix", "render", "render_spec",
    "save_png", "segmentation_preview", "texture_image", "texture_path", "view_matrix",
]
