"""What the annotation passes cost next to the photoreal render, and memory over many scenes.

Renders the same scenes three ways: the photoreal image (RGB, depth, Object Index: the
visible masks come from it at no extra cost), the amodal masks by the default method
(one cropped 1-sample render of transparent AOV writers), and the amodal masks by one
full-frame 1-sample render per object with every other object hidden, two ways: the
photoreal scene as it is (materials, world, lights: what render-each-object-alone
pipelines pay) and the pipeline's own per_object reference, which strips the scene down
to the annotation settings first. The 15x target is checked against the first; the
table prints both ratios. Then renders many
scenes in one process, as a long batch run does, and reports how resident memory and
Blender's data-block counts move after the first few scenes.

    python benchmarks/render_cost.py                         # default preset, 20 objects, 640x480
    python benchmarks/render_cost.py --scenes 1 --memory-scenes 10 --set render.samples=16

Targets (issues 5 and 13): annotation time at most 1 % of the photoreal render, the default
method at least 15x faster than the full-frame per-object passes, resident memory growth at
most 10 %. Wall and process CPU seconds are both printed (CPU seconds hold better on a
shared machine).

Several views per drop (issue 24): ``--views 1,4`` renders ``--views-images`` images of the
preset with ``camera.views_per_scene`` at each count, through ``generate.render_drop``
(scene building, physics, photoreal render, camera effects, masks, annotations; files are not
written), and prints images per hour for each and their ratio:

    python benchmarks/render_cost.py --scenes 0 --memory-scenes 0 --views 1,4
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

TARGET_SHARE, TARGET_SPEEDUP, TARGET_GROWTH = 0.01, 15.0, 0.10
DATA_BLOCKS = ("objects", "meshes", "materials", "images", "worlds", "lights", "cameras", "collections",
               "node_groups", "textures")


def rss_mib() -> float:
    """Current resident set size of this process, MiB."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status (Linux only)")


def load_config(preset: str, sets: list[str], objects: int | None):
    from pipeline.cli import preset_config

    extra = [f"objects.count=[{objects},{objects}]"] if objects else []
    return preset_config(preset, extra + sets)


def _iou(a, b) -> float:
    union = (a | b).sum()
    return 1.0 if union == 0 else float((a & b).sum() / union)


def naive_per_object(built, render_cfg):
    """Amodal masks the way render-each-object-alone pipelines get them: the photoreal scene
    (materials, world, lights, bounces) rendered full frame at 1 sample once per object,
    everything else hidden, the Object Index pass read back. Returns (K, H, W) bool."""
    import tempfile

    import numpy as np

    from pipeline.blender.cycles import ONE_SAMPLE, configure_sampling, photoreal_sampling
    from pipeline.blender.render_result import render_to_arrays

    scene = built.scene
    vl = scene.view_layers[0]
    keys = sorted(built.objects)
    hidden = {ob: ob.hide_render for ob in list(built.objects.values()) + built.statics}
    configure_sampling(scene, render_cfg, ONE_SAMPLE)
    vl.use_pass_object_index = True
    masks = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for k in keys:
                for ob in hidden:
                    ob.hide_render = ob is not built.objects[k]
                ch, _ = render_to_arrays(scene, tmp, f"naive_{k}")
                masks.append(np.rint(ch["Object Index.X"]).astype(np.int32) == k)
    finally:
        for ob, h in hidden.items():
            ob.hide_render = h
        configure_sampling(scene, render_cfg, photoreal_sampling(render_cfg))
    return np.stack(masks)


def cost_table(cfg, scenes: int) -> list[dict]:
    """Per scene: seconds of the photoreal render and of each annotation method."""
    import bpy

    from pipeline.blender.passes import render_amodal, render_photoreal
    from pipeline.core.annotation.masks import derive_masks
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import build_and_drop, load_libraries

    libraries = load_libraries(cfg)
    jobs = [j for j in plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0}))]
    rows = []
    for job in jobs:
        spec, built, _ = build_and_drop(cfg, libraries, job, bpy.context.scene)
        t, c = time.perf_counter(), time.process_time()
        _, ids, _ = render_photoreal(built, cfg.render)
        photoreal, cpu = time.perf_counter() - t, {"photoreal": time.process_time() - c}
        timed = {}
        for method in ("single_pass", "per_object"):
            t, c = time.perf_counter(), time.process_time()
            keys, amodal = render_amodal(built, cfg.render, method)
            derive_masks(ids, amodal, keys)
            timed[method] = (time.perf_counter() - t, amodal)
            cpu[method] = time.process_time() - c
        t, c = time.perf_counter(), time.process_time()
        naive = naive_per_object(built, cfg.render)
        derive_masks(ids, naive, keys)
        timed["naive"] = (time.perf_counter() - t, naive)
        cpu["naive"] = time.process_time() - c
        fast, ref = timed["single_pass"][1], timed["per_object"][1]
        rows.append({"scene": job.image_id, "objects": len(keys), "photoreal": photoreal,
                     "single_pass": timed["single_pass"][0], "per_object": timed["per_object"][0],
                     "naive": timed["naive"][0], **{f"{k}_cpu": v for k, v in cpu.items()},
                     "min_iou": min((_iou(a, b) for a, b in zip(fast, ref)), default=1.0)})
        r = rows[-1]
        print(f"  scene {r['scene']}: {r['objects']} objects, photoreal {r['photoreal']:.2f} s, "
              f"single_pass {r['single_pass']:.3f} s, per_object {r['per_object']:.3f} s, "
              f"naive per-object {r['naive']:.3f} s, min IoU {r['min_iou']:.4f}; CPU s: photoreal "
              f"{r['photoreal_cpu']:.2f}, single_pass {r['single_pass_cpu']:.3f}, naive {r['naive_cpu']:.3f}",
              flush=True)
    return rows


def memory_run(cfg, scenes: int, warm: int) -> dict:
    """Render ``scenes`` scenes through generate.render_scene in this process; RSS and data-block counts."""
    import bpy

    from pipeline.blender.scene import clear_scene
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_scene

    libraries = load_libraries(cfg)
    jobs = plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0}))
    scene = bpy.context.scene
    rss, left = [], {}
    for n, job in enumerate(jobs, 1):
        render_scene(cfg, libraries, job, scene)
        rss.append(rss_mib())
        if n in (warm, scenes):
            # What clearing leaves behind (the next build_scene clears the same way) must not pile up.
            clear_scene(scene)
            left[n] = {k: len(getattr(bpy.data, k)) for k in DATA_BLOCKS}
        if n == 1 or n % 10 == 0 or n == warm:
            print(f"  scene {n}: RSS {rss[-1]:.0f} MiB", flush=True)
    base = rss[warm - 1]
    return {"rss": rss, "left": left, "growth": (max(rss[warm - 1:]) - base) / base,
            "end_growth": (rss[-1] - base) / base}


def views_run(cfg, counts: list[int], images: int) -> dict:
    """{views per drop: (images, wall s, CPU s, build and physics wall s)} for ``images`` images each.

    Untimed first: one image (Cycles' start-up) and every model's label (drawn once per
    process, not per image), so neither count lands on the first row.
    """
    import bpy

    from pipeline.core.scene.plan import group_drops, plan_images
    from pipeline.core.scene.sampling import sample_view
    from pipeline.generate import load_libraries, render_drop

    plans = {n: cfg.replace(camera={"views_per_scene": n}, output={"num_train": images, "num_val": 0})
             for n in counts}
    libraries = load_libraries(cfg)
    for c in plans.values():
        for job in plan_images(c):
            sample_view(c, libraries[job.split], job)
    first = plan_images(plans[counts[0]])[0]
    list(render_drop(plans[counts[0]], libraries, [first], bpy.context.scene))
    out = {}
    for n in counts:
        c = plans[n]
        t, cpu, physics, done = time.perf_counter(), time.process_time(), 0.0, 0
        for drop in group_drops(plan_images(c)):
            for result in render_drop(c, libraries, drop, bpy.context.scene):
                physics += result.seconds["physics"]
                done += 1
        out[n] = (done, time.perf_counter() - t, time.process_time() - cpu, physics)
        print(f"  {n} view(s) per drop: {done} images in {out[n][1]:.1f} s ({out[n][2]:.1f} CPU s), "
              f"of which building and settling drops {physics:.1f} s", flush=True)
    return out


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p, set_help="override a preset value for the cost table")
    p.add_argument("--objects", type=int, default=20, help="objects per scene for the cost table (default 20)")
    p.add_argument("--scenes", type=int, default=3, help="scenes in the cost table (default 3; 0 skips it)")
    p.add_argument("--memory-scenes", type=int, default=50, help="scenes in the memory run (default 50; 0 skips it)")
    p.add_argument("--memory-warmup", type=int, default=5, help="scenes before the memory baseline (default 5)")
    p.add_argument("--views", default="1,4", help="views per drop to compare, comma-separated (default 1,4; "
                                                  "empty skips it)")
    p.add_argument("--views-images", type=int, default=4, help="images rendered at each views count (default 4)")
    p.add_argument("--memory-set", action="append",
                   default=["camera.width_px=128", "camera.height_px=96", "render.samples=4", "render.denoise=false"],
                   metavar="SECTION.KEY=VALUE",
                   help="overrides for the memory run (default: 128x96, 4 samples, no denoiser, as memory "
                        "does not depend on them)")
    args = p.parse_args(argv)
    if args.memory_scenes and not 1 <= args.memory_warmup < args.memory_scenes:
        p.error("--memory-warmup must be at least 1 and below --memory-scenes")

    import bpy

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    cpu = platform.processor() or platform.machine()
    print(f"Blender {bpy.app.version_string}, Python {platform.python_version()}, {os.cpu_count()} CPU cores "
          f"({cpu})", flush=True)
    ok = True
    if args.scenes:
        cfg = load_config(args.preset, args.set, args.objects)
        c, r = cfg.camera, cfg.render
        print(f"cost: {args.scenes} scenes of {args.preset}, {args.objects} objects, {c.width_px}x{c.height_px}, "
              f"{r.samples} samples, denoise {str(r.denoise).lower()}, adaptive threshold {r.adaptive_threshold}",
              flush=True)
        rows = cost_table(cfg, args.scenes)
        med = {k: statistics.median(row[k] for row in rows)
               for k in ("photoreal", "single_pass", "per_object", "naive", "photoreal_cpu", "single_pass_cpu",
                         "naive_cpu", "per_object_cpu")}
        share = med["single_pass"] / med["photoreal"]
        speedup, speedup_ref = med["naive"] / med["single_pass"], med["per_object"] / med["single_pass"]
        print()
        print("| scenes | objects | photoreal render | annotation, single_pass (default) | "
              "one full-frame pass per object, photoreal scene at 1 sample | "
              "one full-frame pass per object, our reference (annotation settings) | annotation / photoreal | "
              "full-frame passes / single_pass |")
        print("|---|---|---|---|---|---|---|---|")
        print(f"| {len(rows)} | {statistics.median(row['objects'] for row in rows):g} | {med['photoreal']:.2f} s | "
              f"{med['single_pass']:.3f} s | {med['naive']:.3f} s | {med['per_object']:.3f} s | {100 * share:.2f} % | "
              f"{speedup:.1f}x (reference: {speedup_ref:.1f}x) |")
        print("(medians over the scenes; annotation times include turning the passes into masks)")
        print(f"by process CPU seconds (all render threads; steadier on a shared machine): photoreal "
              f"{med['photoreal_cpu']:.2f}, single_pass {med['single_pass_cpu']:.3f}, full-frame passes "
              f"{med['naive_cpu']:.3f}, reference {med['per_object_cpu']:.3f}: annotation / photoreal "
              f"{100 * med['single_pass_cpu'] / med['photoreal_cpu']:.2f} %, full-frame passes / single_pass "
              f"{med['naive_cpu'] / med['single_pass_cpu']:.1f}x")
        min_iou = min(row["min_iou"] for row in rows)
        print(f"single_pass vs per_object masks: lowest IoU {min_iou:.4f}")
        for name, good in (("annotation <= 1 % of photoreal", share <= TARGET_SHARE),
                           ("single_pass >= 15x faster than full-frame per-object passes", speedup >= TARGET_SPEEDUP),
                           ("masks agree (IoU >= 0.99)", min_iou >= 0.99)):
            print(f"  {'met' if good else 'MISSED'}: {name}")
            ok &= good
    counts = [int(v) for v in args.views.split(",") if v.strip()]
    if counts:
        vcfg = load_config(args.preset, args.set, None)
        c, r = vcfg.camera, vcfg.render
        print(f"\nviews per drop: {args.views_images} images of {args.preset} at each of {counts} views per drop, "
              f"{c.width_px}x{c.height_px}, {r.samples} samples", flush=True)
        rows = views_run(vcfg, counts, args.views_images)
        print("\n| views per drop | images | wall s | images/hour | CPU s | images/hour by CPU s | building and "
              "settling, s |")
        print("|---|---|---|---|---|---|---|")
        for n, (done, wall, cpu, physics) in rows.items():
            print(f"| {n} | {done} | {wall:.1f} | {3600 * done / wall:.0f} | {cpu:.1f} | {3600 * done / cpu:.0f} | "
                  f"{physics:.1f} |")
        base = rows[counts[0]]
        for n in counts[1:]:
            done, wall, cpu, _ = rows[n]
            print(f"{n} views per drop: {(done / wall) / (base[0] / base[1]):.2f}x the images/hour of {counts[0]} "
                  f"(by CPU seconds {(done / cpu) / (base[0] / base[2]):.2f}x)")
    if args.memory_scenes:
        mcfg = load_config(args.preset, args.memory_set, None)
        print(f"\nmemory: {args.memory_scenes} scenes in one process ({', '.join(args.memory_set)}); "
              f"baseline after scene {args.memory_warmup}", flush=True)
        m = memory_run(mcfg, args.memory_scenes, args.memory_warmup)
        first, last = m["left"][args.memory_warmup], m["left"][args.memory_scenes]
        print(f"RSS {m['rss'][0]:.0f} MiB after scene 1, {m['rss'][args.memory_warmup - 1]:.0f} MiB after scene "
              f"{args.memory_warmup}, {max(m['rss'][args.memory_warmup - 1:]):.0f} MiB at most after it, "
              f"{m['rss'][-1]:.0f} MiB after scene {args.memory_scenes}: growth {100 * m['growth']:.1f} % "
              f"(peak), {100 * m['end_growth']:.1f} % (end)")
        grew = {k: (first[k], last[k]) for k in DATA_BLOCKS if last[k] > first[k]}
        kept = ", ".join(f"{k} {v}" for k, v in last.items() if v) or "none"
        print(f"Blender data left after clearing a scene (scene {args.memory_warmup} vs {args.memory_scenes}): "
              + (f"the same ({kept})" if not grew else
                 "GREW " + ", ".join(f"{k} {a}->{b}" for k, (a, b) in grew.items())))
        good = m["growth"] <= TARGET_GROWTH and not grew
        print(f"  {'met' if good else 'MISSED'}: resident memory growth <= 10 % and data blocks flat")
        ok &= good
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
