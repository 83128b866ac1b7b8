"""What a RealSense D435 would report for a rendered depth image: a seeded, configurable noise model.

The renderer's depth is exact; a D435's is not, and a model trained on exact depth learns to
trust what a real camera never gives it. ``apply_depth_noise`` turns metric z-depth (metres
along the optical axis) into the image realsense-ros publishes as ``aligned_depth_to_color``
(``16UC1``: uint16 millimetres, 0 = no reading), with the D435's main kinds of error:

- **Depth-proportional Gaussian noise**, ``sigma(z) = sigma_quadratic * z**2 + sigma_constant``.
  A stereo camera measures disparity ``d = f B / z`` with a roughly constant sub-pixel error, so
  its depth error grows with ``z**2``. Intel's formula (white paper "Tuning depth cameras for
  best performance", D400 series) is ``RMS = z**2 * subpixel / (f_px * B)``; the D435 has
  ``B = 50 mm`` and an 87 deg horizontal depth field of view, i.e. ``f_px = 424 / tan(43.5 deg)
  = 447`` at its recommended 848 x 480, and the paper quotes ``subpixel = 0.08`` for a typical
  well-textured scene. That gives ``sigma_quadratic = 0.08 / (447 * 0.05) = 0.0036 / m``: 0.9 mm
  at 0.5 m, 3.6 mm at 1 m, 14 mm at 2 m (the datasheet promises under 2 % at 2 m).
  ``sigma_constant`` (0.5 mm) is a modelling choice, not a datasheet figure: a floor so that
  close range is not implausibly clean.
- **Quantisation to 1 mm** (the ``16UC1`` unit; the D435's default depth unit is 1 mm).
- **Dropout at depth edges**: stereo matching fails where the two imagers see different
  surfaces (occlusion bands beside foreground edges). A pixel whose ``(2r+1)**2`` neighbourhood
  in the *true* depth spans more than ``edge_threshold`` is dropped with probability
  ``edge_dropout``. The default threshold (5 cm over 3 x 3 pixels) stays above what a table seen
  obliquely at 2 m spans at 224 px, so planes keep their pixels.
- **Dropout in random patches**: holes where a surface is textureless, shiny or dark. A frame
  gets a uniform number of axis-aligned squares in ``patch_count``, each with a side drawn from
  ``patch_size`` (a fraction of the image's shorter side, so a config means the same at 224^2
  and at 480 x 640), placed wholly inside the image.
- **A near limit** (the D435's min-Z: ``f_px B / 126`` px of disparity search = 0.18 m at
  848 x 480) and **a far limit** (3 m, the datasheet's "ideal range" end; the error there is
  3 cm). A measured depth outside ``[near_limit, far_limit]`` is no reading, as are non-finite
  and non-positive input pixels.

``DepthNoiseConfig.none()`` is perfect depth, only rounded to the millimetre.

Determinism: the output is a pure function of the depth, the config and the generator's state;
the draws happen in a fixed order (noise, edge coin flips, patches). Speed: float32 numpy, about
1 ms for a 224 x 224 frame and 7 ms for 480 x 640 (2 busy cores; the Gaussian draw is 40 % of it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lapp_data.bounds import MAX_DEPTH_PATCHES, MAX_IMAGE_SIDE
from lapp_data.specs import SpecError

MAX_DEPTH_MM = 65535
"""The largest value a ``16UC1`` pixel can hold (65.535 m)."""


DEPTH_NOISE_PRESETS = ("d435", "none")
"""The names ``DepthNoiseConfig.preset`` knows: the ``--depth-noise`` choices of every stage."""


@dataclass(frozen=True)
class DepthNoiseConfig:
    """The noise model's parameters (metres unless said otherwise); defaults are D435-like."""

    sigma_quadratic: float = 0.0036
    """``a`` (1/m) of ``sigma(z) = a z**2 + b``; Intel's D435 RMS formula (module docstring)."""
    sigma_constant: float = 0.0005
    """``b`` (m) of ``sigma(z) = a z**2 + b``."""
    near_limit: float = 0.18
    """Measured depths below this are no reading (the D435's min-Z at 848 x 480)."""
    far_limit: float = 3.0
    """Measured depths above this are no reading; at most 65.535 (the ``16UC1`` range)."""
    edge_threshold: float = 0.05
    """A pixel is at a depth edge when its neighbourhood's true depth spans more than this."""
    edge_radius: int = 1
    """The neighbourhood is the ``(2 r + 1)``-pixel square around the pixel."""
    edge_dropout: float = 0.5
    """Probability that a pixel at a depth edge is dropped."""
    patch_count: tuple[int, int] = (0, 3)
    """Inclusive range of dropout patches per frame."""
    patch_size: tuple[float, float] = (0.02, 0.08)
    """Inclusive range of a patch's side, as a fraction of the image's shorter side."""

    def __post_init__(self) -> None:
        for name in ("sigma_quadratic", "sigma_constant", "near_limit", "far_limit", "edge_threshold",
                     "edge_dropout"):
            _check_number(name, getattr(self, name))
        for name in ("sigma_quadratic", "sigma_constant", "near_limit"):
            if getattr(self, name) < 0:
                raise SpecError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.near_limit < self.far_limit <= MAX_DEPTH_MM / 1000.0:
            raise SpecError(f"far_limit: need near_limit ({self.near_limit}) < far_limit <= "
                            f"{MAX_DEPTH_MM / 1000.0} (the 16UC1 range), got {self.far_limit}")
        if not self.edge_threshold > 0:
            raise SpecError(f"edge_threshold: must be positive, got {self.edge_threshold}")
        if isinstance(self.edge_radius, bool) or not isinstance(self.edge_radius, int) or self.edge_radius < 1:
            raise SpecError(f"edge_radius: must be an integer >= 1, got {self.edge_radius!r}")
        MAX_IMAGE_SIDE.check(self.edge_radius, "edge_radius", SpecError)  # a shift of the image per pixel of it
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise SpecError(f"edge_dropout: must be in [0, 1], got {self.edge_dropout}")
        low, high = _check_range("patch_count", self.patch_count, int)
        if not 0 <= low <= high:
            raise SpecError(f"patch_count: need 0 <= min <= max, got {tuple(self.patch_count)}")
        MAX_DEPTH_PATCHES.check(high, "patch_count", SpecError)  # drawn and cleared one by one, per frame
        low, high = _check_range("patch_size", self.patch_size, (int, float))
        if not 0.0 < low <= high <= 1.0:
            raise SpecError(f"patch_size: need 0 < min <= max <= 1, got {tuple(self.patch_size)}")

    @classmethod
    def none(cls) -> DepthNoiseConfig:
        """Perfect depth: no noise, no dropout, no limits but the ``16UC1`` range."""
        return cls(sigma_quadratic=0.0, sigma_constant=0.0, near_limit=0.0, far_limit=MAX_DEPTH_MM / 1000.0,
                   edge_dropout=0.0, patch_count=(0, 0))

    @classmethod
    def preset(cls, name: str) -> DepthNoiseConfig:
        """The config a ``--depth-noise`` name stands for: ``d435`` (the defaults) or ``none``."""
        presets = {"d435": cls, "none": cls.none}  # keep in step with DEPTH_NOISE_PRESETS
        if name not in presets:
            raise SpecError(f"depth_noise: {name!r} is not one of {', '.join(map(repr, presets))}")
        return presets[name]()

    def sigma(self, z: np.ndarray | float) -> np.ndarray | float:
        """Standard deviation (m) of the Gaussian noise at true depth ``z`` (m)."""
        return self.sigma_quadratic * np.square(z) + self.sigma_constant


def _check_number(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f"{name}: must be a finite number, got {value!r}")


def _check_range(name: str, value, kind) -> tuple:
    if (not isinstance(value, (tuple, list)) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, kind) for v in value)):
        raise SpecError(f"{name}: must be a (min, max) pair of {getattr(kind, '__name__', 'number')}s, got {value!r}")
    return value[0], value[1]


def apply_depth_noise(depth_m: np.ndarray, config: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """``depth_m`` (H x W true z-depth, m) as a D435 would report it: H x W uint16 mm, 0 = no reading."""
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth_m: expected an H x W image, got shape {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    true_z = np.where(valid, depth, np.float32(0.0))

    if config.sigma_quadratic > 0 or config.sigma_constant > 0:
        measured = rng.standard_normal(depth.shape, dtype=np.float32)
        measured *= config.sigma(true_z)
        measured += true_z
    else:
        measured = true_z
    keep = valid
    keep &= measured >= config.near_limit
    keep &= measured <= config.far_limit

    if config.edge_dropout > 0:
        rows, cols = np.nonzero(_depth_span(true_z, config.edge_radius) > config.edge_threshold)
        dropped = rng.random(rows.size) < config.edge_dropout
        keep[rows[dropped], cols[dropped]] = False

    if config.patch_count[1] > 0:
        _drop_patches(keep, config, rng)

    millimetres = np.multiply(measured, np.float32(1000.0))
    np.rint(millimetres, out=millimetres)
    np.clip(millimetres, 0, MAX_DEPTH_MM, out=millimetres)
    millimetres *= keep
    return millimetres.astype(np.uint16)


def _depth_span(z: np.ndarray, radius: int) -> np.ndarray:
    """Max minus min of ``z`` over the ``(2 radius + 1)``-pixel square around each pixel, the square
    clipped to the image."""
    high = _window_extreme(_window_extreme(z, radius, 0, np.maximum), radius, 1, np.maximum)
    low = _window_extreme(_window_extreme(z, radius, 0, np.minimum), radius, 1, np.minimum)
    high -= low
    return high


def _window_extreme(z: np.ndarray, radius: int, axis: int, pick) -> np.ndarray:
    """``pick`` (``np.maximum``/``np.minimum``) over a ``2 radius + 1`` window along ``axis``, clipped
    to the image."""
    out = z.copy()
    for shift in range(1, radius + 1):
        head, tail = [slice(None)] * 2, [slice(None)] * 2
        head[axis], tail[axis] = slice(shift, None), slice(None, -shift)
        head, tail = tuple(head), tuple(tail)
        pick(out[head], z[tail], out=out[head])
        pick(out[tail], z[head], out=out[tail])
    return out


def _drop_patches(keep: np.ndarray, config: DepthNoiseConfig, rng: np.random.Generator) -> None:
    """Clear ``keep`` in a random number of random squares (in place)."""
    height, width = keep.shape
    short_side = min(height, width)
    count = int(rng.integers(config.patch_count[0], config.patch_count[1] + 1))
    sides = rng.uniform(config.patch_size[0], config.patch_size[1], count) * short_side
    sides = np.clip(np.rint(sides).astype(np.int64), 1, short_side)
    tops = rng.integers(0, height - sides + 1)
    lefts = rng.integers(0, width - sides + 1)
    for top, left, side in zip(tops, lefts, sides):
        keep[top:top + side, left:left + side] = False


__all__ = ["DEPTH_NOISE_PRESETS", "MAX_DEPTH_MM", "DepthNoiseConfig", "apply_depth_noise"]
