"""Printed labels against today's plain bands, on the same settled scenes, in one run.

Each scene of the printed families is built and dropped once, with labels on
(``objects.labels = true``), then rendered three ways: the photoreal image with labels, the
same scene with every object's material swapped for the one ``objects.labels = false``
gives (today's looks: the labels take no draws, so the scene, its poses and lights are the
same), and a flat coverage pass in which each object emits 1 where its label covers the
surface and 0 elsewhere (``make_print_coverage_material``: the label material's own
coverage factor: the image's alpha inside the printed UV band, and a lid's or cap's disc),
rendered without denoising and read in linear light from the Combined pass.

Per family, over the instances with at least ``--min-visible`` visible pixels (the visible
mask is the labelled render's Object Index pass, eroded by one pixel so that silhouette
edges do not count):

- the mean gradient magnitude of the luma (central differences of the display-referred
  8-bit image / 255) over the pooled visible pixels, with labels and without, and their ratio;
- the share of instances that show print on at least 30 % of their visible pixels
  (a pixel shows print where the coverage pass is above 0.5).

    python benchmarks/labels.py                                    # 8 scenes, 640x480, default render
    python benchmarks/labels.py --scenes 1 --set camera.width_px=160 --set camera.height_px=120 \\
        --set render.samples=8 --min-visible 20

A second table splits each family's pooled visible pixels into those that show print and the
rest (bare metal, clear glass or PET, caps and lids left plain), with the ratio on each: a
family's ratio lies between the two, the nearer the first the more of it shows print.

Targets (issue 24): per family, the ratio is at least 2 and at least 80 % of the instances
show print on 30 % of their visible area. Exit code 1 when one is missed.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import numpy as np

TARGET_RATIO, TARGET_SHARE, TARGET_PRINTED = 2.0, 0.8, 0.3
PRINTED = ("can", "bottle", "box", "jar", "tube", "pouch", "carton", "tall_bottle", "canister", "slim_box")


def luma_gradient(rgb: np.ndarray) -> np.ndarray:
    """(H, W) gradient magnitude of the Rec. 709 luma of an 8-bit RGB image (0-1 units per px)."""
    y = (rgb[..., :3].astype(np.float64) / 255.0) @ np.array([0.2126, 0.7152, 0.0722])
    gy, gx = np.gradient(y)
    return np.hypot(gx, gy)


def erode(mask: np.ndarray) -> np.ndarray:
    """The mask less its pixels with a 4-neighbour outside it (the image border counts as outside)."""
    p = np.pad(mask, 1)
    return mask & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]


def instance_rows(ids: np.ndarray, families: dict, grad_on: np.ndarray, grad_off: np.ndarray,
                  coverage: np.ndarray, min_visible: int) -> list[dict]:
    """One row per instance with enough visible pixels: its family, pixel count and sums.

    Args:
        ids: (H, W) int Object Index of the labelled render, 0 = none.
        families: {pass index: family}.
        grad_on, grad_off: (H, W) luma gradients of the two renders.
        coverage: (H, W) bool, the coverage pass above 0.5.
    """
    rows = []
    for k, family in families.items():
        visible = ids == k
        if visible.sum() < min_visible:
            continue
        inner = erode(visible)
        n = int(inner.sum())
        if n == 0:
            continue
        printed = inner & coverage
        rows.append({"family": family, "px": n, "on": float(grad_on[inner].sum()),
                     "off": float(grad_off[inner].sum()), "printed": float(coverage[visible].mean()),
                     "printed_px": int(printed.sum()), "printed_on": float(grad_on[printed].sum()),
                     "printed_off": float(grad_off[printed].sum())})
    return rows


def family_table(rows: list[dict]) -> dict:
    """{family: (instances, mean gradient off, on, ratio, share of instances printed on >= 30 %)}."""
    out = {}
    for family in sorted({r["family"] for r in rows}):
        rs = [r for r in rows if r["family"] == family]
        px = sum(r["px"] for r in rs)
        off, on = sum(r["off"] for r in rs) / px, sum(r["on"] for r in rs) / px
        share = sum(r["printed"] >= TARGET_PRINTED for r in rs) / len(rs)
        out[family] = (len(rs), off, on, on / off if off > 0 else float("inf"), share)
    return out


def region_table(rows: list[dict]) -> dict:
    """{family: (share of the pooled visible pixels that show print, gradient ratio on those
    pixels, ratio on the rest)}: where a family's ratio comes from."""
    out = {}
    for family in sorted({r["family"] for r in rows}):
        rs = [r for r in rows if r["family"] == family]
        px, printed = sum(r["px"] for r in rs), sum(r["printed_px"] for r in rs)
        sums = {k: sum(r[k] for r in rs) for k in ("on", "off", "printed_on", "printed_off")}
        rest_on, rest_off = sums["on"] - sums["printed_on"], sums["off"] - sums["printed_off"]
        out[family] = (printed / px,
                       sums["printed_on"] / sums["printed_off"] if sums["printed_off"] > 0 else float("nan"),
                       rest_on / rest_off if printed < px and rest_off > 0 else float("nan"))
    return out


def _swap_materials(built, materials: dict) -> None:
    for k, ob in built.objects.items():
        ob.data.materials.clear()
        ob.data.materials.append(materials[k])


def _coverage_render(built, render_cfg):
    """(H, W) bool: where the flat coverage pass is above 0.5, read in linear light from the
    render's Combined pass (whatever the view transform does to the 8-bit image)."""
    import dataclasses
    import tempfile

    from pipeline.blender.cycles import configure_photoreal
    from pipeline.blender.render_result import render_to_arrays

    hidden = [(ob, ob.hide_render) for ob in built.statics]  # the lit bin would bleed into edge pixels
    for ob, _ in hidden:
        ob.hide_render = True
    try:
        configure_photoreal(built.scene, dataclasses.replace(render_cfg, samples=4, adaptive_threshold=0.0,
                                                             denoise=False))
        with tempfile.TemporaryDirectory() as tmp:
            channels, _ = render_to_arrays(built.scene, tmp, "coverage")
    finally:
        for ob, h in hidden:
            ob.hide_render = h
    return channels["Combined.R"] > 0.5


def measure_scene(cfg_on, cfg_off, libraries, job, scene, min_visible: int) -> tuple[list, dict]:
    """Render one scene three ways; returns (instance rows, timings and the two RGB images)."""
    from pipeline.blender.materials import make_material, make_print_coverage_material
    from pipeline.blender.passes import render_photoreal
    from pipeline.core.scene.sampling import sample_view
    from pipeline.generate import build_and_drop

    t0 = time.perf_counter()
    spec_on, built, _ = build_and_drop(cfg_on, libraries, job, scene)
    spec_off = sample_view(cfg_off, libraries[job.split], job)
    for a, b in zip(spec_on.objects, spec_off.objects):
        if a.position != b.position or a.quaternion != b.quaternion or a.mass_kg != b.mass_kg:
            raise RuntimeError("labels changed the scene's draws: the two looks would not show one scene")
    t1 = time.perf_counter()
    rgb_on, ids, _ = render_photoreal(built, cfg_on.render)
    t2 = time.perf_counter()
    labelled = {k: list(ob.data.materials) for k, ob in built.objects.items()}
    by_index = {o.pass_index: o for o in spec_off.objects}
    _swap_materials(built, {k: make_material(by_index[k].material, f"today_{k}") for k in built.objects})
    rgb_off, ids_off, _ = render_photoreal(built, cfg_on.render)
    t3 = time.perf_counter()
    on_index = {o.pass_index: o for o in spec_on.objects}
    _swap_materials(built, {k: make_print_coverage_material(on_index[k].material, f"coverage_{k}")
                            for k in built.objects})
    coverage = _coverage_render(built, cfg_on.render)
    for k, ob in built.objects.items():
        ob.data.materials.clear()
        for m in labelled[k]:
            ob.data.materials.append(m)
    families = {k: on_index[k].asset.family for k in built.objects}
    rows = instance_rows(ids, families, luma_gradient(rgb_on), luma_gradient(rgb_off), coverage, min_visible)
    info = {"physics": t1 - t0, "on": t2 - t1, "off": t3 - t2, "ids_agree": float((ids == ids_off).mean()),
            "rgb_on": rgb_on, "rgb_off": rgb_off, "coverage": coverage}
    return rows, info


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments, preset_config

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p, set_help="override a preset value (both looks)")
    p.add_argument("--scenes", type=int, default=8, help="scenes to drop (default 8)")
    p.add_argument("--families", default=",".join(PRINTED), help="comma-separated families to drop")
    p.add_argument("--min-visible", type=int, default=100,
                   help="instances with fewer visible pixels are left out (default 100)")
    p.add_argument("--pictures", metavar="DIR", help="write each scene's two renders and its coverage pass here")
    args = p.parse_args(argv)

    import bpy

    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries

    families = [f.strip() for f in args.families.split(",") if f.strip()]
    sets = args.set + [f"objects.families={families!r}".replace("'", '"'),
                       f"output.num_train={args.scenes}", "output.num_val=0"]
    cfg_on = preset_config(args.preset, sets + ["objects.labels=true"])
    cfg_off = cfg_on.replace(objects={"labels": False})
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    c, r = cfg_on.camera, cfg_on.render
    print(f"Blender {bpy.app.version_string}, Python {platform.python_version()}, {os.cpu_count()} CPU cores; "
          f"{args.scenes} scenes of {args.preset} with {', '.join(families)}, {c.width_px}x{c.height_px}, "
          f"{r.samples} samples, denoise {str(r.denoise).lower()}; instances with >= {args.min_visible} visible px",
          flush=True)
    libraries = load_libraries(cfg_on)
    rows = []
    for job in plan_images(cfg_on):
        scene_rows, info = measure_scene(cfg_on, cfg_off, libraries, job, bpy.context.scene, args.min_visible)
        rows += scene_rows
        print(f"  scene {job.image_id}: {len(scene_rows)} instances measured; physics {info['physics']:.1f} s, "
              f"labels {info['on']:.1f} s, today {info['off']:.1f} s; Object Index equal on "
              f"{100 * info['ids_agree']:.2f} % of pixels", flush=True)
        if args.pictures:
            from PIL import Image

            os.makedirs(args.pictures, exist_ok=True)
            cov = np.repeat(info["coverage"][..., None] * 255, 3, axis=2).astype(np.uint8)
            Image.fromarray(np.concatenate([info["rgb_off"], info["rgb_on"], cov], 1)).save(
                os.path.join(args.pictures, f"scene_{job.image_id:03d}.png"))
    table = family_table(rows)
    print()
    print("| family | instances | mean luma gradient, today | with labels | ratio | instances with print on >= 30 % "
          "of their visible pixels |")
    print("|---|---|---|---|---|---|")
    ok = True
    for family in families:
        if family not in table:
            print(f"| {family} | 0 | | | | |")
            ok = False
            continue
        n, off, on, ratio, share = table[family]
        print(f"| {family} | {n} | {off:.4f} | {on:.4f} | {ratio:.2f}x | {100 * share:.0f} % |")
        ok &= ratio >= TARGET_RATIO and share >= TARGET_SHARE
    print("\nWhere the ratio comes from (pooled visible pixels, eroded as above):\n")
    print("| family | visible pixels that show print | ratio on them | ratio on the rest |")
    print("|---|---|---|---|")
    regions = region_table(rows)
    for family in (f for f in families if f in regions):
        printed, on_print, on_rest = regions[family]
        print(f"| {family} | {100 * printed:.0f} % | {on_print:.2f}x | "
              f"{'-' if np.isnan(on_rest) else f'{on_rest:.2f}x'} |")
    worst_ratio = min(t[3] for t in table.values()) if table else 0.0
    worst_share = min(t[4] for t in table.values()) if table else 0.0
    print(f"\n  {'met' if worst_ratio >= TARGET_RATIO else 'MISSED'}: mean gradient at least doubles in every family "
          f"(lowest {worst_ratio:.2f}x)")
    print(f"  {'met' if worst_share >= TARGET_SHARE else 'MISSED'}: >= 80 % of each family's instances show print "
          f"on >= 30 % of their visible pixels (lowest {100 * worst_share:.0f} %)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
