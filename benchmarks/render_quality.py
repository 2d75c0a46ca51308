"""Seconds per image next to image quality, for Cycles settings side by side in one run.

Each scene of the preset is built and dropped once, then rendered by every candidate
setting (full frame, exactly as the pipeline renders it: ``render_photoreal``) and by a
converged reference. The reference is affordable because it renders only small regions
of the frame, 3 x 3 of them on a regular grid (``--tiles``), so that the ground around the
bin, its walls and the objects weigh as much as they do in the image (``render.use_border``;
Cycles' samples depend on the pixel, not on the border, so a region's pixels are the ones a
full-frame render would give, up to Blender's dither of the 8-bit image;
tests/test_render_quality.py checks it), with many samples and a very low adaptive
threshold, under a Cycles seed of its own, and lit in two renders, one by the HDRI world
alone and one by the lamps alone, summed in linear light (``reference_regions``: one render
with both loses much of the world's light on glossy surfaces). PSNR and SSIM of the display-referred RGB (the
8-bit image the dataset stores) are taken over the regions' pixels together, each less a
margin where a cropped denoise sees fewer neighbours; a denoised candidate is
compared with the denoised reference, an undenoised one with the undenoised reference
("after the same denoiser").

Candidates run one after another on the same scene, in an order rotated from scene to
scene, so a shared machine's load falls on all of them alike; the table gives medians
over the scenes, wall seconds and the process's CPU seconds (all render threads). The
images/hour column adds the scene's physics and mask time (the same for every render
setting) to the render time.

    python benchmarks/render_quality.py                        # 3 default-preset scenes, 640x480
    python benchmarks/render_quality.py --scenes 1 --set camera.width_px=320 --set camera.height_px=240
    python benchmarks/render_quality.py --levers               # also every lever alone, from today's settings
    real-blender -b --python benchmarks/render_quality.py -- --scenes 1   # inside a Blender program
    python benchmarks/render_quality.py --candidate "s32:samples=32,adaptive_threshold=0.05"   # from today's

Target (issue 13): the preset's settings give at least 2x the images per hour of
"today" (64 samples, threshold 0.02, OpenImageDenoise) at a PSNR at most 0.5 dB lower: the
median over the scenes of each scene's PSNR change against today's on the same scene (the
table also gives the worst scene's). Exit code 1 when it is missed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import runpy
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__":  # also run inside a Blender program, where the package is not installed
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "pipeline" / "render.py"))["find_dependencies"]()

import numpy as np  # noqa: E402

TARGET_SPEEDUP, TARGET_PSNR_DROP = 2.0, 0.5

# The reference's Cycles seed. Candidates render with the pipeline's seed 0; with the same seed
# a candidate's samples would be the reference's first ones, and the more samples a candidate
# takes, the more its PSNR would read high.
REFERENCE_SEED = 7

# The settings the pipeline rendered with before issue 13 (Cycles' own defaults for the rest).
TODAY = {"samples": 64, "adaptive_threshold": 0.02, "adaptive_min_samples": 0, "denoise": True,
         "denoise_passes": "albedo_normal", "denoise_prefilter": "accurate", "denoise_quality": "high",
         "max_bounces": 8, "light_tree": True, "clamp_indirect": 10.0, "caustics": True,
         "filter_glossy": 1.0, "path_guiding": False, "world_map_px": 512, "sampling_pattern": "tabulated_sobol"}

# Today's physics, where the preset changed it (the drop is timed with both).
TODAY_PHYSICS = {"substeps": 10}

# One lever at a time, each from TODAY.
LEVERS = [
    ("samples 32", {"samples": 32}),
    ("samples 16", {"samples": 16}),
    ("threshold 0.05", {"adaptive_threshold": 0.05}),
    ("threshold 0.1", {"adaptive_threshold": 0.1}),
    ("min samples 8, threshold 0.1", {"adaptive_min_samples": 8, "adaptive_threshold": 0.1}),
    ("prefilter fast", {"denoise_prefilter": "fast"}),
    ("denoiser guides: albedo only", {"denoise_passes": "albedo"}),
    ("denoiser quality balanced", {"denoise_quality": "balanced"}),
    ("light tree off", {"light_tree": False}),
    ("max bounces 4", {"max_bounces": 4}),
    ("max bounces 2", {"max_bounces": 2}),
    ("clamp indirect 2", {"clamp_indirect": 2.0}),
    ("caustics off", {"caustics": False}),
    ("filter glossy 2", {"filter_glossy": 2.0}),
    ("path guiding", {"path_guiding": True}),
    ("world importance map 2048", {"world_map_px": 2048}),
    ("samples 32, path guiding", {"samples": 32, "path_guiding": True}),
]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 images, dB (inf when equal)."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def _gaussian_blur(x: np.ndarray, sigma: float = 1.5, radius: int = 5) -> np.ndarray:
    """Separable Gaussian filter over the first two axes, 'valid' region only."""
    t = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-t ** 2 / (2 * sigma ** 2))
    k /= k.sum()
    n = 2 * radius + 1
    rows = sum(k[i] * x[i:x.shape[0] - n + 1 + i] for i in range(n))
    return sum(k[i] * rows[:, i:x.shape[1] - n + 1 + i] for i in range(n))


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean structural similarity (Wang et al. 2004: 11-tap Gaussian window, sigma 1.5, K1 0.01,
    K2 0.03, L 255) of two uint8 images, averaged over the colour channels."""
    x, y = a.astype(np.float64), b.astype(np.float64)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    mx, my = _gaussian_blur(x), _gaussian_blur(y)
    vx = _gaussian_blur(x * x) - mx ** 2
    vy = _gaussian_blur(y * y) - my ** 2
    cov = _gaussian_blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx ** 2 + my ** 2 + c1) * (vx + vy + c2))
    return float(s.mean())


def paired_psnr_change(rows: dict, today: str) -> dict:
    """Per setting: (median, worst) over the scenes of its PSNR minus today's PSNR on the same
    scene, dB. Scenes differ by several dB, so the difference of two rows' medians can hide a
    loss on every scene but one: the target is judged on these paired differences."""
    base = [r["psnr"] for r in rows[today]]
    out = {}
    for name, r in rows.items():
        if len(r) != len(base):
            raise ValueError(f"{name!r} has {len(r)} scenes, today's row {len(base)}")
        d = [x["psnr"] - b for x, b in zip(r, base)]
        out[name] = (statistics.median(d), min(d))
    return out


def parse_candidate(text: str) -> tuple[str, dict]:
    """'name:key=value,key=value' -> (name, {render field: value}), values read as TOML."""
    import tomllib

    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"error: --candidate {text!r}: expected NAME:KEY=VALUE[,KEY=VALUE...]")
    values = {}
    for item in filter(None, body.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"error: --candidate {text!r}: {item!r} is not KEY=VALUE")
        try:
            values[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            values[key.strip()] = value.strip()
    return name, values


def centred_region(width: int, height: int, fraction: float) -> tuple:
    """Inclusive pixel box (x0, y0, x1, y1), rows from the top, of a centred ``fraction`` of each side."""
    w, h = max(16, round(width * fraction)), max(16, round(height * fraction))
    x0, y0 = (width - w) // 2, (height - h) // 2
    return x0, y0, x0 + w - 1, y0 + h - 1


def check_tiles(fraction: float, tiles: int) -> None:
    """ValueError unless ``tiles`` x ``tiles`` regions of ``fraction`` of a side fit in the frame."""
    if tiles < 1 or not 0 < fraction * tiles <= 1:
        raise ValueError(f"{tiles} x {tiles} tiles of {fraction:g} of the frame's side do not fit in it")


def region_boxes(width: int, height: int, fraction: float, tiles: int = 1) -> list:
    """The reference's inclusive pixel boxes (x0, y0, x1, y1), rows from the top: ``tiles`` x
    ``tiles`` boxes of ``fraction`` of each side, centred on a regular grid over the frame (box
    (i, j)'s centre at ((i + 0.5) / tiles, (j + 0.5) / tiles) of the frame), so the measure sees
    the ground around the bin, its walls and the objects in the proportion the image has them;
    one tile is the centred region (``centred_region``)."""
    check_tiles(fraction, tiles)
    if tiles == 1:
        return [centred_region(width, height, fraction)]
    w, h = max(16, round(width * fraction)), max(16, round(height * fraction))
    boxes = []
    for j in range(tiles):
        for i in range(tiles):
            x0 = min(max(0, round((i + 0.5) * width / tiles - w / 2)), width - w)
            y0 = min(max(0, round((j + 0.5) * height / tiles - h / 2)), height - h)
            boxes.append((x0, y0, x0 + w - 1, y0 + h - 1))
    return boxes


def tiles_psnr_ssim(image: np.ndarray, refs: list, boxes: list, margin: int) -> tuple:
    """PSNR over the pixels of every box (less ``margin``) together, and the mean of the boxes'
    SSIM (equal-sized boxes: the mean over those pixels), of full-frame ``image`` against the
    reference crops ``refs``."""
    inner = (slice(margin, -margin or None), slice(margin, -margin or None))
    crops = [image[y0:y1 + 1, x0:x1 + 1][inner] for x0, y0, x1, y1 in boxes]
    refs = [r[inner] for r in refs]
    flat = np.concatenate([c.reshape(-1, c.shape[-1]) for c in crops])
    flat_ref = np.concatenate([r.reshape(-1, r.shape[-1]) for r in refs])
    return psnr(flat, flat_ref), float(np.mean([ssim(c, r) for c, r in zip(crops, refs)]))


def render_region(built, render_cfg, box, seed: int = REFERENCE_SEED, linear: bool = False) -> np.ndarray:
    """The photoreal RGB of pixel box ``box`` only (Cycles' render border, cropped), sampled
    with Cycles seed ``seed``: the 8-bit display-referred image, or with ``linear`` the
    scene-linear float one (before the view transform)."""
    from pipeline.blender.cycles import configure_photoreal
    from pipeline.blender.passes import render_photoreal
    from pipeline.blender.render_result import render_to_arrays, set_border

    r = built.scene.render
    saved = (r.use_border, r.use_crop_to_border, r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y)
    set_border(built.scene, box)
    try:
        if linear:
            configure_photoreal(built.scene, render_cfg, seed=seed)
            with tempfile.TemporaryDirectory() as tmp:
                ch, _ = render_to_arrays(built.scene, tmp, "reference")
            rgb = np.stack([ch[f"Combined.{c}"] for c in "RGB"], axis=-1)
        else:
            rgb, _, _ = render_photoreal(built, render_cfg, seed=seed)
    finally:
        (r.use_border, r.use_crop_to_border, r.border_min_x, r.border_max_x, r.border_min_y,
         r.border_max_y) = saved
    x0, y0, x1, y1 = box
    if rgb.shape[:2] != (y1 - y0 + 1, x1 - x0 + 1):
        raise RuntimeError(f"reference region came back {rgb.shape[1]}x{rgb.shape[0]} px, expected {box}")
    return rgb


def display_rgb(scene, linear: np.ndarray) -> np.ndarray:
    """Scene-linear float RGB (H, W, 3) through ``scene``'s view transform, look, exposure and
    dither to the 8-bit RGB a render's PNG holds (Blender's own colour management)."""
    import bpy
    from PIL import Image

    from pipeline.blender.render_result import save_png

    h, w, _ = linear.shape
    img = bpy.data.images.new("amodal_display_rgb", w, h, alpha=True, float_buffer=True)
    try:
        rgba = np.concatenate([linear, np.ones((h, w, 1), linear.dtype)], axis=-1)[::-1]  # Blender: bottom row first
        img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "display.png")
            save_png(scene, path, image=img)
            with Image.open(path) as im:
                return np.array(im.convert("RGB"))
    finally:
        bpy.data.images.remove(img)


def reference_regions(built, render_cfg, boxes, seed: int = REFERENCE_SEED) -> list:
    """The converged reference of each box in ``boxes``: the image lit by the world alone plus
    the image lit by the lamps alone, summed in linear light, through the view transform.

    Light adds up, so this is the image with every light. One render with both is not: with the
    HDRI world and the area lights together, Cycles 5.0 loses much of the world's light that
    glossy surfaces reflect (a metal bin's walls: 19 levels darker on a tile, the same at 1024
    and 16384 samples, light tree on or off; docs/scale.md), while each light alone
    renders the same with the light tree on and off.
    """
    scene = built.scene
    lamps = [ob for ob in built.collection.all_objects if ob.type == "LIGHT" and not ob.hide_render]
    if scene.world is None or not lamps:
        return [render_region(built, render_cfg, box, seed) for box in boxes]
    world = scene.world
    try:
        for ob in lamps:
            ob.hide_render = True
        lit = [render_region(built, render_cfg, box, seed, linear=True) for box in boxes]
        for ob in lamps:
            ob.hide_render = False
        scene.world = None
        lit = [a + render_region(built, render_cfg, box, seed, linear=True) for a, box in zip(lit, boxes)]
    finally:
        scene.world = world
        for ob in lamps:
            ob.hide_render = False
    return [display_rgb(scene, a) for a in lit]


def timed_render(built, render_cfg):
    from pipeline.blender.passes import render_photoreal

    w, c = time.perf_counter(), time.process_time()
    rgb, _, _ = render_photoreal(built, render_cfg)
    return rgb, time.perf_counter() - w, time.process_time() - c


def run(cfg, candidates: list, scenes: int, fraction: float, margin: int, ref_samples: int,
        ref_threshold: float, save_dir: str | None, only: int | None = None, tiles: int = 1) -> dict:
    import bpy

    from pipeline.blender.cycles import photoreal_sampling
    from pipeline.blender.device import denoiser_available
    from pipeline.blender.passes import render_amodal
    from pipeline.blender.physics import simulate_drop
    from pipeline.blender.scene import build_scene
    from pipeline.core.plan import plan_images
    from pipeline.core.sampling import sample_scene
    from pipeline.generate import load_libraries

    libraries = load_libraries(cfg)
    jobs = plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0}))
    oidn = denoiser_available()
    results = {name: [] for name, _ in candidates}
    overhead = []
    for n, job in enumerate(jobs):
        if only is not None and n != only:
            continue
        spec = sample_scene(cfg, libraries[job.split], job.image_id, job.split, job.seed)
        old_physics = cfg.replace(physics=TODAY_PHYSICS).physics
        t, ct = time.perf_counter(), time.process_time()
        if old_physics != cfg.physics:  # time today's drop too, for today's s/image
            built = build_scene(spec, bpy.context.scene)
            simulate_drop(built, spec, old_physics)
            t_old, c_old = time.perf_counter() - t, time.process_time() - ct
            t, ct = time.perf_counter(), time.process_time()
        built = build_scene(spec, bpy.context.scene)
        settle = simulate_drop(built, spec, cfg.physics)
        physics, c_physics = time.perf_counter() - t, time.process_time() - ct
        if old_physics == cfg.physics:
            t_old, c_old = physics, c_physics
        t, ct = time.perf_counter(), time.process_time()
        render_amodal(built, cfg.render)
        masks, c_masks = time.perf_counter() - t, time.process_time() - ct
        overhead.append(physics + masks)
        today_overhead = t_old + masks
        # What an image costs on an idle machine of this many cores, from CPU seconds: the
        # render's threads use every core, the physics and the rest run on one.
        cores = os.cpu_count() or 1
        idle_over, idle_today = c_physics + c_masks, c_old + c_masks
        W, H = cfg.camera.width_px, cfg.camera.height_px
        boxes = region_boxes(W, H, fraction, tiles)
        x0, y0, x1, y1 = boxes[0]
        refs = {}
        for denoised in sorted({rc.denoise and oidn for _, rc in candidates}):
            ref_cfg = cfg.render.__class__(**{**cfg.render.__dict__, "samples": ref_samples,
                                              "adaptive_threshold": ref_threshold, "adaptive_min_samples": 64,
                                              "denoise": denoised, "clamp_indirect": 0.0, "caustics": True,
                                              "light_tree": True, "max_bounces": max(cfg.render.max_bounces, 16),
                                              "filter_glossy": 1.0, "path_guiding": False,
                                              "world_map_px": max(cfg.render.world_map_px, 4096),
                                              "sampling_pattern": "tabulated_sobol",  # its seed decorrelates it
                                              "fallback_samples": ref_samples,
                                              "fallback_adaptive_threshold": ref_threshold})
            t = time.perf_counter()
            refs[denoised] = reference_regions(built, ref_cfg, boxes)
            print(f"  scene {job.image_id}: reference {'denoised' if denoised else 'undenoised'} "
                  f"({ref_samples} samples, threshold {ref_threshold:g}, {len(boxes)} x {x1 - x0 + 1}x{y1 - y0 + 1} "
                  f"px, world and lamps apart) {time.perf_counter() - t:.1f} s", flush=True)
        order = candidates[n % len(candidates):] + candidates[:n % len(candidates)]
        for name, rc in order:
            rgb, wall, cpu = timed_render(built, rc)
            quality = tiles_psnr_ssim(rgb, refs[photoreal_sampling(rc).denoiser is not None], boxes, margin)
            row = {"wall": wall, "cpu": cpu, "psnr": quality[0], "ssim": quality[1],
                   "image": wall + (today_overhead if name == candidates[0][0] else overhead[-1]),
                   "idle": cpu / cores + (idle_today if name == candidates[0][0] else idle_over)}
            results[name].append(row)
            print(f"  scene {job.image_id}: {name}: {wall:.2f} s ({cpu:.1f} CPU s), PSNR {row['psnr']:.2f} dB, "
                  f"SSIM {row['ssim']:.4f}", flush=True)
            if save_dir:
                from PIL import Image

                os.makedirs(save_dir, exist_ok=True)
                crops = [rgb[b[1]:b[3] + 1, b[0]:b[2] + 1] for b in boxes]
                Image.fromarray(_mosaic(crops, tiles)).save(
                    os.path.join(save_dir, f"{job.image_id}_{name.replace(' ', '_')}.png"))
        if save_dir:
            from PIL import Image

            for d, ref in refs.items():
                Image.fromarray(_mosaic(ref, tiles)).save(os.path.join(save_dir, f"{job.image_id}_reference_{int(d)}.png"))
        print(f"  scene {job.image_id}: {len(built.objects)} objects, physics {physics:.2f} s "
              f"({settle.frames} frames; today's physics {t_old:.2f} s), masks {masks:.2f} s", flush=True)
    return {"rows": results, "overhead": overhead}


def _mosaic(crops: list, tiles: int) -> np.ndarray:
    """The tiles' crops in one image, in their grid's rows."""
    return np.concatenate([np.concatenate(crops[j * tiles:(j + 1) * tiles], axis=1) for j in range(tiles)], axis=0)


def hull_penetration_mm(built) -> float:
    """Deepest vertex of one object inside another's convex hull, mm (0 when none overlap).

    The default presets collide objects as convex hulls, so this is the overlap the
    physics engine was asked to prevent.
    """
    from scipy.spatial import ConvexHull

    shapes = []
    for ob in built.objects.values():
        v = np.empty(len(ob.data.vertices) * 3, np.float64)
        ob.data.vertices.foreach_get("co", v)
        m = np.array(ob.matrix_world)
        w = v.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        shapes.append((w, ConvexHull(w).equations, w.min(0), w.max(0)))
    deepest = 0.0
    for i, (va, _, lo_a, hi_a) in enumerate(shapes):
        for j, (_, eq, lo_b, hi_b) in enumerate(shapes):
            if i == j or (hi_a < lo_b).any() or (hi_b < lo_a).any():
                continue
            dist = va @ eq[:, :3].T + eq[:, 3]  # signed distance to each face plane, < 0 inside
            inside = (dist < 0).all(axis=1)
            if inside.any():
                deepest = max(deepest, float((-dist[inside]).min(axis=1).max()))
    return 1000.0 * deepest


def physics_table(cfg, scenes: int, variants: list) -> None:
    """Seconds, frames and deepest hull overlap of the drop under each [physics] variant."""
    import bpy

    from pipeline.blender.physics import simulate_drop
    from pipeline.blender.scene import build_scene
    from pipeline.core.plan import plan_images
    from pipeline.core.sampling import sample_scene
    from pipeline.generate import load_libraries

    libraries = load_libraries(cfg)
    jobs = plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0}))
    rows = {name: [] for name, _ in variants}
    for n, job in enumerate(jobs):
        for name, values in variants[n % len(variants):] + variants[:n % len(variants)]:
            pc = cfg.replace(physics=values)
            spec = sample_scene(pc, libraries[job.split], job.image_id, job.split, job.seed)
            built = build_scene(spec, bpy.context.scene)
            w, c = time.perf_counter(), time.process_time()
            settle = simulate_drop(built, spec, pc.physics)
            row = (time.perf_counter() - w, time.process_time() - c, settle.frames, hull_penetration_mm(built),
                   len(settle.removed), settle.settled)
            rows[name].append(row)
            print(f"  physics scene {job.image_id}: {name}: {row[0]:.2f} s ({row[1]:.1f} CPU s), {row[2]} frames, "
                  f"deepest hull overlap {row[3]:.2f} mm, {row[4]} left the bin", flush=True)
    print()
    print("| physics | s (wall) | CPU s | frames | deepest hull overlap, mm (worst scene) | left the bin |")
    print("|---|---|---|---|---|---|")
    for name, values in variants:
        r = rows[name]
        print(f"| {name} | {statistics.median(x[0] for x in r):.2f} | {statistics.median(x[1] for x in r):.1f} | "
              f"{statistics.median(x[2] for x in r):g} | {max(x[3] for x in r):.2f} | {sum(x[4] for x in r)} |")


def _parallel(argv: list, args) -> dict:
    """Run each scene in a process of its own, ``args.jobs`` at a time; merge their rows in scene order."""
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        procs, pending, parts = [], list(range(args.scenes)), {}
        while pending or procs:
            while pending and len(procs) < args.jobs:
                i = pending.pop(0)
                path = os.path.join(tmp, f"{i}.json")
                cmd = [sys.executable, os.path.abspath(__file__), *argv, "--only-scene", str(i), "--json", path]
                procs.append((i, path, subprocess.Popen(cmd)))
            time.sleep(0.5)
            for item in [x for x in procs if x[2].poll() is not None]:
                procs.remove(item)
                i, path, proc = item
                if proc.returncode != 0:
                    raise SystemExit(f"error: scene {i + 1}'s process failed (exit {proc.returncode})")
                with open(path) as fh:
                    parts[i] = json.load(fh)
    rows = {}
    for i in sorted(parts):
        for name, r in parts[i]["rows"].items():
            rows.setdefault(name, []).extend(r)
    return {"rows": rows, "overhead": [o for i in sorted(parts) for o in parts[i]["overhead"]]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="presets/default.toml")
    p.add_argument("--scenes", type=int, default=3, help="scenes to render (default 3)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a preset value for every candidate (e.g. camera.width_px=320)")
    p.add_argument("--candidate", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="another setting to measure: [render] fields changed from today's settings")
    p.add_argument("--today-set", default="", metavar="KEY=VALUE,...",
                   help="change today's row, e.g. denoise=false for what a build without OpenImageDenoise "
                        "rendered before")
    p.add_argument("--levers", action="store_true", help="also each lever alone, changed from today's settings")
    p.add_argument("--no-fallback", action="store_true",
                   help="leave out the preset's no-OpenImageDenoise fallback (undenoised) candidate")
    p.add_argument("--tiles", type=int, default=3,
                   help="the reference renders TILES x TILES regions on a regular grid over the frame "
                        "(default 3); 1: one centred region, what runs 1-6 of docs/scale.md measured on")
    p.add_argument("--region", type=float, default=None,
                   help="side of each reference region as a fraction of the frame's (default 0.1 with "
                        "tiles, 0.25 for one centred region)")
    p.add_argument("--margin", type=int, default=6, help="pixels left out at the region's edges (default 6)")
    p.add_argument("--reference-samples", type=int, default=2048)
    p.add_argument("--reference-threshold", type=float, default=0.002)
    p.add_argument("--physics", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="only time the drop: today's [physics] and this variant of it (repeatable)")
    p.add_argument("--jobs", type=int, default=1,
                   help="scenes rendered at once, each in a process of its own (default 1); every scene still "
                        "renders all candidates in turn, and the CPU-second columns do not depend on it")
    p.add_argument("--only-scene", type=int, help=argparse.SUPPRESS)
    p.add_argument("--json", help=argparse.SUPPRESS)
    p.add_argument("--save", metavar="DIR", help="write each candidate's region and the references as PNG")
    if argv is None and "--" in sys.argv:  # inside Blender: our arguments follow "--"
        argv = sys.argv[sys.argv.index("--") + 1:]
    args = p.parse_args(argv)
    if args.region is None:
        args.region = 0.25 if args.tiles == 1 else 0.1
    try:
        check_tiles(args.region, args.tiles)
    except ValueError as exc:
        p.error(f"--tiles {args.tiles} --region {args.region:g}: {exc}")

    import bpy

    from benchmarks.render_cost import load_config
    from pipeline.blender.device import denoiser_available

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    cfg = load_config(args.preset, args.set, None)
    base = cfg.render
    R = base.__class__

    def make(values):
        try:
            return cfg.replace(render={**base.__dict__, **values}).render
        except Exception as exc:
            raise SystemExit(f"error: {exc}")

    today_name, today_values = "today (64 samples, OIDN)", dict(TODAY)
    if args.today_set:
        today_values.update(parse_candidate(f"today:{args.today_set}")[1])
        today_name = f"today (64 samples, {args.today_set})"
    candidates = [(today_name, make(today_values)), ("preset", base)]
    if not args.no_fallback and base.denoise:
        candidates.append(("preset, no OIDN (fallback)", make({"denoise": False, "samples": base.fallback_samples,
                                                                "adaptive_threshold":
                                                                    base.fallback_adaptive_threshold})))
    if args.levers:
        candidates += [(name, make({**TODAY, **v})) for name, v in LEVERS]
    for text in args.candidate:
        name, values = parse_candidate(text)
        candidates.append((name, make({**TODAY, **values})))
    assert all(isinstance(rc, R) for _, rc in candidates)
    if args.physics:
        variants = [("preset", {})] + [parse_candidate(t) for t in args.physics]
        physics_table(cfg, args.scenes, variants)
        return 0
    oidn = denoiser_available()
    c = cfg.camera
    print(f"Blender {bpy.app.version_string}, Python {platform.python_version()}, {os.cpu_count()} CPU cores "
          f"({platform.processor() or platform.machine()}); OpenImageDenoise {'yes' if oidn else 'NO'}", flush=True)
    print(f"{args.scenes} scenes of {args.preset}, {c.width_px}x{c.height_px}; reference: {args.reference_samples} "
          f"samples, adaptive threshold {args.reference_threshold:g}, on "
          + (f"the centred {args.region:g} x {args.region:g} region" if args.tiles == 1 else
             f"{args.tiles} x {args.tiles} regions of {args.region:g} x {args.region:g} the frame on a grid over it")
          + f", PSNR/SSIM without a {args.margin} px margin", flush=True)
    if args.jobs > 1 and args.only_scene is None:
        out = _parallel(argv if argv is not None else sys.argv[1:], args)
    else:
        out = run(cfg, candidates, args.scenes, args.region, args.margin, args.reference_samples,
                  args.reference_threshold, args.save, args.only_scene, args.tiles)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh)
        return 0
    rows = out["rows"]
    med = {name: {k: statistics.median(r[k] for r in rows[name]) for k in rows[name][0]} for name in rows}
    today = med[candidates[0][0]]
    change = paired_psnr_change(rows, candidates[0][0])
    print()
    print("| setting | render s (wall) | render CPU s | s/image (wall) | s/image, idle machine (from CPU s) | "
          "images/hour, idle | vs today | PSNR dB | PSNR vs today, dB: median (worst scene) | SSIM |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, rc in candidates:
        m = med[name]
        print(f"| {name} | {m['wall']:.2f} | {m['cpu']:.1f} | {m['image']:.2f} | {m['idle']:.2f} | "
              f"{3600 / m['idle']:.0f} | {today['idle'] / m['idle']:.2f}x (wall {today['image'] / m['image']:.2f}x) | "
              f"{m['psnr']:.2f} | {change[name][0]:+.2f} ({change[name][1]:+.2f}) | {m['ssim']:.4f} |")
    print(f"(medians of {args.scenes} scenes; s/image = render + physics and masks, median "
          f"{statistics.median(out['overhead']):.2f} s with the preset's physics, today's physics for today's "
          f"row; the machine may be shared: compare rows, and CPU s)")
    print("settings:")
    for name, rc in candidates:
        diff = {k: v for k, v in rc.__dict__.items() if TODAY.get(k, base.__dict__[k]) != v or k in ("samples",)}
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in diff.items()))
    pre = med["preset"]
    speed = today["idle"] / pre["idle"]
    gain, worst = change["preset"]
    ok = speed >= TARGET_SPEEDUP and gain >= -TARGET_PSNR_DROP
    print(f"  {'met' if ok else 'MISSED'}: the preset renders {speed:.2f}x the images per hour of today's "
          f"settings on an idle machine, from CPU seconds ({today['image'] / pre['image']:.2f}x by wall time "
          f"here; target >= {TARGET_SPEEDUP:g}x), at a median PSNR change of {gain:+.2f} dB per scene "
          f"(worst scene {worst:+.2f} dB; target >= -{TARGET_PSNR_DROP:g} dB)")
    fb = "preset, no OIDN (fallback)"
    if fb in med:
        good = change[fb][0] >= -TARGET_PSNR_DROP
        print(f"  {'met' if good else 'MISSED'}: without OpenImageDenoise the fallback reaches {med[fb]['psnr']:.2f} "
              f"dB, {change[fb][0]:+.2f} dB per scene against today's row ({today['psnr']:.2f} dB), at "
              f"{med[fb]['idle'] / today['idle']:.2f}x today's time per image")
        ok &= good
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
