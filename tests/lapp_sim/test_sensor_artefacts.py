"""Sensor artefacts of the proxy-real domain (``lapp_sim.sensor_artefacts``): each does what a real
camera does to a frame, within its config, and a seed remakes it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from lapp_data.cli import UserInputError
from lapp_data.scene import Pose
from lapp_data.specs import SpecError
from lapp_sim.rig import CameraPerturbationConfig
from lapp_sim.sensor_artefacts import (
    SensorArtefactConfig,
    StereoDepthConfig,
    add_sensor_noise,
    draw_frame_artefacts,
    expose,
    jpeg_roundtrip,
    motion_blur,
    motion_blur_kernel,
    sensor_colour,
    sensor_depth,
)

CALIBRATED = Pose((0.9, 0.0, 0.8), (0.0, 0.9238795, 0.0, 0.3826834))


def _textured_image(seed: int = 0, height: int = 120, width: int = 160) -> np.ndarray:
    """Smooth gradients, hard-edged blocks and fine texture: something every artefact changes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    image = np.stack([60 + xx, 40 + yy, 200 - xx / 2], axis=-1).astype(np.float64)
    image[30:70, 40:90] = [220, 30, 30]
    image += rng.uniform(-20, 20, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def test_motion_blur_smears_along_its_direction_and_keeps_the_mean():
    kernel = motion_blur_kernel(5.0, 0.0)
    assert math.isclose(kernel.sum(), 1.0) and np.allclose(kernel, kernel[::-1, ::-1])
    assert np.count_nonzero(kernel.sum(axis=1)) == 1  # horizontal: one row
    image = _textured_image()
    assert np.array_equal(motion_blur(image, 0.5, 1.0), image.astype(float))
    blurred = motion_blur(image, 6.0, 0.0)
    assert abs(blurred.mean() - image.mean()) < 0.5
    # stripes across the blur's direction are smeared, stripes along it stay as they were
    stripes = np.zeros((60, 60, 3))
    stripes[:, ::6] = 255.0
    assert np.abs(np.diff(motion_blur(stripes, 6.0, 0.0), axis=1)).max() < 0.3 * 255
    assert np.allclose(motion_blur(stripes.transpose(1, 0, 2), 6.0, 0.0), stripes.transpose(1, 0, 2))
    assert np.allclose(motion_blur(stripes, 6.0, math.pi / 2), stripes)


def test_exposure_and_white_balance_act_in_linear_light():
    grey = np.full((4, 4, 3), 128.0)
    assert np.allclose(expose(grey, 1.0, (1.0, 1.0, 1.0)), grey)
    brighter = expose(grey, 2.0, (1.0, 1.0, 1.0))
    assert np.allclose(brighter, 255.0 * (2.0 * (128 / 255) ** 2.2) ** (1 / 2.2))  # one stop: x 2 ** (1/2.2)
    tinted = expose(grey, 1.0, (1.2, 1.0, 0.8))[0, 0]
    assert tinted[0] > 128.0 > tinted[2] and math.isclose(tinted[1], 128.0)
    assert expose(np.full((1, 1, 3), 250.0), 4.0, (1.0, 1.0, 1.0)).max() == 255.0  # clipped, not wrapped


def test_sensor_noise_has_its_variance_and_is_seeded():
    levels = np.full((200, 200, 3), 100.0)
    noisy = add_sensor_noise(levels, np.random.default_rng(3), read_noise=2.0, shot_noise=0.08)
    assert noisy.dtype == np.uint8
    assert math.isclose(float(noisy.std()), math.sqrt(2.0 ** 2 + 0.08 * 100), rel_tol=0.05)
    assert abs(float(noisy.mean()) - 100.0) < 0.1
    assert np.array_equal(noisy, add_sensor_noise(levels, np.random.default_rng(3), 2.0, 0.08))
    assert np.array_equal(add_sensor_noise(levels, np.random.default_rng(3), 0.0, 0.0), levels.astype(np.uint8))


def test_jpeg_changes_pixels_keeps_the_mean_and_loses_more_at_lower_quality():
    image = _textured_image()
    high, low = jpeg_roundtrip(image, 90), jpeg_roundtrip(image, 30)
    assert high.shape == image.shape and high.dtype == np.uint8
    error = lambda im: np.abs(im.astype(float) - image).mean()
    assert 0 < error(high) < error(low)
    assert abs(high.astype(float).mean() - image.mean()) < 1.0


def test_frame_artefacts_stay_within_the_config_and_a_seed_remakes_the_frame():
    config = SensorArtefactConfig(calibration_error=CameraPerturbationConfig(max_translation=0.005,
                                                                             max_rotation_deg=1.0))
    calibrated = CALIBRATED.matrix()
    rng = np.random.default_rng(11)
    moves = []
    for _ in range(40):
        drawn = draw_frame_artefacts(CALIBRATED, rng, config)
        true = drawn.true_pose.matrix()
        move = float(np.linalg.norm(true[:3, 3] - calibrated[:3, 3]))
        turn = math.degrees(math.acos(np.clip((np.trace(calibrated[:3, :3].T @ true[:3, :3]) - 1) / 2, -1, 1)))
        assert 0 < move <= 0.005 + 1e-9 and 0 < turn <= 1.0 + 1e-6
        moves.append(move)
        assert config.motion_blur_px[0] <= drawn.blur_length_px <= config.motion_blur_px[1]
        assert 2 ** config.exposure_stops[0] <= drawn.exposure_gain <= 2 ** config.exposure_stops[1]
        assert drawn.channel_gains[1] == 1.0 and all(0.85 <= g <= 1.15 for g in drawn.channel_gains)
        assert config.jpeg_quality[0] <= drawn.jpeg_quality <= config.jpeg_quality[1]
    assert max(moves) > 0.003  # the bound is reached for, not a constant offset
    image = _textured_image()
    first = draw_frame_artefacts(CALIBRATED, np.random.default_rng(5), config)
    again = draw_frame_artefacts(CALIBRATED, np.random.default_rng(5), config)
    assert first == again
    frame = sensor_colour(image, first, np.random.default_rng(6), config)
    assert np.array_equal(frame, sensor_colour(image, again, np.random.default_rng(6), config))
    assert frame.shape == image.shape and frame.dtype == np.uint8 and np.abs(frame.astype(float) - image).mean() > 3


def test_depth_holes_are_zeros_and_fall_at_object_edges_more_often():
    """A box 0.4 m in front of a table plane 1.2 m away: holes are zeros, far likelier on the box's
    outline than inside either surface, and the readings that remain are noisy at D435 scale."""
    depth = np.full((240, 320), 1.2, dtype=np.float32)
    depth[80:160, 100:220] = 0.8
    depth[:10] = 50.0  # the camera's far plane: nothing hit
    edge = np.zeros(depth.shape, dtype=bool)
    edge[79:81, 99:221] = edge[159:161, 99:221] = True
    edge[79:161, 99:101] = edge[79:161, 219:221] = True
    interior = np.zeros(depth.shape, dtype=bool)
    interior[20:240] = True
    interior[70:170, 90:230] = False
    interior[90:150, 110:210] = True
    rates_edge, rates_interior = [], []
    for seed in range(10):
        mm = sensor_depth(depth, 50.0, np.random.default_rng(seed), SensorArtefactConfig(stereo=StereoDepthConfig.off()))
        assert mm.dtype == np.uint16 and np.all(mm[:10] == 0)
        rates_edge.append(np.mean(mm[edge] == 0))
        rates_interior.append(np.mean(mm[interior] == 0))
        kept = mm[90:150, 110:210]
        kept = kept[kept > 0].astype(float)
        assert 1.0 < kept.std() < 5.0 and abs(kept.mean() - 800.0) < 1.0  # sigma(0.8 m) = 2.8 mm
    assert np.mean(rates_edge) > 0.3 and np.mean(rates_interior) < 0.05


@pytest.mark.parametrize("field, value, message", [
    ("jpeg_quality", (90, 60), r"jpeg_quality: need 1 <= min <= max <= 95, got \[90, 60\]"),
    ("exposure_stops", (-0.5, float("nan")), r"exposure_stops: need -4 <= min <= max <= 4"),
    ("read_noise", -1.0, r"read_noise: must be a finite number >= 0, got -1.0"),
])
def test_a_bad_config_is_one_line_naming_the_field(field, value, message):
    with pytest.raises(UserInputError, match=message):
        SensorArtefactConfig(**{field: value})


def _box_scene() -> np.ndarray:
    depth = np.full((240, 320), 1.5, dtype=np.float32)
    depth[80:160, 100:220] = 1.3
    return depth


def test_the_real_camera_reads_depth_long_by_its_scale_error():
    off = StereoDepthConfig.off()
    for scale in (1.0, 1.012):
        config = SensorArtefactConfig(stereo=replace(off, depth_scale=scale))
        mm = sensor_depth(_box_scene(), 50.0, np.random.default_rng(0), config)[90:150, 110:210]
        assert np.median(mm[mm > 0]) == pytest.approx(1300 * scale, abs=1.5)


def test_stereo_noise_is_correlated_over_the_matching_window_and_flying_pixels_fill_edges():
    depth = _box_scene()
    off = StereoDepthConfig.off()
    correlated = SensorArtefactConfig(stereo=replace(off, correlated_subpixel=0.08))
    iid = SensorArtefactConfig(stereo=off)

    def neighbour_correlation(mm):
        d = mm[20:70, 20:300].astype(float)  # inside the far plane
        both = (d[:, :-1] > 0) & (d[:, 1:] > 0)
        return np.corrcoef(d[:, :-1][both], d[:, 1:][both])[0, 1]

    assert neighbour_correlation(sensor_depth(depth, 50.0, np.random.default_rng(1), correlated)) > 0.3  # half its variance
    assert abs(neighbour_correlation(sensor_depth(depth, 50.0, np.random.default_rng(1), iid))) < 0.1

    flying = SensorArtefactConfig(stereo=replace(off, flying_rate=0.5), depth_noise=replace(
        SensorArtefactConfig().depth_noise, edge_dropout=0.0))
    mm = sensor_depth(depth, 50.0, np.random.default_rng(2), flying).astype(float)
    between = (mm > 1340) & (mm < 1460)  # over 5 sigma of the noise from either surface
    assert between[78:83, 100:220].mean() > 0.1, "the box's top edge band reads depths between the surfaces"
    assert between[20:60, 20:300].mean() == 0 and between[100:140, 120:200].mean() == 0


def test_dark_surfaces_lose_depth():
    depth = _box_scene()
    luminance = np.full(depth.shape, 0.5)
    luminance[80:160, 100:220] = 0.01  # a black box
    config = SensorArtefactConfig(stereo=replace(StereoDepthConfig.off(), dark_dropout=0.6))
    mm = sensor_depth(depth, 50.0, np.random.default_rng(3), config, luminance)
    assert 0.45 < np.mean(mm[90:150, 110:210] == 0) < 0.9 and np.mean(mm[20:60, 20:300] == 0) < 0.05
    with pytest.raises(SpecError, match="dark_dropout"):
        StereoDepthConfig(dark_dropout=1.5)
