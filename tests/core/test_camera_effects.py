"""Camera effects do what their keys say: noise that follows the Poisson-Gaussian law, blur
as wide as the thin-lens circle of confusion, cos^4 vignetting, white-balance gains around
1, JPEG blocks; all from the image's seed, and only on the RGB."""

import dataclasses

import numpy as np
import pytest

from pipeline.core.config.config import Range, SensorConfig
from pipeline.core.scene.sampling import CameraSpec
from pipeline.core.sensors.camera_effects import (apply_camera_effects, circle_of_confusion_px, defocus, jpeg_roundtrip,
                                          sensor_noise, srgb_decode, srgb_encode, vignette, white_balance_gains)

CAMERA = CameraSpec(position=(0.0, 0.0, 1.0), R_world_from_cam=((1, 0, 0), (0, -1, 0), (0, 0, -1)),
                    focal_mm=32.0, sensor_width_mm=36.0, width=160, height=120)
OFF = SensorConfig(noise=False, f_number=0.0, vignetting=0.0, white_balance_error=0.0, jpeg_quality=0)


def test_noise_variance_grows_with_the_signal_as_poisson_plus_read_noise():
    rng = np.random.default_rng(0)
    full_well, gain, read = 2000.0, 2.0, 10.0
    for level in (0.0, 0.05, 0.2, 0.6):
        out = sensor_noise(np.full(400_000, level), rng, full_well, gain, read)
        predicted = gain / full_well * level + (gain * read / full_well) ** 2
        assert out.mean() == pytest.approx(level, abs=3e-4)
        assert out.var() == pytest.approx(predicted, rel=0.03)
    # Doubling the gain doubles the shot-noise variance at a given signal.
    low = sensor_noise(np.full(400_000, 0.3), rng, full_well, 1.0, 0.0).var()
    high = sensor_noise(np.full(400_000, 0.3), rng, full_well, 2.0, 0.0).var()
    assert high / low == pytest.approx(2.0, rel=0.05)


def test_noise_in_the_stored_image_grows_with_brightness():
    sensor = dataclasses.replace(OFF, noise=True, full_well_e=3000.0, gain=Range(1.0, 1.0), read_noise_e=3.0)
    spreads = []
    for value in (40, 120, 220):
        out = apply_camera_effects(np.full((120, 160, 3), value, np.uint8), np.full((120, 160), 1.0), CAMERA,
                                   sensor, seed=1)
        lin = srgb_decode(out)
        spreads.append(lin.std())
        assert lin.mean() == pytest.approx(srgb_decode(np.array([value], np.uint8))[0], rel=0.02)
    assert spreads[0] < spreads[1] < spreads[2]


def _spread(image: np.ndarray) -> float:
    """Root mean square distance of an image's energy from its centroid along x, px."""
    p = image.sum(-1)
    y, x = np.mgrid[0:p.shape[0], 0:p.shape[1]]
    cx = (p * x).sum() / p.sum()
    return float(np.sqrt((p * (x - cx) ** 2).sum() / p.sum()))


@pytest.mark.parametrize("depth, focus", [(0.35, 0.9), (0.45, 0.9), (2.0, 0.5)])
def test_blur_radius_follows_the_thin_lens_circle_of_confusion(depth, focus):
    n, f_mm, pixel_mm = 1.0, 32.0, 36.0 / 160
    f = f_mm / 1000
    # c = A |d - s| / d * f / (s - f), A = f / N: the thin-lens blur disc on the sensor.
    c_px = (f / n) * abs(depth - focus) / depth * f / (focus - f) * 1000 / pixel_mm
    assert circle_of_confusion_px(np.array([depth]), focus, n, f_mm, pixel_mm)[0] == pytest.approx(c_px)
    point = np.zeros((81, 81, 3))
    point[40, 40] = 1.0
    out = defocus(point, np.full((81, 81), c_px))
    assert out.sum() == pytest.approx(3.0, rel=1e-6)  # the light is spread, not lost
    # A uniform disc of radius R has a variance of R^2 / 4 along each axis; sampled by pixel
    # areas, a pixel's own width adds 1 / 12 (Sheppard's correction, close once R is a few px).
    assert _spread(out) ** 2 == pytest.approx((c_px / 2) ** 2 / 4 + 1 / 12, rel=0.05)
    assert c_px > 5  # the case is not trivially sharp


def test_defocus_is_depth_dependent_and_sharp_at_the_focus_distance():
    rng = np.random.default_rng(2)
    image = rng.random((60, 80, 3))
    depth = np.where(np.arange(80)[None, :] < 40, 0.9, 0.3) * np.ones((60, 1))
    coc = circle_of_confusion_px(depth, 0.9, 2.8, 32.0, 36.0 / 80)
    out = defocus(image, coc)
    assert np.array_equal(out[:, :36], image[:, :36])  # in focus (away from the blurred half's reach)
    assert np.abs(out[:, 50:] - image[:, 50:]).mean() > 0.05


def test_vignetting_follows_cos4_scaled_by_its_strength():
    h, w, f_px = 120, 160, 32.0 / (36.0 / 160)
    v = vignette((h, w), f_px, 0.4)
    theta = np.arctan(np.hypot((w - 1) / 2, (h - 1) / 2) / f_px)
    assert v[0, 0] == pytest.approx(1 - 0.4 * (1 - np.cos(theta) ** 4))
    assert v.max() == pytest.approx(1.0, abs=1e-4) and v[0, 0] < v[0, w // 2] < v[h // 2, w // 2]
    sensor = dataclasses.replace(OFF, vignetting=0.4)
    out = apply_camera_effects(np.full((h, w, 3), 128, np.uint8), np.ones((h, w)), CAMERA, sensor, 0)
    ratio = srgb_decode(out[0, 0]) / srgb_decode(np.array([128], np.uint8))
    assert ratio == pytest.approx(v[0, 0], rel=0.02)


def test_white_balance_gains_scatter_around_one_by_their_error():
    logs = np.log([white_balance_gains(np.random.default_rng(s), 0.05) for s in range(600)])
    assert np.all(logs[:, 1] == 0)
    assert np.abs(logs[:, [0, 2]].mean(0)).max() < 0.01
    assert logs[:, [0, 2]].std(0) == pytest.approx([0.05, 0.05], rel=0.12)
    sensor = dataclasses.replace(OFF, white_balance_error=0.05)
    out = srgb_decode(apply_camera_effects(np.full((8, 8, 3), 100, np.uint8), np.ones((8, 8)), CAMERA, sensor, 5))
    gains = out[0, 0] / srgb_decode(np.array([100], np.uint8))[0]
    assert gains[1] == pytest.approx(1.0, abs=0.01) and abs(gains[0] - 1) + abs(gains[2] - 1) > 0.005


def test_jpeg_leaves_8x8_blocks_and_loses_more_at_lower_quality():
    rng = np.random.default_rng(3)
    smooth = np.cumsum(np.cumsum(rng.normal(0, 1, (96, 128, 3)), 0), 1)
    image = srgb_encode((smooth - smooth.min()) / np.ptp(smooth))
    errors = [np.abs(jpeg_roundtrip(image, q).astype(float) - image).mean() for q in (95, 50, 10)]
    assert errors[0] < errors[1] < errors[2]
    low = jpeg_roundtrip(image, 10).astype(float)
    step = np.abs(np.diff(low, axis=1)).mean(axis=(0, 2))
    seams, inside = step[7::8].mean(), np.delete(step, np.s_[7::8]).mean()
    assert seams > 1.2 * inside  # block edges
    sensor = dataclasses.replace(OFF, jpeg_quality=10)
    assert np.array_equal(apply_camera_effects(image, np.ones((96, 128)), CAMERA, sensor, 0), low.astype(np.uint8))


def test_effects_are_a_function_of_the_seed_and_off_leaves_the_image():
    rng = np.random.default_rng(4)
    image = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    depth = rng.uniform(0.7, 1.0, (120, 160))
    a = apply_camera_effects(image, depth, CAMERA, SensorConfig(), seed=11)
    b = apply_camera_effects(image, depth, CAMERA, SensorConfig(), seed=11)
    c = apply_camera_effects(image, depth, CAMERA, SensorConfig(), seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, image)
    assert apply_camera_effects(image, depth, CAMERA, SensorConfig(enabled=False), 11) is image
    assert np.array_equal(apply_camera_effects(image, depth, CAMERA, OFF, 11), image)
    # Depth without any surface (inf everywhere) renders, sharp.
    sky = apply_camera_effects(image, np.full((120, 160), np.inf), CAMERA, dataclasses.replace(OFF, f_number=8.0), 1)
    assert np.array_equal(sky, image)
