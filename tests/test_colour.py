"""The colour benchmark's yardstick: CIEDE2000 against Sharma, Wu and Dalal's published test
pairs, the white balance fit, and a small run of the benchmark itself."""

import dataclasses

import numpy as np
import pytest

from benchmarks.colour import (CHART_SRGB, ciede2000, colour_errors, fit_gains, linear_to_lab, linear_to_srgb,
                               srgb_to_linear)

# Sharma, Wu and Dalal (2005), "The CIEDE2000 color-difference formula", Table 1: L1 a1 b1 L2 a2 b2 dE00.
SHARMA = [
    (50.0000, 2.6772, -79.7751, 50.0000, 0.0000, -82.7485, 2.0425),
    (50.0000, 3.1571, -77.2803, 50.0000, 0.0000, -82.7485, 2.8615),
    (50.0000, 2.8361, -74.0200, 50.0000, 0.0000, -82.7485, 3.4412),
    (50.0000, -1.3802, -84.2814, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, -1.1848, -84.8006, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, -0.9009, -85.5211, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, 0.0000, 0.0000, 50.0000, -1.0000, 2.0000, 2.3669),
    (50.0000, -1.0000, 2.0000, 50.0000, 0.0000, 0.0000, 2.3669),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0009, 7.1792),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0010, 7.1792),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0011, 7.2195),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0012, 7.2195),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0009, -2.4900, 4.8045),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0010, -2.4900, 4.8045),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0011, -2.4900, 4.7461),
    (50.0000, 2.5000, 0.0000, 50.0000, 0.0000, -2.5000, 4.3065),
    (50.0000, 2.5000, 0.0000, 73.0000, 25.0000, -18.0000, 27.1492),
    (50.0000, 2.5000, 0.0000, 61.0000, -5.0000, 29.0000, 22.8977),
    (50.0000, 2.5000, 0.0000, 56.0000, -27.0000, -3.0000, 31.9030),
    (50.0000, 2.5000, 0.0000, 58.0000, 24.0000, 15.0000, 19.4535),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.1736, 0.5854, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.2972, 0.0000, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 1.8634, 0.5757, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.2592, 0.3350, 1.0000),
    (60.2574, -34.0099, 36.2677, 60.4626, -34.1751, 39.4387, 1.2644),
    (63.0109, -31.0961, -5.8663, 62.8187, -29.7946, -4.0864, 1.2630),
    (61.2901, 3.7196, -5.3901, 61.4292, 2.2480, -4.9620, 1.8731),
    (35.0831, -44.1164, 3.7933, 35.0232, -40.0716, 1.5901, 1.8645),
    (22.7233, 20.0904, -46.6940, 23.0331, 14.9730, -42.5619, 2.0373),
    (36.4612, 47.8580, 18.3852, 36.2715, 50.5065, 21.2231, 1.4146),
    (90.8027, -2.0831, 1.4410, 91.1528, -1.6435, 0.0447, 1.4441),
    (90.9257, -0.5406, -0.9208, 88.6381, -0.8985, -0.7239, 1.5381),
    (6.7747, -0.2908, -2.4247, 5.8714, -0.0985, -2.2286, 0.6377),
    (2.0776, 0.0795, -1.1350, 0.9033, -0.0636, -0.5514, 0.9082),
]


def test_ciede2000_gives_the_published_differences_of_every_test_pair_both_ways():
    t = np.array(SHARMA)
    np.testing.assert_allclose(ciede2000(t[:, 0:3], t[:, 3:6]), t[:, 6], atol=5e-5)
    np.testing.assert_allclose(ciede2000(t[:, 3:6], t[:, 0:3]), t[:, 6], atol=5e-5)
    assert ciede2000([50, 10, 10], [50, 10, 10]) == 0.0


def test_srgb_lab_round_trip_and_the_white_point():
    c = np.random.default_rng(0).uniform(0, 1, (50, 3))
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(c)), c, atol=1e-12)
    np.testing.assert_allclose(linear_to_lab([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=1e-6)
    # sRGB (255, 0, 0) is CIELAB (53.24, 80.09, 67.20) under D65.
    np.testing.assert_allclose(linear_to_lab([1.0, 0.0, 0.0]), [53.24, 80.09, 67.20], atol=0.02)


def test_a_tinted_darker_chart_is_corrected_by_gains_fitted_on_its_neutrals_and_a_washed_out_one_is_not():
    ref = np.array([c for _, c in CHART_SRGB], float)
    lin = srgb_to_linear(ref / 255.0)
    tinted = 255 * linear_to_srgb(lin * [0.5, 0.4, 0.3])  # a warm light, one stop down
    err, _ = colour_errors(tinted, ref)
    assert err.max() < 0.05  # exactly invertible: what the white balance and gain are for
    assert np.allclose(fit_gains(lin * [0.5, 0.4, 0.3], lin), [2.0, 2.5, 1 / 0.3])
    washed = 255 * linear_to_srgb(0.6 * lin + 0.4 * lin.mean(axis=1, keepdims=True))  # 40 % desaturated
    err, _ = colour_errors(washed, ref)
    assert np.median(err) > 5


@pytest.mark.blender
@pytest.mark.slow
def test_the_colour_benchmark_runs_small_and_prints_its_figures(bpy_module, capsys):
    from benchmarks.colour import main

    code = main(["--draws", "1", "--scenes", "1", "--set", "camera.width_px=160", "--set", "camera.height_px=120",
                 "--set", "render.samples=8", "--set", "objects.count=[4,4]",
                 "--candidate", "standard,none,-1", "--candidate", "agx"])
    out = capsys.readouterr().out
    assert code in (0, 1)
    assert "| colour management | chart CIEDE2000 median" in out and "clipped object pixels" in out
    assert "the preset (" in out


@pytest.mark.blender
def test_colour_management_comes_from_the_preset_and_a_preview_puts_the_artists_back(bpy_module):
    """View transform, look, exposure, gamma, display and white balance are written whatever the
    scene had (a factory scene's AgX, an artist's Filmic with white balance on), and
    settings_preserved puts the artist's back."""
    from pipeline.blender.cycles import configure_look
    from pipeline.blender.settings import settings_preserved
    from pipeline.core.config.config import SceneConfig

    scene = bpy_module.data.scenes.new("colour_probe")
    try:
        vs = scene.view_settings
        vs.view_transform, vs.exposure, vs.gamma = "Filmic", 1.5, 1.2
        if hasattr(vs, "use_white_balance"):
            vs.use_white_balance = True
        render = SceneConfig().replace(render={"view_transform": "agx", "look": "punchy", "exposure": -2.0}).render
        with settings_preserved(scene):
            configure_look(scene, render)
            assert (vs.view_transform, vs.look, vs.exposure, vs.gamma) == ("AgX", "AgX - Punchy", -2.0, 1.0)
            assert scene.display_settings.display_device == "sRGB" and not vs.use_curve_mapping
            assert not getattr(vs, "use_white_balance", False)
            configure_look(scene, SceneConfig().render)
            default = SceneConfig().render
            assert vs.view_transform.lower().replace(" ", "_") == default.view_transform
            assert vs.exposure == pytest.approx(default.exposure)
        assert (vs.view_transform, vs.exposure, vs.gamma) == ("Filmic", 1.5, pytest.approx(1.2))
        assert getattr(vs, "use_white_balance", True)
        # The preset refuses this pair (tests/core/test_config.py); the Blender layer still names it.
        with pytest.raises(ValueError, match="render.look: the Standard view transform has no 'Punchy' look"):
            configure_look(scene, dataclasses.replace(SceneConfig().render, view_transform="standard",
                                                      look="punchy"))
    finally:
        bpy_module.data.scenes.remove(scene)
