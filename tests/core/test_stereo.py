"""The pure half of active stereo (pipeline/core/sensors/stereo.py), on synthetic image pairs whose
true disparity and depth are known by construction."""

import types

import cv2
import numpy as np
import pytest

from pipeline.core.sensors.stereo import (StereoRig, disparity_to_depth, dot_pattern, expose_ir, ir_window,
                                  match_disparity, plane_fit_rms, refine_subpixel, register_to_rgb,
                                  rig_from_profile, window_intrinsics)


def _rig(**kw):
    base = dict(width_px=320, height_px=240, fx_px=250.0, baseline_m=0.05, left_in_rgb_m=(0.015, 0.0, 0.0),
                projector_in_left_m=(0.025, 0.0, 0.0), min_depth_m=0.2, max_depth_m=5.0, num_disparities=64,
                block_size=7, dot_count=4000)
    base.update(kw)
    return StereoRig(**base)


def _textured(h, w, seed):
    """An IR-like image: dots over a faint texture, float 0-255."""
    dots = dot_pattern(w, h, w * h // 30, seed)
    rng = np.random.default_rng(seed)
    faint = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 2.0)
    return 200.0 * dots + 40.0 * faint


def _shifted_pair(disp_fn, h=120, w=240, seed=0, noise=2.0):
    """(left, right) uint8 and the true disparity of each left pixel: right(x) = left scene at
    x + disp_fn(x), so left pixel u matches the right pixel x with x + disp_fn(x) = u, i.e. its
    disparity is the fixed point of delta = disp_fn(u - delta)."""
    wide = _textured(h, w + 64, seed)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = wide[:, 32:32 + w]
    right = cv2.remap(wide, xs + 32 + disp_fn(xs).astype(np.float32), ys, cv2.INTER_CUBIC)
    d = disp_fn(xs)
    for _ in range(20):
        d = disp_fn(xs - d)
    rng = np.random.default_rng(seed + 1)
    to8 = lambda a: np.clip(np.rint(a + rng.normal(0, noise, a.shape)), 0, 255).astype(np.uint8)
    return to8(left), to8(right), d


def test_dot_pattern_is_seeded_bounded_and_has_the_dots_asked_for():
    a, b = dot_pattern(200, 100, 500, 3), dot_pattern(200, 100, 500, 3)
    assert np.array_equal(a, b) and not np.array_equal(a, dot_pattern(200, 100, 500, 4))
    assert a.shape == (100, 200) and a.dtype == np.float32 and 0 <= a.min() and a.max() <= 1
    peaks = (a == cv2.dilate(a, np.ones((3, 3), np.uint8))) & (a > 0.5)
    assert 0.8 * 500 <= peaks.sum() <= 1.2 * 500
    # A jittered grid: no 20x20 patch is without a dot (a uniform draw of 500 leaves some empty).
    assert min(a[y:y + 20, x:x + 20].max() for y in range(0, 80, 10) for x in range(0, 180, 10)) > 0.5


def test_matcher_recovers_a_subpixel_plane_and_refinement_removes_pixel_locking():
    # A slanted plane: disparity 20.3 .. 23.3 across the image (fractional parts sweep all phases).
    left, right, d = _shifted_pair(lambda u: 20.3 + u / 80.0)
    sgbm = match_disparity(left, right, 48, 7)
    fine = refine_subpixel(left, right, sgbm, 15)
    roi = np.zeros(d.shape, bool)
    roi[10:-10, 60:-10] = True
    for est in (sgbm, fine):
        ok = roi & np.isfinite(est)
        assert ok.sum() > 0.9 * roi.sum()
    err_sgbm = (sgbm - d)[roi & np.isfinite(sgbm)]
    err_fine = (fine - d)[roi & np.isfinite(fine)]
    assert np.sqrt(np.mean(err_fine ** 2)) < 0.15
    assert np.sqrt(np.mean(err_fine ** 2)) < np.sqrt(np.mean(err_sgbm ** 2))
    # Pixel locking: SGBM's subpixel values pile up near whole pixels; the refined ones spread
    # as the true ones do (a fifth of uniform fractions lie within 0.1 of a whole pixel).
    near_whole = lambda est: np.mean(np.abs(est[roi & np.isfinite(est)] % 1.0 - 0.5) > 0.4)
    assert near_whole(sgbm) > 0.3
    assert abs(near_whole(fine) - near_whole(d)) < 0.08


def test_matcher_rejects_the_half_occluded_strip_beside_a_near_object():
    # Background at disparity 8, a near square at 28: the background just left of the square
    # is hidden from the right camera, so no consistent match exists there.
    h, w = 120, 240
    bg = _textured(h, w + 64, 1)
    fg = _textured(h, w + 64, 2)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    square = (xs >= 120) & (xs < 170) & (ys >= 30) & (ys < 90)
    left = np.where(square, fg[:, 32:32 + w], bg[:, 32:32 + w])
    r_bg = cv2.remap(bg, xs + 32 + 8, ys, cv2.INTER_LINEAR)
    r_fg = cv2.remap(fg, xs + 32 + 28, ys, cv2.INTER_LINEAR)
    square_in_right = (xs + 28 >= 120) & (xs + 28 < 170) & (ys >= 30) & (ys < 90)
    right = np.where(square_in_right, r_fg, r_bg)
    disp = match_disparity(left.astype(np.uint8), right.astype(np.uint8), 48, 7)
    strip = np.zeros((h, w), bool)
    strip[40:80, 104:118] = True  # background pixels whose match is behind the square: 120 - 20 .. 120
    assert np.mean(np.isfinite(disp[strip])) < 0.3
    inside = np.zeros((h, w), bool)
    inside[40:80, 130:165] = True
    assert np.nanmedian(np.abs(disp[inside] - 28)) < 0.5
    assert np.mean(np.isfinite(disp[inside])) > 0.8


def test_disparity_to_depth_and_its_range():
    d = np.array([[np.nan, 0.0, 10.0, 100.0, 1.0]], np.float32)
    z = disparity_to_depth(d, 500.0, 0.05, 0.3, 10.0)
    assert z[0, 2] == pytest.approx(2.5) and z[0, 0] == z[0, 1] == 0
    assert z[0, 3] == 0  # 0.25 m: nearer than min depth
    assert z[0, 4] == 0  # 25 m: beyond max depth


def test_registration_moves_surfaces_by_the_parallax_and_keeps_the_nearest():
    rig = _rig()
    K_ir = rig.K
    K_rgb = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    H, W = 240, 320
    depth_ir = np.full((rig.height_px, rig.width_px), 1.0, np.float32)
    depth_ir[100:140, 150:190] = 0.5  # a near square
    out = register_to_rgb(depth_ir, K_ir, rig.left_in_rgb_m, K_rgb, W, H)
    # Where the square's centre lands, analytically: X = (u - cx) z / f + t.
    u, v = 169.5, 119.5
    X = (u - K_ir[0, 2]) * 0.5 / K_ir[0, 0] + rig.left_in_rgb_m[0]
    Y = (v - K_ir[1, 2]) * 0.5 / K_ir[1, 1]
    ur, vr = K_rgb[0, 0] * X / 0.5 + K_rgb[0, 2], K_rgb[1, 1] * Y / 0.5 + K_rgb[1, 2]
    assert out[int(round(vr)), int(round(ur))] == pytest.approx(0.5)
    # The background plane keeps its depth, with no holes inside the covered area (IR pixels are
    # larger than RGB pixels here: 300 / 250, so each is splatted as a 2x2 block).
    assert out[20, 40] == pytest.approx(1.0)
    assert (out[5:-5, 20:-20] > 0).mean() > 0.97
    # Left of the square in the RGB view, the background it hides from the IR camera is a hole
    # or background, never the square's own depth spread over it.
    assert np.all(out[int(vr), :int(round(ur)) - 40] != 0.5)


def test_ir_window_covers_the_rgb_view_and_the_search_range():
    rig = _rig(width_px=400)
    K_rgb = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
    depth = np.full((120, 160), 1.0)
    x0, y0, x1, y1 = ir_window(rig, K_rgb, depth)
    corners = np.array([[0, 0], [159, 0], [0, 119], [159, 119]], float)
    X = (corners[:, 0] - 79.5) / 200.0 - rig.left_in_rgb_m[0]
    Y = (corners[:, 1] - 59.5) / 200.0
    u = rig.fx_px * X + rig.K[0, 2]
    v = rig.fx_px * Y + rig.K[1, 2]
    assert x0 <= u.min() - rig.num_disparities and u.max() <= x1
    assert y0 <= v.min() and v.max() <= y1
    Kw = window_intrinsics(rig.K, (x0, y0, x1, y1))
    assert Kw[0, 2] == rig.K[0, 2] - x0 and Kw[1, 2] == rig.K[1, 2] - y0
    assert ir_window(rig, K_rgb, np.full((120, 160), np.inf)) is None


def test_rig_from_profile_focal_length_and_camera_positions():
    p = types.SimpleNamespace(width_px=1280, height_px=720, hfov_deg=90.0, baseline_m=0.05,
                              rgb_offset_m=(-0.015, 0.0, 0.0), projector_offset_m=(0.0275, 0.0, 0.0),
                              min_depth_m=0.28, max_depth_m=10.0, num_disparities=128, block_size=7, dot_count=10)
    rig = rig_from_profile(p)
    assert rig.fx_px == pytest.approx(640.0)
    assert rig.left_in_rgb_m == pytest.approx((0.015, 0.0, 0.0))


def test_expose_ir_shares_the_left_exposure_and_is_seeded():
    rad = np.linspace(0, 2, 1000).reshape(20, 50)
    rad[0, :3] = 10.0  # a specular glint, brighter than the exposure's percentile
    a, s = expose_ir(rad, np.random.default_rng(0))
    b, s2 = expose_ir(rad, np.random.default_rng(0))
    assert np.array_equal(a, b) and s == s2
    c, s3 = expose_ir(rad * 0.5, np.random.default_rng(1), s)
    assert s3 == s and c.mean() < 0.6 * a.mean()  # the same exposure on half the light: darker
    assert np.all(a[0, :3] == 255) and a[1:].max() < 255  # above white saturates


def test_plane_fit_rms():
    v, u = np.mgrid[0:50, 0:80]
    plane = 3.0 + 0.1 * u - 0.05 * v
    mask = np.ones(plane.shape, bool)
    assert plane_fit_rms(plane, mask)[0] < 1e-9
    noisy = plane + np.random.default_rng(0).normal(0, 0.2, plane.shape)
    rms, n = plane_fit_rms(noisy, mask)
    assert n == plane.size and rms == pytest.approx(0.2, rel=0.1)
