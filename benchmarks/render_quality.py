"""Seconds per image next to image quality, for Cycles settings side by side in one run.

Each scene of the preset is built and dropped once, then rendered by every candidate
setting (full frame, exactly as the pipeline renders it) and by a converged reference.
The reference is one render of the whole scene, world and lamps together, with a fixed
number of samples per pixel, no adaptive stopping, no denoiser, no clamp and no glossy
filter (``reference_config``), under Cycles seeds of its own. It is affordable because it
renders only small regions of the frame, 3 x 3 of them on a regular grid (``--tiles``), so
that the ground around the bin, its walls and the objects weigh as much as they do in the
image (``render.use_border``; Cycles' samples depend on the pixel, not on the border, so a
region's pixels are the ones a full-frame render would give; tests/test_render_quality.py
checks it).

Two checks say whether the reference can be trusted, on every scene:

- **Light adds up.** The scene lit by the world alone plus the scene lit by the lamps alone
  must hold the light of the scene lit by both, within 1 % (mean linear light). Where it
  does not, Cycles' estimators disagree and no render with both lights is the truth: the
  benchmark stops with exit code 1, naming the scene.
- **Converged.** The reference's samples come in two halves under two seeds; the PSNR of one
  half against the other measures the noise left in their mean (its own PSNR is 6.02 dB
  above their agreement). That noise lowers the best candidate's PSNR by
  ``reference_bias_db``; where it is more than ``REFERENCE_BIAS_DB`` on a scene, the scene's
  reference gets twice the samples under new seeds (``refine_reference``) and every
  candidate is scored again, up to ``--reference-max-samples``. The summary prints each
  scene's samples and bias; a bias still above the limit is a miss.

PSNR and SSIM are taken on the display-referred RGB, the stored 8-bit image of a candidate
against the reference put through the same colour management without the 8-bit step, over
the regions' pixels together. Candidates run one after another on the same scene, in an
order rotated from scene to scene, so a shared machine's load falls on all of them alike;
the table gives medians over the scenes, wall seconds and the process's CPU seconds (all
render threads). The images/hour column adds the scene's physics and mask time (the same
for every render setting) to the render time.

    python benchmarks/render_quality.py                        # 3 default-preset scenes, 640x480
    python benchmarks/render_quality.py --scenes 1 --set camera.width_px=160 --set camera.height_px=120
    python benchmarks/render_quality.py --candidate "s32:samples=32,adaptive_threshold=0.05"   # from the previous
    real-blender -b --python benchmarks/render_quality.py -- --scenes 1   # inside a Blender program

Target (issues 13 and 24): the preset's settings give at least 2x the images per hour of the
previous default (64 samples + OpenImageDenoise, light tree on, clamp 10, tabulated Sobol)
on an idle machine, at a median PSNR change per scene of at least -0.5 dB and no scene
worse than -1.5 dB (each scene's PSNR against the previous default's on the same scene).
Exit code 1 when it is missed, or when a check of the reference fails.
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

TARGET_SPEEDUP, TARGET_PSNR_DROP, TARGET_WORST_DROP = 2.0, 0.5, 1.5
# World + lamps together against apart, mean linear light: 1 within this.
LIGHT_SUM_TOLERANCE = 0.01
# The most the reference's own noise may lower the best candidate's PSNR, dB.
REFERENCE_BIAS_DB = 0.5

# The reference's Cycles seed. Candidates render with the pipeline's seed 0; with the same seed
# a candidate's samples would be the reference's first ones, and the more samples a candidate
# takes, the more its PSNR would read high.
REFERENCE_SEED = 7

# The previous default (before issue 13 changed it; Cycles' own defaults for the rest).
PREVIOUS = {"samples": 64, "adaptive_threshold": 0.02, "adaptive_min_samples": 0, "denoise": True,
         "denoise_passes": "albedo_normal", "denoise_prefilter": "accurate", "denoise_quality": "high",
         "max_bounces": 8, "light_tree": True, "clamp_indirect": 10.0, "caustics": True,
         "filter_glossy": 1.0, "path_guiding": False, "world_map_px": 512, "sampling_pattern": "tabulated_sobol"}

# The previous physics, where the preset changed it (the drop is timed with both).
PREVIOUS_PHYSICS = {"substeps": 10}

# One lever at a time, each from PREVIOUS.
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
    """Peak signal-to-noise ratio of two images on the 0-255 scale (uint8 or float), dB (inf when equal)."""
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
    K2 0.03, L 255) of two images on the 0-255 scale, averaged over the colour channels."""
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


def paired_psnr_change(rows: dict, base_name: str) -> dict:
    """Per setting: (median, worst) over the scenes of its PSNR minus the ``base_name`` row's PSNR
    on the same scene, dB. Scenes differ by several dB, so the difference of two rows' medians
    can hide a loss on every scene but one: the target is judged on these paired differences."""
    base = [r["psnr"] for r in rows[base_name]]
    out = {}
    for name, r in rows.items():
        if len(r) != len(base):
            raise ValueError(f"{name!r} has {len(r)} scenes, {base_name!r} {len(base)}")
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
            rgb = linear_rgb(ch)
        else:
            rgb, _, _ = render_photoreal(built, render_cfg, seed=seed)
    finally:
        (r.use_border, r.use_crop_to_border, r.border_min_x, r.border_max_x, r.border_min_y,
         r.border_max_y) = saved
    x0, y0, x1, y1 = box
    if rgb.shape[:2] != (y1 - y0 + 1, x1 - x0 + 1):
        raise RuntimeError(f"reference region came back {rgb.shape[1]}x{rgb.shape[0]} px, expected {box}")
    return rgb


def linear_rgb(channels: dict) -> np.ndarray:
    """(H, W, 3) float32 scene-linear RGB of a render's Combined pass."""
    return np.stack([channels[f"Combined.{c}"] for c in "RGB"], axis=-1).astype(np.float32)


def _through_colour_management(scene, linear: np.ndarray, depth: str) -> np.ndarray:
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
            save_png(scene, path, image=img, bits=int(depth))
            if depth == "16":
                return read_png16(path)[..., :3] * (255.0 / 65535.0)
            with Image.open(path) as im:
                return np.array(im.convert("RGB"))
    finally:
        bpy.data.images.remove(img)


def read_png16(path: str) -> np.ndarray:
    """(H, W, C) float64 samples of a 16-bit, non-interlaced RGB or RGBA PNG (Pillow reads such
    a file as 8-bit)."""
    import struct
    import zlib

    with open(path, "rb") as fh:
        data = fh.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, header = 8, [], None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    w, h, depth, colour, _, _, interlace = header
    channels = {2: 3, 6: 4}.get(colour)
    if depth != 16 or channels is None or interlace:
        raise ValueError(f"{path}: {depth}-bit colour type {colour} interlace {interlace}, not 16-bit RGB(A)")
    bpp, stride = 2 * channels, 2 * channels * w
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(h, stride + 1)
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if kind == 0:
            row = line
        elif kind == 2:
            row = (line + prev) & 255
        else:  # Sub, Average and Paeth depend on the reconstructed byte to the left
            row = line.copy()
            for x in range(stride):
                left = row[x - bpp] if x >= bpp else 0
                up, corner = prev[x], prev[x - bpp] if x >= bpp else 0
                if kind == 1:
                    pred = left
                elif kind == 3:
                    pred = (left + up) >> 1
                else:
                    p = left + up - corner
                    pa, pb, pc = abs(p - left), abs(p - up), abs(p - corner)
                    pred = left if pa <= pb and pa <= pc else up if pb <= pc else corner
                row[x] = (line[x] + pred) & 255
        out[y] = prev = row
    return (out[:, 0::2] * 256 + out[:, 1::2]).reshape(h, w, channels).astype(np.float64)


def display_rgb(scene, linear: np.ndarray) -> np.ndarray:
    """Scene-linear float RGB (H, W, 3) through ``scene``'s view transform, look, exposure and
    dither to the 8-bit RGB a render's PNG holds (Blender's own colour management)."""
    return _through_colour_management(scene, linear, "8")


def display_float(scene, linear: np.ndarray) -> np.ndarray:
    """The same colour management without the 8-bit step: (H, W, 3) float64 on the 0-255 scale
    (through a 16-bit PNG, no dither), what a converged reference is compared in."""
    return _through_colour_management(scene, linear, "16")


def reference_config(render_cfg, samples: int):
    """The reference's settings: ``samples`` per pixel, every pixel all of them (no adaptive
    stopping), no denoiser, no clamp, no glossy filter, caustics on, the preset's bounces, and
    a 4096 world importance map (or the preset's, if larger); tabulated Sobol, which with a
    seed of its own is independent of the candidates' samples."""
    return render_cfg.__class__(**{**render_cfg.__dict__, "samples": samples, "adaptive_threshold": 0.0,
                                   "adaptive_min_samples": 0, "denoise": False, "clamp_indirect": 0.0,
                                   "caustics": True, "filter_glossy": 0.0, "path_guiding": False,
                                   "world_map_px": max(render_cfg.world_map_px, 4096),
                                   "sampling_pattern": "tabulated_sobol"})


class LightSumError(RuntimeError):
    """World and lamps rendered together do not add up to the two rendered apart."""


def lit_apart(built, render_cfg, boxes, seed: int) -> tuple:
    """(world-lit, lamp-lit) linear crops of ``boxes``: the scene lit by the HDRI world alone,
    then by the lamps alone; the lamps and the world are back afterwards."""
    scene = built.scene
    lamps = [ob for ob in built.collection.all_objects if ob.type == "LIGHT" and not ob.hide_render]
    world = scene.world
    try:
        for ob in lamps:
            ob.hide_render = True
        world_lit = [render_region(built, render_cfg, box, seed, linear=True) for box in boxes]
        for ob in lamps:
            ob.hide_render = False
        scene.world = None
        lamp_lit = [render_region(built, render_cfg, box, seed, linear=True) for box in boxes]
    finally:
        scene.world = world
        for ob in lamps:
            ob.hide_render = False
    return world_lit, lamp_lit


def check_light_sum(scene_id, ratio: float) -> None:
    """LightSumError unless ``ratio`` (``light_sum_ratio``) is 1 within ``LIGHT_SUM_TOLERANCE``."""
    if not abs(ratio - 1.0) <= LIGHT_SUM_TOLERANCE:
        raise LightSumError(
            f"scene {scene_id}: the world and the lamps rendered together give {ratio:.4f} of the light the two "
            f"give rendered apart (mean linear light; allowed 1 +- {LIGHT_SUM_TOLERANCE:g}): Cycles' estimators "
            f"disagree on this scene, so no reference rendered with both lights can be trusted")


def light_sum_ratio(together: list, world_lit: list, lamp_lit: list) -> float:
    """Mean linear light of the scene lit by everything over the mean of world-lit + lamp-lit:
    1 where light adds up, as it must."""
    both = float(np.mean([t.mean() for t in together]))
    apart = float(np.mean([w.mean() + l.mean() for w, l in zip(world_lit, lamp_lit)]))
    return both / apart


def halves_agreement(scene, halves: list) -> float:
    """PSNR of one half's crops against the other's, display-referred (``display_float``)."""
    shown = [np.concatenate([display_float(scene, c).reshape(-1, 3) for c in half]) for half in halves]
    return psnr(shown[0], shown[1])


def reference_regions(built, render_cfg, boxes, samples: int, light_samples: int,
                      seeds=(REFERENCE_SEED, REFERENCE_SEED + 1)) -> dict:
    """The converged reference of ``boxes`` and the two checks it is trusted on.

    The reference is the whole scene (world and lamps together) at ``samples`` per pixel
    (``reference_config``), rendered as two halves of ``samples`` / 2 under two seeds and
    averaged: the same estimate as one render of ``samples``, and the halves' disagreement
    measures what noise is left (the mean of two halves holds a quarter of their difference's
    mean squared error: its PSNR is their agreement + 6.02 dB). The light sum renders the scene
    lit by the world alone and by the lamps alone at ``light_samples`` each and compares mean
    linear light with the reference's.

    Returns:
        {"linear": [crops], "display": [(h, w, 3) float 0-255 crops], "agreement_db": PSNR of
        one half against the other (display-referred), "own_db": agreement + 6.02,
        "light_sum": the ratio ``light_sum_ratio`` gives}.
    """
    scene = built.scene
    halves = [[render_region(built, reference_config(render_cfg, samples // 2), box, seed, linear=True)
               for box in boxes] for seed in seeds]
    linear = [0.5 * (a + b) for a, b in zip(*halves)]
    agreement = halves_agreement(scene, halves)
    world_lit, lamp_lit = lit_apart(built, reference_config(render_cfg, light_samples), boxes, seeds[0] + 2)
    return {"linear": linear, "display": [display_float(scene, c) for c in linear], "agreement_db": agreement,
            "own_db": agreement + 10 * np.log10(4.0), "light_sum": light_sum_ratio(linear, world_lit, lamp_lit),
            "halves": halves, "samples": samples}


def reference_bias_db(best_psnr: float, own_db: float) -> float:
    """How much a reference whose own noise is ``own_db`` (PSNR against the truth) lowers the
    PSNR of a candidate measured at ``best_psnr`` against it, dB: its mean squared error adds to
    the candidate's, 10 log10(1 + MSE_ref / MSE_candidate) (inf when the reference's noise is as
    large as the whole measured error)."""
    mse_best, mse_ref = 10 ** (-best_psnr / 10), 10 ** (-own_db / 10)
    return 10 * np.log10(mse_best / (mse_best - mse_ref)) if mse_best > mse_ref else float("inf")


def refine_reference(built, render_cfg, boxes, ref: dict) -> dict:
    """``ref`` (``reference_regions``) with twice the samples: another pair of halves as large
    as all before together, under two seeds of their own, averaged into the first (each half is
    then the mean of its seed's renders, weighted by samples); the halves' agreement is
    measured again, the light sum kept."""
    rounds = ref.get("rounds", 0) + 1
    seeds = (REFERENCE_SEED + 10 * rounds, REFERENCE_SEED + 10 * rounds + 1)
    new = [[render_region(built, reference_config(render_cfg, ref["samples"] // 2), box, seed, linear=True)
            for box in boxes] for seed in seeds]
    halves = [[0.5 * (a + b) for a, b in zip(old, add)] for old, add in zip(ref["halves"], new)]
    linear = [0.5 * (a + b) for a, b in zip(*halves)]
    scene = built.scene
    agreement = halves_agreement(scene, halves)
    return {**ref, "linear": linear, "display": [display_float(scene, c) for c in linear], "halves": halves,
            "agreement_db": agreement, "own_db": agreement + 10 * np.log10(4.0), "samples": 2 * ref["samples"],
            "rounds": rounds}


def timed_render(built, render_cfg):
    """One candidate, full frame, exactly as ``render_photoreal`` renders it (``configure_photoreal``
    and one render read back: the stored 8-bit RGB, and the same render's linear RGB).
    Returns (rgb uint8, linear float32, wall s, CPU s)."""
    from pipeline.blender.cycles import configure_photoreal
    from pipeline.blender.render_result import render_to_arrays

    w, c = time.perf_counter(), time.process_time()
    configure_photoreal(built.scene, render_cfg, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        ch, rgb = render_to_arrays(built.scene, tmp, "candidate", png=True)
    return rgb, linear_rgb(ch), time.perf_counter() - w, time.process_time() - c


def run(cfg, candidates: list, scenes: int, fraction: float, margin: int, ref_samples: int,
        light_samples: int, save_dir: str | None, only: int | None = None, tiles: int = 1,
        keep: str | None = None, ref_max_samples: int | None = None) -> dict:
    """Per scene: build and drop, the reference and its checks, every candidate, then more
    reference samples (``refine_reference``, up to ``ref_max_samples``) while the reference's own
    noise lowers the scene's best candidate by more than ``REFERENCE_BIAS_DB``. Raises
    LightSumError at the first scene whose light does not add up within ``LIGHT_SUM_TOLERANCE``."""
    ref_max_samples = ref_samples if ref_max_samples is None else ref_max_samples
    import bpy

    from pipeline.blender.passes import render_amodal
    from pipeline.blender.physics import simulate_drop
    from pipeline.blender.scene import build_scene
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries

    libraries = load_libraries(cfg)
    jobs = plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0}))
    results = {name: [] for name, _ in candidates}
    overhead, references = [], []
    for n, job in enumerate(jobs):
        if only is not None and n != only:
            continue
        spec = sample_scene(cfg, libraries[job.split], job.image_id, job.split, job.seed)
        old_physics = cfg.replace(physics=PREVIOUS_PHYSICS).physics
        t, ct = time.perf_counter(), time.process_time()
        if old_physics != cfg.physics:  # time the previous drop too, for the previous row's s/image
            built = build_scene(spec, bpy.context.scene, sharp_edge_deg=cfg.render.sharp_edge_deg)
            simulate_drop(built, spec, old_physics)
            t_old, c_old = time.perf_counter() - t, time.process_time() - ct
            t, ct = time.perf_counter(), time.process_time()
        built = build_scene(spec, bpy.context.scene, world_map_px=cfg.render.world_map_px,
                            sharp_edge_deg=cfg.render.sharp_edge_deg)
        settle = simulate_drop(built, spec, cfg.physics)
        physics, c_physics = time.perf_counter() - t, time.process_time() - ct
        if old_physics == cfg.physics:
            t_old, c_old = physics, c_physics
        t, ct = time.perf_counter(), time.process_time()
        render_amodal(built, cfg.render)
        masks, c_masks = time.perf_counter() - t, time.process_time() - ct
        overhead.append(physics + masks)
        previous_overhead = t_old + masks
        # What an image costs on an idle machine of this many cores, from CPU seconds: the
        # render's threads use every core, the physics and the rest run on one.
        cores = os.cpu_count() or 1
        idle_over, idle_previous = c_physics + c_masks, c_old + c_masks
        W, H = cfg.camera.width_px, cfg.camera.height_px
        boxes = region_boxes(W, H, fraction, tiles)
        x0, y0, x1, y1 = boxes[0]
        t, ct = time.perf_counter(), time.process_time()
        ref = reference_regions(built, cfg.render, boxes, ref_samples, light_samples)
        print(f"  scene {job.image_id}: reference ({ref_samples} samples, 2 seeds x {ref_samples // 2}, "
              f"{len(boxes)} x {x1 - x0 + 1}x{y1 - y0 + 1} px) {time.perf_counter() - t:.1f} s "
              f"({time.process_time() - ct:.1f} CPU s): halves agree at {ref['agreement_db']:.2f} dB (its own noise "
              f"{ref['own_db']:.2f} dB); world + lamps together / apart = {ref['light_sum']:.4f}", flush=True)
        check_light_sum(job.image_id, ref["light_sum"])
        kept = {"boxes": np.array(boxes)}
        shots = {}  # each candidate's full-frame 8-bit image, scored again if the reference grows
        order = candidates[n % len(candidates):] + candidates[:n % len(candidates)]
        for name, rc in order:
            rgb, linear, wall, cpu = timed_render(built, rc)
            shots[name] = rgb
            quality = tiles_psnr_ssim(rgb, ref["display"], boxes, margin)
            first = name == candidates[0][0]
            row = {"wall": wall, "cpu": cpu, "psnr": quality[0], "ssim": quality[1],
                   "image": wall + (previous_overhead if first else overhead[-1]),
                   "idle": cpu / cores + (idle_previous if first else idle_over)}
            results[name].append(row)
            print(f"  scene {job.image_id}: {name}: {wall:.2f} s ({cpu:.1f} CPU s), PSNR {row['psnr']:.2f} dB, "
                  f"SSIM {row['ssim']:.4f}", flush=True)
            crops = [rgb[b[1]:b[3] + 1, b[0]:b[2] + 1] for b in boxes]
            kept[name] = np.stack([linear[b[1]:b[3] + 1, b[0]:b[2] + 1] for b in boxes])
            if save_dir:
                from PIL import Image

                os.makedirs(save_dir, exist_ok=True)
                Image.fromarray(_mosaic(crops, tiles)).save(
                    os.path.join(save_dir, f"{job.image_id}_{name.replace(' ', '_')}.png"))
        # The reference must be converged against the best candidate of this scene: double its
        # samples until its own noise lowers that candidate's PSNR by at most REFERENCE_BIAS_DB.
        while True:
            best = max(results[name][-1]["psnr"] for name, _ in candidates)
            bias = reference_bias_db(best, ref["own_db"])
            if bias <= REFERENCE_BIAS_DB or 2 * ref["samples"] > ref_max_samples:
                break
            t, ct = time.perf_counter(), time.process_time()
            ref = refine_reference(built, cfg.render, boxes, ref)
            for name, _ in candidates:
                results[name][-1]["psnr"], results[name][-1]["ssim"] = tiles_psnr_ssim(
                    shots[name], ref["display"], boxes, margin)
            print(f"  scene {job.image_id}: its noise lowered the best candidate ({best:.2f} dB) by {bias:.2f} dB: "
                  f"reference now {ref['samples']} samples ({time.perf_counter() - t:.1f} s, "
                  f"{time.process_time() - ct:.1f} CPU s more), halves agree at {ref['agreement_db']:.2f} dB; "
                  + ", ".join(f"{name} {results[name][-1]['psnr']:.2f} dB" for name, _ in candidates), flush=True)
        references.append({"scene": job.image_id, "agreement_db": ref["agreement_db"], "own_db": ref["own_db"],
                           "light_sum": ref["light_sum"], "samples": ref["samples"]})
        kept["reference"] = np.stack(ref["linear"])
        if save_dir:
            from PIL import Image

            shown = [np.clip(np.rint(c), 0, 255).astype(np.uint8) for c in ref["display"]]
            Image.fromarray(_mosaic(shown, tiles)).save(os.path.join(save_dir, f"{job.image_id}_reference.png"))
        if keep:
            os.makedirs(keep, exist_ok=True)
            np.savez_compressed(os.path.join(keep, f"scene_{job.image_id}.npz"), **kept)
        print(f"  scene {job.image_id}: {len(built.objects)} objects, physics {physics:.2f} s "
              f"({settle.frames} frames; the previous physics {t_old:.2f} s), masks {masks:.2f} s", flush=True)
    return {"rows": results, "overhead": overhead, "references": references}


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
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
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
                    raise SystemExit(f"error: scene {i + 1}'s process failed (exit {proc.returncode}; its error "
                                     f"is above)")
                with open(path) as fh:
                    parts[i] = json.load(fh)
    rows = {}
    for i in sorted(parts):
        for name, r in parts[i]["rows"].items():
            rows.setdefault(name, []).extend(r)
    return {"rows": rows, "overhead": [o for i in sorted(parts) for o in parts[i]["overhead"]],
            "references": [r for i in sorted(parts) for r in parts[i]["references"]]}


def rescore(out: dict, keep: str, scene, margin: int = 0) -> dict:
    """``out`` (a --results file's content) with each candidate's PSNR and SSIM measured again
    from the linear regions ``--keep`` saved, through ``scene``'s colour management: the same
    renders, seen as another colour management stores them. The reference checks keep the
    figures of the run."""
    rows = {name: [dict(r) for r in out["rows"][name]] for name in out["rows"]}
    for i, ref in enumerate(out["references"]):
        kept = np.load(os.path.join(keep, f"scene_{ref['scene']}.npz"))
        boxes = [tuple(int(v) for v in b) for b in kept["boxes"]]
        shown_ref = [display_float(scene, c) for c in kept["reference"]]
        for name in rows:
            crops = [display_rgb(scene, c) for c in kept[name]]
            frame = np.zeros((max(b[3] for b in boxes) + 1, max(b[2] for b in boxes) + 1, 3), np.uint8)
            for (x0, y0, x1, y1), c in zip(boxes, crops):
                frame[y0:y1 + 1, x0:x1 + 1] = c
            rows[name][i]["psnr"], rows[name][i]["ssim"] = tiles_psnr_ssim(frame, shown_ref, boxes, margin)
    return {**out, "rows": rows}


def summary(rows: dict, candidates: list, references: list, overhead: list, scenes: int) -> bool:
    """Print the table, the reference checks and the verdict; True when everything is met."""
    med = {name: {k: statistics.median(r[k] for r in rows[name]) for k in rows[name][0]} for name in rows}
    prev_name = candidates[0][0]
    prev = med[prev_name]
    change = paired_psnr_change(rows, prev_name)
    print()
    print("| setting | render s (wall) | render CPU s | s/image (wall) | s/image, idle machine (from CPU s) | "
          "images/hour, idle | vs previous | PSNR dB | PSNR vs previous, dB: median (worst scene) | SSIM |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, _ in candidates:
        m = med[name]
        print(f"| {name} | {m['wall']:.2f} | {m['cpu']:.1f} | {m['image']:.2f} | {m['idle']:.2f} | "
              f"{3600 / m['idle']:.0f} | {prev['idle'] / m['idle']:.2f}x (wall {prev['image'] / m['image']:.2f}x) | "
              f"{m['psnr']:.2f} | {change[name][0]:+.2f} ({change[name][1]:+.2f}) | {m['ssim']:.4f} |")
    print(f"(medians of {scenes} scenes; s/image = render + physics and masks, median "
          f"{statistics.median(overhead):.2f} s with the preset's physics, the previous physics for the previous "
          f"row; the machine may be shared: compare rows, and CPU s)")
    print("per scene, PSNR dB (change against the previous default):")
    for name, _ in candidates:
        base = [r["psnr"] for r in rows[prev_name]]
        print(f"  {name}: " + ", ".join(f"{r['psnr']:.2f} ({r['psnr'] - b:+.2f})" for r, b in zip(rows[name], base)))
    # The reference's noise adds its mean squared error to every candidate's; the best
    # candidate's PSNR is lowered most: by 10 log10(1 + MSE_ref / MSE_candidate).
    bias = []
    for i, ref in enumerate(references):
        bias.append(reference_bias_db(max(rows[name][i]["psnr"] for name, _ in candidates), ref["own_db"]))
    print("reference per scene: " + ", ".join(
        f"scene {r['scene']}: {r.get('samples', '?')} samples, halves agree {r['agreement_db']:.2f} dB, own noise {r['own_db']:.2f} dB, light sum "
        f"{r['light_sum']:.4f}, lowers the best candidate by {b:.2f} dB" for r, b in zip(references, bias)))
    converged = max(bias) <= REFERENCE_BIAS_DB
    print(f"  {'met' if converged else 'MISSED'}: the reference's own noise lowers the best candidate's PSNR by "
          f"at most {max(bias):.2f} dB on any scene (allowed {REFERENCE_BIAS_DB:g} dB); world + lamps together / "
          f"apart {min(r['light_sum'] for r in references):.4f}-{max(r['light_sum'] for r in references):.4f} "
          f"(allowed 1 +- {LIGHT_SUM_TOLERANCE:g})")
    pre = med["preset"]
    speed = prev["idle"] / pre["idle"]
    gain, worst = change["preset"]
    ok = speed >= TARGET_SPEEDUP and gain >= -TARGET_PSNR_DROP and worst >= -TARGET_WORST_DROP
    print(f"  {'met' if ok else 'MISSED'}: the preset renders {speed:.2f}x the images per hour of the previous "
          f"default on an idle machine, from CPU seconds ({prev['image'] / pre['image']:.2f}x by wall time here; "
          f"target >= {TARGET_SPEEDUP:g}x), at a median PSNR change of {gain:+.2f} dB per scene (target >= "
          f"-{TARGET_PSNR_DROP:g} dB) and {worst:+.2f} dB on its worst scene (target >= -{TARGET_WORST_DROP:g} dB)")
    fb = "preset, no OIDN (fallback)"
    if fb in med:
        good = change[fb][0] >= -TARGET_PSNR_DROP
        print(f"  {'met' if good else 'MISSED'}: without OpenImageDenoise the fallback reaches {med[fb]['psnr']:.2f} "
              f"dB, {change[fb][0]:+.2f} dB per scene against the previous default ({prev['psnr']:.2f} dB), at "
              f"{med[fb]['idle'] / prev['idle']:.2f}x its time per image")
        ok &= good
    return bool(ok and converged)


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p, set_help="override a preset value for every candidate (e.g. camera.width_px=320)")
    p.add_argument("--scenes", type=int, default=3, help="scenes to render (default 3)")
    p.add_argument("--candidate", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="another setting to measure: [render] fields changed from the previous default")
    p.add_argument("--previous-set", default="", metavar="KEY=VALUE,...",
                   help="change the previous default's row, e.g. denoise=false for what a build without "
                        "OpenImageDenoise rendered before")
    p.add_argument("--levers", action="store_true", help="also each lever alone, changed from the previous default")
    p.add_argument("--no-fallback", action="store_true",
                   help="leave out the preset's no-OpenImageDenoise fallback (undenoised) candidate")
    p.add_argument("--tiles", type=int, default=3,
                   help="the reference renders TILES x TILES regions on a regular grid over the frame "
                        "(default 3); 1: one centred region")
    p.add_argument("--region", type=float, default=None,
                   help="side of each reference region as a fraction of the frame's (default 0.06 with "
                        "tiles, 0.25 for one centred region)")
    p.add_argument("--margin", type=int, default=0, help="pixels left out at each region's edges (default 0)")
    p.add_argument("--reference-samples", type=int, default=4096,
                   help="samples per pixel of the reference, in two halves under two seeds (default 4096)")
    p.add_argument("--reference-max-samples", type=int, default=None,
                   help="double a scene's reference samples up to this many while its own noise lowers the "
                        "scene's best candidate by more than %g dB (default: 8 x --reference-samples)"
                        % REFERENCE_BIAS_DB)
    p.add_argument("--light-samples", type=int, default=None,
                   help="samples per pixel of each of the world-lit and lamp-lit renders of the light sum "
                        "(default a quarter of the reference's)")
    p.add_argument("--physics", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="only time the drop: the previous [physics] and this variant of it (repeatable)")
    p.add_argument("--jobs", type=int, default=1,
                   help="scenes rendered at once, each in a process of its own (default 1); every scene still "
                        "renders all candidates in turn, and the CPU-second columns do not depend on it")
    p.add_argument("--only-scene", type=int, help=argparse.SUPPRESS)
    p.add_argument("--json", help=argparse.SUPPRESS)
    p.add_argument("--save", metavar="DIR", help="write each candidate's regions and the reference's as PNG")
    p.add_argument("--keep", metavar="DIR", help="write each scene's linear regions (reference and candidates) "
                                                 "as DIR/scene_N.npz")
    p.add_argument("--results", metavar="FILE", help="also write the measured rows as JSON (before the summary)")
    p.add_argument("--summary-from", metavar="FILE", help="render nothing: print the summary of a --results file")
    p.add_argument("--rescore", metavar="DIR", help="with --summary-from: measure PSNR and SSIM again from the "
                                                   "linear regions --keep saved in DIR, through the preset's "
                                                   "colour management")
    if argv is None and "--" in sys.argv:  # inside Blender: our arguments follow "--"
        argv = sys.argv[sys.argv.index("--") + 1:]
    args = p.parse_args(argv)
    if args.region is None:
        args.region = 0.25 if args.tiles == 1 else 0.06
    if args.light_samples is None:
        args.light_samples = max(1, args.reference_samples // 4)
    if args.reference_max_samples is None:
        args.reference_max_samples = 8 * args.reference_samples
    if args.reference_max_samples < args.reference_samples:
        p.error("--reference-max-samples: at least --reference-samples")
    if args.reference_samples < 2:
        p.error("--reference-samples: at least 2 (two halves)")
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

    prev_name, prev_values = "previous default (64 samples, OIDN)", dict(PREVIOUS)
    if args.previous_set:
        prev_values.update(parse_candidate(f"previous:{args.previous_set}")[1])
        prev_name = f"previous default (64 samples, {args.previous_set})"
    candidates = [(prev_name, make(prev_values)), ("preset", base)]
    if not args.no_fallback and base.denoise:
        candidates.append(("preset, no OIDN (fallback)", make({"denoise": False, "samples": base.fallback_samples,
                                                                "adaptive_threshold":
                                                                    base.fallback_adaptive_threshold})))
    if args.levers:
        candidates += [(name, make({**PREVIOUS, **v})) for name, v in LEVERS]
    for text in args.candidate:
        name, values = parse_candidate(text)
        candidates.append((name, make({**PREVIOUS, **values})))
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
          f"samples, no adaptive stopping, denoiser, clamp or glossy filter, on "
          + (f"the centred {args.region:g} x {args.region:g} region" if args.tiles == 1 else
             f"{args.tiles} x {args.tiles} regions of {args.region:g} x {args.region:g} the frame on a grid over it")
          + f"; light sum at {args.light_samples} samples each", flush=True)
    if args.summary_from:
        with open(args.summary_from) as fh:
            out = json.load(fh)
        if args.rescore:
            from pipeline.blender.colour import configure_colour

            configure_colour(bpy.context.scene, cfg.render)
            out = rescore(out, args.rescore, bpy.context.scene, args.margin)
        return 0 if summary(out["rows"], [(n, None) for n in out["candidates"]], out["references"], out["overhead"],
                            len(out["references"])) else 1
    try:
        if args.jobs > 1 and args.only_scene is None:
            out = _parallel(argv if argv is not None else sys.argv[1:], args)
        else:
            out = run(cfg, candidates, args.scenes, args.region, args.margin, args.reference_samples,
                      args.light_samples, args.save, args.only_scene, args.tiles, args.keep,
                      args.reference_max_samples)
    except LightSumError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 1
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh)
        return 0
    if args.results:
        with open(args.results, "w") as fh:
            json.dump({**out, "candidates": [name for name, _ in candidates], "argv": sys.argv}, fh)
    ok = summary(out["rows"], candidates, out["references"], out["overhead"], args.scenes)
    print("settings:")
    for name, rc in candidates:
        diff = {k: v for k, v in rc.__dict__.items() if PREVIOUS.get(k, base.__dict__[k]) != v or k in ("samples",)}
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in diff.items()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
