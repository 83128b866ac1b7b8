"""What a real RGB-D camera does to a clean rendering: the sensor artefacts of the proxy-real domain.

A proxy for real recordings must carry what a real D435 and its calibration add to the picture,
none of which a training frame has: motion blur, white balance and exposure off, sensor noise,
JPEG compression (recorders and image transport compress colour), D435 depth holes and noise,
and a camera that is not exactly where the hand-eye calibration says.

One frame's artefacts are drawn first (``draw_frame_artefacts``: a ``FrameArtefacts`` that can be
recorded beside the frame) and then applied, in the order a camera makes them:

1. the camera stands at the calibration moved by a few mm and up to a degree
   (``lapp_sim.rig.perturb_pose`` with a ``CameraPerturbationConfig``): the frame is rendered
   there, while its label file keeps the calibrated pose;
2. motion blur, the scene moving across the sensor during the exposure: a line kernel of a drawn
   length and direction;
3. exposure and white balance: one gain and per-channel gains, applied in linear light
   (sRGB decoded with gamma 2.2), as a sensor's analogue gain and the ISP's white balance are;
4. sensor noise: Gaussian with variance ``read**2 + shot * level`` (read noise plus photon
   shot noise, in 8-bit levels), then rounding to 8 bits;
5. JPEG compression at a drawn quality (Pillow), decoded again;
6. depth: first what a real stereo camera does that the training data's depth model does not
   (``StereoDepthConfig``): a depth scale error of the camera's own calibration, noise that is
   correlated over the stereo matcher's window (so averaging neighbouring pixels does not remove
   it), flying pixels between foreground and background at depth edges, and holes on dark
   surfaces (little reflected IR); then the D435 model of ``lapp_sim.depth_noise`` that training
   uses (depth-proportional noise, holes at depth edges and in patches, the near and far limits).

Every draw comes from the generator passed in, in a fixed order, so a seed remakes a frame.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field

import numpy as np

from lapp_data.scene import Pose
from lapp_data.specs import SpecError
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.episodes import stored_depth
from lapp_sim.rig import CameraPerturbationConfig, perturb_pose

SRGB_GAMMA = 2.2
"""The approximate sRGB transfer curve: gains act on ``(level / 255) ** SRGB_GAMMA``."""


def _check_range(name: str, value, low_bound: float, high_bound: float) -> None:
    low, high = value
    if not (math.isfinite(low) and math.isfinite(high) and low_bound <= low <= high <= high_bound):
        raise SpecError(f"{name}: need {low_bound:g} <= min <= max <= {high_bound:g}, got {list(value)}")


@dataclass(frozen=True)
class StereoDepthConfig:
    """A real D435's depth errors that ``lapp_sim.depth_noise`` (the training data's model) leaves out.

    Defaults are within the datasheet's and Intel's tuning guide's ranges for a factory-calibrated
    D435 at 1-2 m; ``off()`` disables every one (the proxy's depth is then the training model's).
    """

    depth_scale: float = 1.012
    """This camera's depth reads this factor long: a D435's absolute error is specified under 2 % at
    2 m, and one camera's error is mostly a fixed scale (its stereo calibration), the same in every
    recording of the rig."""
    correlated_subpixel: float = 0.08
    """Sub-pixel disparity error of the correlated component (as ``depth_noise``'s ``z**2`` law, same
    focal length and baseline): block matching gives each matching window one error, so neighbouring
    pixels err together."""
    correlation_px: int = 7
    """The matching window's side (pixels at the rendered size): the correlated noise is white noise
    box-filtered over it and rescaled to its standard deviation."""
    flying_band_px: int = 2
    """Pixels within this many of a depth edge (a jump over ``flying_jump`` m in a 3 x 3 window)
    may read a depth between the two surfaces, as stereo matching and the D435's spatial filter
    smear an edge."""
    flying_jump: float = 0.04
    flying_rate: float = 0.5
    """Share of the edge band's pixels that fly (their depth drawn uniformly between the local
    nearest and farthest surface)."""
    dark_dropout: float = 0.6
    """Hole probability on a black surface, falling linearly to 0 at luma ``dark_luminance``
    (``luminance_of``: the clean rendering's gamma-encoded brightness)."""
    dark_luminance: float = 0.12

    def __post_init__(self) -> None:
        checks = {"depth_scale": 0.9 <= self.depth_scale <= 1.1,
                  "correlated_subpixel": 0 <= self.correlated_subpixel <= 1,
                  "correlation_px": isinstance(self.correlation_px, int) and self.correlation_px >= 1,
                  "flying_band_px": isinstance(self.flying_band_px, int) and self.flying_band_px >= 0,
                  "flying_jump": self.flying_jump > 0, "flying_rate": 0 <= self.flying_rate <= 1,
                  "dark_dropout": 0 <= self.dark_dropout <= 1, "dark_luminance": 0 < self.dark_luminance <= 1}
        for name, ok in checks.items():
            if not ok:
                raise SpecError(f"{name}: out of range, got {getattr(self, name)!r}")

    @staticmethod
    def off() -> "StereoDepthConfig":
        return StereoDepthConfig(depth_scale=1.0, correlated_subpixel=0.0, flying_rate=0.0, dark_dropout=0.0)


@dataclass(frozen=True)
class SensorArtefactConfig:
    """How far a proxy-real frame departs from its clean rendering (defaults: a D435 colour stream
    on a hand-held-steady rig, recorded with JPEG transport)."""

    motion_blur_px: tuple[float, float] = (0.0, 4.0)
    """Range of the blur's length (pixels at the rendered size), direction uniform."""
    exposure_stops: tuple[float, float] = (-0.7, 0.5)
    """Range of the exposure error in stops (gain ``2 ** stops`` in linear light)."""
    white_balance: tuple[float, float] = (0.85, 1.15)
    """Range of the red and blue channels' gains relative to green (linear light)."""
    read_noise: float = 2.0
    """Standard deviation of the signal-independent noise (8-bit levels)."""
    shot_noise: float = 0.08
    """Signal-dependent variance per level (variance ``read**2 + shot * level``, levels squared)."""
    jpeg_quality: tuple[int, int] = (60, 90)
    """Inclusive range of the JPEG quality (Pillow's 1-95 scale)."""
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    """The D435 depth model of the training data (``lapp_sim.depth_noise``), applied last."""
    stereo: StereoDepthConfig = field(default_factory=StereoDepthConfig)
    """What a real stereo camera adds beyond it, applied first."""
    calibration_error: CameraPerturbationConfig = field(default_factory=CameraPerturbationConfig)
    """How far the true camera stands from the calibrated one (a few mm, up to a degree)."""

    def __post_init__(self) -> None:
        _check_range("motion_blur_px", self.motion_blur_px, 0.0, 64.0)
        _check_range("exposure_stops", self.exposure_stops, -4.0, 4.0)
        _check_range("white_balance", self.white_balance, 0.25, 4.0)
        _check_range("jpeg_quality", self.jpeg_quality, 1, 95)
        for name in ("read_noise", "shot_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise SpecError(f"{name}: must be a finite number >= 0, got {value}")


@dataclass(frozen=True)
class FrameArtefacts:
    """One frame's drawn artefacts: what to apply, and what a dataset card can report."""

    true_pose: Pose
    """Where the camera really stood (the calibration's pose perturbed)."""
    blur_length_px: float
    blur_angle_rad: float
    exposure_gain: float
    """Linear-light gain, ``2 ** stops``."""
    channel_gains: tuple[float, float, float]
    """Linear-light white-balance gains (red, green = 1, blue)."""
    jpeg_quality: int


def draw_frame_artefacts(calibrated_pose: Pose, rng: np.random.Generator,
                         config: SensorArtefactConfig) -> FrameArtefacts:
    """Draw one frame's artefacts (a fixed order: pose, blur, exposure, white balance, JPEG)."""
    true_pose = perturb_pose(calibrated_pose, rng, config.calibration_error)
    length = float(rng.uniform(*config.motion_blur_px))
    angle = float(rng.uniform(0.0, math.pi))
    gain = float(2.0 ** rng.uniform(*config.exposure_stops))
    red, blue = (float(g) for g in rng.uniform(*config.white_balance, size=2))
    quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
    return FrameArtefacts(true_pose=true_pose, blur_length_px=length, blur_angle_rad=angle, exposure_gain=gain,
                          channel_gains=(red, 1.0, blue), jpeg_quality=quality)


def motion_blur_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """A normalised line kernel ``length_px`` long at ``angle_rad`` (image x right, y down);
    sub-pixel samples along the line splatted bilinearly. Length below one pixel: the identity."""
    if length_px < 1.0:
        return np.ones((1, 1))
    half = math.ceil(length_px / 2.0) + 1
    kernel = np.zeros((2 * half + 1, 2 * half + 1))
    t = np.linspace(-length_px / 2.0, length_px / 2.0, math.ceil(4 * length_px) + 1)
    xs, ys = half + t * math.cos(angle_rad), half + t * math.sin(angle_rad)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return kernel / kernel.sum()


def motion_blur(rgb: np.ndarray, length_px: float, angle_rad: float) -> np.ndarray:
    """``rgb`` (H x W x 3, any float or uint8) convolved with the line kernel, edges extended; float."""
    from scipy.ndimage import convolve  # heavy: scipy.ndimage, only when a proxy frame is made

    kernel = motion_blur_kernel(length_px, angle_rad)
    image = np.asarray(rgb, dtype=np.float64)
    if kernel.shape == (1, 1):
        return image.copy()
    return np.stack([convolve(image[..., c], kernel, mode="nearest") for c in range(image.shape[-1])], axis=-1)


def expose(rgb: np.ndarray, exposure_gain: float, channel_gains) -> np.ndarray:
    """Exposure and white-balance gains in linear light; levels (float, 0-255) in, levels out, clipped."""
    linear = (np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 255.0) / 255.0) ** SRGB_GAMMA
    linear = linear * exposure_gain * np.asarray(channel_gains, dtype=np.float64)
    return np.clip(linear, 0.0, 1.0) ** (1.0 / SRGB_GAMMA) * 255.0


def add_sensor_noise(levels: np.ndarray, rng: np.random.Generator, read_noise: float,
                     shot_noise: float) -> np.ndarray:
    """Gaussian noise of variance ``read**2 + shot * level``, then rounding to uint8."""
    levels = np.asarray(levels, dtype=np.float64)
    sigma = np.sqrt(read_noise ** 2 + shot_noise * np.clip(levels, 0.0, 255.0))
    noisy = levels + rng.standard_normal(levels.shape) * sigma
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (uint8) encoded as JPEG at ``quality`` and decoded again: its blocks and ringing."""
    from PIL import Image  # heavy: PIL, only for the JPEG round trip

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buffer, format="JPEG", quality=int(quality))
    buffer.seek(0)
    with Image.open(buffer) as decoded:
        return np.asarray(decoded.convert("RGB"), dtype=np.uint8)


def sensor_colour(rgb: np.ndarray, artefacts: FrameArtefacts, rng: np.random.Generator,
                  config: SensorArtefactConfig) -> np.ndarray:
    """The colour image a camera would deliver for a clean rendering ``rgb`` (uint8 H x W x 3)."""
    blurred = motion_blur(rgb, artefacts.blur_length_px, artefacts.blur_angle_rad)
    exposed = expose(blurred, artefacts.exposure_gain, artefacts.channel_gains)
    noisy = add_sensor_noise(exposed, rng, config.read_noise, config.shot_noise)
    return jpeg_roundtrip(noisy, artefacts.jpeg_quality)


def _box_mean(image: np.ndarray, side: int) -> np.ndarray:
    """Mean over a ``side`` x ``side`` window (edges extended), by cumulative sums."""
    pad = side // 2
    padded = np.pad(image, ((pad, side - 1 - pad), (pad, side - 1 - pad)), mode="edge")
    c = np.cumsum(np.cumsum(padded, axis=0), axis=1)
    c = np.pad(c, ((1, 0), (1, 0)))
    h, w = image.shape
    return (c[side:side + h, side:side + w] - c[:h, side:side + w] - c[side:side + h, :w] + c[:h, :w]) / side**2


def _window_extremes(image: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.ndimage import maximum_filter, minimum_filter  # heavy: scipy.ndimage, only for proxy depth

    size = 2 * radius + 1
    return minimum_filter(image, size=size, mode="nearest"), maximum_filter(image, size=size, mode="nearest")


def stereo_errors(depth_m: np.ndarray, hit: np.ndarray, luminance: np.ndarray | None, rng: np.random.Generator,
                  config: StereoDepthConfig, focal_baseline: float) -> np.ndarray:
    """Metric depth with ``StereoDepthConfig``'s errors (NaN = a hole); ``hit`` marks pixels that saw a
    surface, ``luminance`` (0-1, the clean colour) drives the dark-surface holes, ``focal_baseline``
    is ``f_px * B`` of the depth imager (metres * pixels). Draw order: correlated
    noise, flying pixels, dark holes."""
    z = np.where(hit, depth_m * config.depth_scale, np.nan).astype(np.float64)
    if config.correlated_subpixel > 0:
        white = rng.standard_normal(z.shape)
        smooth = _box_mean(white, config.correlation_px) * config.correlation_px  # unit variance again
        z = z + smooth * config.correlated_subpixel * np.nan_to_num(z) ** 2 / focal_baseline
    else:
        rng.standard_normal(0)
    if config.flying_rate > 0 and config.flying_band_px > 0:
        filled = np.where(hit, z, np.nanmax(np.where(hit, z, -np.inf)) if hit.any() else 0.0)
        near, far = _window_extremes(filled, 1)
        edge = (far - near) > config.flying_jump
        band_near, band_far = _window_extremes(filled, config.flying_band_px)
        from scipy.ndimage import binary_dilation  # heavy: scipy.ndimage, only for proxy depth

        band = binary_dilation(edge, iterations=config.flying_band_px) & hit
        flies = band & (rng.random(z.shape) < config.flying_rate)
        between = band_near + rng.random(z.shape) * (band_far - band_near)
        z = np.where(flies, between, z)
    if config.dark_dropout > 0 and luminance is not None:
        p = config.dark_dropout * np.clip(1.0 - luminance / config.dark_luminance, 0.0, 1.0)
        z = np.where(rng.random(z.shape) < p, np.nan, z)
    return z


D435_FOCAL_BASELINE_848 = 447.0 * 0.05
"""``f_px * B`` of the D435's depth imagers at 848 px wide (``lapp_sim.depth_noise``'s derivation)."""


def sensor_depth(depth_m: np.ndarray, far: float, rng: np.random.Generator, config: SensorArtefactConfig,
                 luminance: np.ndarray | None = None) -> np.ndarray:
    """The ``16UC1`` depth (mm, 0 = no reading) a D435 would deliver for a rendering's metric depth
    (``far`` = nothing hit): the stereo errors (``luminance``: the clean colour's, for dark holes),
    then ``sim_render``'s stored depth with this config's depth model."""
    depth_m = np.asarray(depth_m, dtype=np.float32)
    hit = depth_m < np.float32(far)
    # the disparity error is the depth imager's (848 px wide), whatever size the aligned image has
    z = stereo_errors(depth_m, hit, luminance, rng, config.stereo, D435_FOCAL_BASELINE_848)
    holes = hit & ~np.isfinite(z)
    z = np.where(hit & np.isfinite(z), z, far).astype(np.float32)
    mm = stored_depth(z, far, config.depth_noise, rng)
    mm[holes] = 0
    return mm


def luminance_of(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luma (0-1) of an 8-bit sRGB image: gamma-encoded, so 0.25 is a dark grey (sRGB 64),
    where linear luminance 0.25 would be a mid grey."""
    return (np.asarray(rgb, dtype=np.float64) / 255.0) @ np.array([0.2126, 0.7152, 0.0722])


__all__ = ["D435_FOCAL_BASELINE_848", "SRGB_GAMMA", "FrameArtefacts", "SensorArtefactConfig", "StereoDepthConfig",
           "add_sensor_noise", "draw_frame_artefacts", "expose", "jpeg_roundtrip", "luminance_of", "motion_blur",
           "motion_blur_kernel", "sensor_colour", "sensor_depth", "stereo_errors"]
