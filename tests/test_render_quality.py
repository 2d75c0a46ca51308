"""What the render-quality benchmark's figures rest on: its image measures, and a reference
region that holds a full-frame render's pixels, sampled with a noise seed of its own."""

import numpy as np
import pytest

from support import ROOT


def test_psnr_and_ssim_score_equal_images_perfect_and_noise_lower():
    from benchmarks.render_quality import psnr, ssim

    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert psnr(a, a) == float("inf") and ssim(a, a) == pytest.approx(1.0)
    b = np.clip(a.astype(int) + rng.integers(-8, 9, a.shape), 0, 255).astype(np.uint8)
    c = np.clip(a.astype(int) + rng.integers(-32, 33, a.shape), 0, 255).astype(np.uint8)
    assert 20 < psnr(a, c) < psnr(a, b) < 40
    assert ssim(a, c) < ssim(a, b) < 1.0
    one = a.astype(np.int16)
    one[0, 0, 0] = 255 - one[0, 0, 0]  # one value off by d: MSE d^2 / size
    d = abs(int(one[0, 0, 0]) - int(a[0, 0, 0]))
    assert psnr(a, one.astype(np.uint8)) == pytest.approx(10 * np.log10(255.0 ** 2 * a.size / d ** 2))


def test_the_psnr_target_is_judged_scene_by_scene_not_on_the_rows_medians():
    """A setting 1 dB worse on every scene but one can have today's median PSNR; the paired
    per-scene change shows the loss."""
    from benchmarks.render_quality import paired_psnr_change

    today = [{"psnr": p} for p in (34.0, 35.0, 41.0, 42.0)]
    worse = [{"psnr": p} for p in (33.0, 40.0, 37.0, 41.0)]  # -1, +5, -4, -1: medians of rows 38.5 = 38.5
    change = paired_psnr_change({"today": today, "worse": worse}, "today")
    assert change["today"] == (0.0, 0.0)
    assert change["worse"] == (pytest.approx(-1.0), pytest.approx(-4.0))
    with pytest.raises(ValueError, match="'short' has 1 scenes, 'today' 4"):
        paired_psnr_change({"today": today, "short": worse[:1]}, "today")


def test_reference_tiles_spread_over_the_frame_and_are_scored_together():
    from benchmarks.render_quality import centred_region, region_boxes, tiles_psnr_ssim, psnr, ssim

    boxes = region_boxes(640, 480, 0.1, 3)
    assert len(boxes) == 9 and len({(b[2] - b[0], b[3] - b[1]) for b in boxes}) == 1
    assert boxes[0] == (75, 56, 138, 103) and boxes[4] == (288, 216, 351, 263)  # 64 x 48, centres at 1/6, 1/2
    assert all(0 <= x0 <= x1 < 640 and 0 <= y0 <= y1 < 480 for x0, y0, x1, y1 in boxes)
    assert region_boxes(640, 480, 0.25, 1) == [centred_region(640, 480, 0.25)]
    with pytest.raises(ValueError, match="4 x 4 tiles of 0.3"):
        region_boxes(640, 480, 0.3, 4)
    # Scored together: the PSNR of all the tiles' inner pixels, the mean of their SSIMs.
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    boxes = region_boxes(64, 48, 0.25, 2)
    refs = [image[y0:y1 + 1, x0:x1 + 1].copy() for x0, y0, x1, y1 in boxes]
    assert tiles_psnr_ssim(image, refs, boxes, 2) == (float("inf"), pytest.approx(1.0))
    refs[3][5, 5, 0] ^= 0x40  # one value off by 64, inside the margin-less part of the last tile
    inner = [r[2:-2, 2:-2] for r in refs]
    crops = [image[y0:y1 + 1, x0:x1 + 1][2:-2, 2:-2] for x0, y0, x1, y1 in boxes]
    got = tiles_psnr_ssim(image, refs, boxes, 2)
    assert got[0] == pytest.approx(psnr(np.concatenate(crops), np.concatenate(inner)))
    assert got[1] == pytest.approx(np.mean([ssim(c, r) for c, r in zip(crops, inner)])) and got[1] < 1.0


def test_candidates_are_parsed_as_toml_values_and_bad_ones_name_the_problem():
    from benchmarks.render_quality import parse_candidate

    assert parse_candidate("s32:samples=32,adaptive_threshold=0.05,denoise_prefilter=fast") == (
        "s32", {"samples": 32, "adaptive_threshold": 0.05, "denoise_prefilter": "fast"})
    with pytest.raises(SystemExit, match="expected NAME:KEY=VALUE"):
        parse_candidate("samples=32")
    with pytest.raises(SystemExit, match="'samples' is not KEY=VALUE"):
        parse_candidate("s:samples")


def _quick_scene(bpy_module, objects: int, width: int, height: int):
    """The quick preset's first image, ``objects`` objects at ``width`` x ``height``, built and
    dropped in the factory scene, rendered at 4 samples, undenoised, without adaptive sampling:
    (config, BuiltScene)."""
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import build_and_drop, load_libraries

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    cfg = load_preset(f"{ROOT}/presets/quick.toml").replace(
        objects={"count": [objects, objects]}, camera={"width_px": width, "height_px": height},
        render={"samples": 4, "denoise": False, "adaptive_threshold": 0.0})
    _, built, _ = build_and_drop(cfg, load_libraries(cfg), plan_images(cfg)[0], bpy_module.context.scene)
    return cfg, built


@pytest.mark.blender
def test_the_reference_region_holds_the_full_frame_pixels_and_its_seed_changes_the_noise(bpy_module):
    """The benchmark renders its converged reference on a centred region only: that region must
    hold the pixels a full-frame render gives (same seed), and the reference's own seed must
    give other noise, so that a candidate's samples are not the reference's first ones."""
    from benchmarks.render_quality import REFERENCE_SEED, centred_region, region_boxes, render_region
    from pipeline.blender.passes import render_photoreal

    cfg, built = _quick_scene(bpy_module, 6, 96, 72)
    # Blender dithers the 8-bit image by a hash of the pixel's place in the buffer it saves,
    # which a cropped region moves by up to 2 levels: compare the rendered pixels without it.
    built.scene.render.dither_intensity = 0.0
    full, _, _ = render_photoreal(built, cfg.render)
    corner = region_boxes(96, 72, 0.25, 3)[0]  # a tile of the grid the benchmark measures on
    x0, y0, x1, y1 = corner
    np.testing.assert_array_equal(render_region(built, cfg.render, corner, seed=0), full[y0:y1 + 1, x0:x1 + 1])
    box = centred_region(96, 72, 0.5)
    x0, y0, x1, y1 = box
    crop = full[y0:y1 + 1, x0:x1 + 1]
    np.testing.assert_array_equal(render_region(built, cfg.render, box, seed=0), crop)
    other = render_region(built, cfg.render, box, seed=REFERENCE_SEED)
    assert other.shape == crop.shape and REFERENCE_SEED != 0
    assert np.abs(other.astype(int) - crop).max() > 8  # another noise pattern at 4 samples
    assert not built.scene.render.use_border  # the border is put back


def test_the_reference_renders_every_sample_undenoised_unclamped_and_unfiltered():
    from benchmarks.render_quality import reference_config
    from pipeline.core.config.config import SceneConfig

    ref = reference_config(SceneConfig().render, 4096)
    assert (ref.samples, ref.adaptive_threshold, ref.denoise, ref.clamp_indirect, ref.filter_glossy) == (
        4096, 0.0, False, 0.0, 0.0)
    assert ref.caustics and ref.max_bounces == SceneConfig().render.max_bounces


def test_the_light_sum_check_passes_light_that_adds_up_and_stops_on_light_that_does_not():
    from benchmarks.render_quality import LightSumError, check_light_sum, light_sum_ratio

    rng = np.random.default_rng(2)
    world = [rng.uniform(0, 1, (8, 8, 3)) for _ in range(3)]
    lamps = [rng.uniform(0, 2, (8, 8, 3)) for _ in range(3)]
    assert light_sum_ratio([w + l for w, l in zip(world, lamps)], world, lamps) == pytest.approx(1.0)
    check_light_sum(1, 1.0099)
    dim = light_sum_ratio([0.93 * (w + l) for w, l in zip(world, lamps)], world, lamps)
    assert dim == pytest.approx(0.93)
    with pytest.raises(LightSumError, match="scene 6: .* give 0.9300 of the light"):
        check_light_sum(6, dim)
    with pytest.raises(LightSumError):
        check_light_sum(2, float("nan"))


def test_the_verdict_needs_speed_the_median_and_the_worst_scene_and_a_converged_reference(capsys):
    from benchmarks.render_quality import summary

    def rows(idle, psnrs):
        return [{"wall": idle, "cpu": 2 * idle, "psnr": p, "ssim": 0.99, "image": idle, "idle": idle} for p in psnrs]

    refs = [{"scene": i + 1, "agreement_db": 60.0, "own_db": 66.0, "light_sum": 1.0} for i in range(3)]
    previous = rows(40.0, (44.0, 45.0, 46.0))
    cases = [((19.0, (44.2, 44.8, 46.0)), True),   # 2.1x, median -0.2, worst -0.2
             ((21.0, (44.2, 44.8, 46.0)), False),  # 1.9x
             ((19.0, (42.4, 44.8, 46.0)), False),  # median -0.2 but one scene -1.6 dB
             ((19.0, (43.4, 44.4, 46.0)), False)]  # median -0.6
    for (idle, psnrs), want in cases:
        table = {"previous": previous, "preset": rows(idle, psnrs)}
        assert summary(table, [("previous", None), ("preset", None)], refs, [1.0] * 3, 3) is want
    noisy = [dict(r, own_db=47.0) for r in refs]  # the reference's noise would lower a 46 dB candidate by 2.5 dB
    table = {"previous": previous, "preset": rows(19.0, (44.2, 44.8, 46.0))}
    assert summary(table, [("previous", None), ("preset", None)], noisy, [1.0] * 3, 3) is False
    assert "MISSED: the reference's own noise" in capsys.readouterr().out


def test_a_16_bit_png_is_read_whole_through_every_row_filter(tmp_path):
    """read_png16 undoes each PNG row filter (None, Sub, Up, Average, Paeth), which Pillow's
    8-bit reading of a 16-bit file cannot be checked against: encode each by the specification."""
    import struct
    import zlib

    from benchmarks.render_quality import read_png16

    rng = np.random.default_rng(3)
    h, w = 5, 4
    image = rng.integers(0, 65536, (h, w, 3)).astype(">u2")
    rows = image.reshape(h, -1).view(np.uint8).reshape(h, -1).astype(int)
    bpp, out, prev = 6, b"", np.zeros(rows.shape[1], int)
    for y, kind in zip(range(h), (0, 1, 2, 3, 4)):
        row = rows[y]
        left = np.r_[np.zeros(bpp, int), row[:-bpp]]
        corner = np.r_[np.zeros(bpp, int), prev[:-bpp]]
        paeth = np.empty_like(row)
        for x in range(len(row)):
            p = left[x] + prev[x] - corner[x]
            pa, pb, pc = abs(p - left[x]), abs(p - prev[x]), abs(p - corner[x])
            paeth[x] = left[x] if pa <= pb and pa <= pc else prev[x] if pb <= pc else corner[x]
        pred = {0: 0, 1: left, 2: prev, 3: (left + prev) // 2, 4: paeth}[kind]
        out += bytes([kind]) + ((row - pred) % 256).astype(np.uint8).tobytes()
        prev = row

    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))

    path = tmp_path / "image.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(out)) + chunk(b"IEND", b""))
    np.testing.assert_array_equal(read_png16(str(path)), image.astype(np.float64))


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
@pytest.mark.blender
def test_the_reference_regions_colour_managed_and_lit_apart_put_everything_back(bpy_module):
    """A candidate's 8-bit image is the render's own PNG; the reference's float display values are
    the same colour management without the 8-bit step; rendering lit by the world alone and by
    the lamps alone leaves both lights in place, and the two add up to the light of both."""
    from benchmarks.render_quality import (centred_region, display_float, display_rgb, light_sum_ratio, lit_apart,
                                           reference_config, render_region, timed_render)
    from pipeline.blender.passes import render_photoreal

    cfg, built = _quick_scene(bpy_module, 4, 64, 48)
    scene = built.scene
    scene.render.dither_intensity = 0.0  # compare colour management alone
    full, _, _ = render_photoreal(built, cfg.render)
    rgb, linear, _, _ = timed_render(built, cfg.render)
    np.testing.assert_array_equal(rgb, full)
    np.testing.assert_array_equal(display_rgb(scene, linear), full)
    assert np.abs(display_float(scene, linear) - full).max() <= 0.51  # the 8-bit step only

    box = centred_region(64, 48, 0.5)
    lamps = [ob for ob in built.collection.all_objects if ob.type == "LIGHT"]
    world = scene.world
    ref_cfg = reference_config(cfg.render, 256)
    together = [render_region(built, ref_cfg, box, seed=1, linear=True)]
    world_lit, lamp_lit = lit_apart(built, ref_cfg, [box], seed=2)
    assert scene.world is world and lamps and not any(ob.hide_render for ob in lamps)
    assert world_lit[0].mean() > 1e-3 and lamp_lit[0].mean() > 1e-3  # both kinds of light reach the region
    assert light_sum_ratio(together, world_lit, lamp_lit) == pytest.approx(1.0, abs=0.03)


def test_the_reference_bias_is_the_share_of_its_noise_in_the_measured_error():
    from benchmarks.render_quality import reference_bias_db

    # Equal noise: the reference's MSE is half of what the candidate measured, 3.01 dB.
    assert reference_bias_db(40.0, 40.0 + 10 * np.log10(2)) == pytest.approx(10 * np.log10(2))
    assert reference_bias_db(40.0, 60.0) == pytest.approx(10 * np.log10(1 / (1 - 0.01)))
    assert reference_bias_db(40.0, 40.0) == float("inf") and reference_bias_db(40.0, 39.0) == float("inf")


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_more_reference_samples_are_a_new_pair_of_seeds_averaged_in(bpy_module):
    """refine_reference doubles the samples with two seeds unused so far, each half the mean of
    its seeds' renders, and the doubled reference's halves agree better than the first pair."""
    from benchmarks.render_quality import refine_reference, reference_regions

    cfg, built = _quick_scene(bpy_module, 4, 64, 48)
    boxes = [(8, 8, 23, 23), (40, 24, 55, 39)]
    ref = reference_regions(built, cfg.render, boxes, 16, 4)
    more = refine_reference(built, cfg.render, boxes, ref)
    again = refine_reference(built, cfg.render, boxes, more)
    assert (ref["samples"], more["samples"], again["samples"]) == (16, 32, 64)
    assert more["light_sum"] == ref["light_sum"]
    for r in (more, again):
        for lin, a, b in zip(r["linear"], *r["halves"]):
            np.testing.assert_allclose(lin, 0.5 * (a + b))
    # The new pair is not the old one again (other seeds), so the halves changed.
    assert not np.array_equal(more["halves"][0][0], ref["halves"][0][0])
    assert again["agreement_db"] > ref["agreement_db"]
