"""The depth sensors checked against their published figures, on the default bin, and what they cost.

Four parts (issue 34, items 4 and 6), each through the pipeline's own code path:

``plane``: a matte white plane (albedo 0.8, roughness 1) rendered by Cycles straight below the
camera at 0.4, 0.6, 0.8 and 1.0 m; the sensor depth of each profile from the render's passes,
its RMS error over the central half of the image against the ideal depth, next to the profile's
published figure. The Azure Kinect's is Tolgyessy et al. 2021 as BlenderProc fits it (0.5 mm +
1 mm/m beyond 0.5 m), with no depth below the 0.5 m operating range (Microsoft's specification);
the measured RMS must lie within a factor 1.5 of it, and nearer than the range every pixel must be
invalid. The mean error is printed next to the specification's systematic bound (11 mm + 0.1 %).

``bin``: images of the default preset, each rendered twice in one interleaved run (kind ideal,
then each sensor profile, the same image and seed): per material (clear glass and PET, filled
jars, metal, cardboard, plastic) and at depth edges (pixels whose 3x3 neighbourhood of the ideal
depth spans more than 1 cm), the share of pixels the sensor leaves invalid and the share it gets
more than 1 cm wrong, next to the ideal depth's; then the time per image of each run and the
sensor's extra share (target: ToF at most 5 %).

``cost``: what each sensor adds to an image, on the work that differs (the whole-image ratio of
``bin`` is a difference of two totals that this machine's drifting speed moves by more than
ToF's cost): one default-preset drop built once, its photoreal render without and with the
sensor's data passes in pairs, the order turned each pair, and each profile's sensor stage.

``picture``: RGB, ideal depth, sensor depth and its error map of one default-preset image for
each profile (docs/depth_sensors.png).

    python benchmarks/depth_sensors.py plane
    python benchmarks/depth_sensors.py bin --images 4 --picture docs/depth_sensors.png
    python benchmarks/depth_sensors.py cost --pairs 6 --profiles azure_kinect_nfov_unbinned,realsense_d435
    python benchmarks/depth_sensors.py picture --out docs/depth_sensors.png
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from types import SimpleNamespace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

DISTANCES = (0.4, 0.6, 0.8, 1.0)
TOLERANCE = 1.5
SHARE_TARGETS = {"tof": 0.05, "active_stereo": 0.5}  # issue 34 item 6: most a sensor may add to an image


def published_rms_m(profile, d: float) -> float | None:
    """The profile's published depth RMS at distance ``d`` on a matte white target; None = no depth there."""
    if not profile.min_depth_m <= d <= profile.max_depth_m:
        return None
    if profile.name == "azure_kinect_nfov_unbinned":
        return 0.0005 + 0.001 * max(d - 0.5, 0.0)  # Tolgyessy 2021 as BlenderProc fits it
    if profile.kind == "tof":  # a user profile: its own figures, read as the same law
        return float(np.sqrt(profile.tof_noise_floor_m ** 2 + (profile.tof_noise_1m_m ** 2
                                                               - profile.tof_noise_floor_m ** 2) * d * d))
    return None


def sensor_profiles(names: str = "") -> list:
    """The built-in profiles this build simulates, or those of the comma-separated ``names``."""
    from pipeline.core.config.depth_profiles import AVAILABLE_KINDS, BUILTIN_PROFILES, load_profile

    if names:
        return [load_profile(n, ROOT) for n in names.split(",") if n]
    return [p for p in BUILTIN_PROFILES.values() if p.kind in AVAILABLE_KINDS]


def _plane_scene(d: float, width: int, height: int, focal_mm: float, sensor_mm: float):
    """A fresh scene: a 6 m matte plane at z = 0 and a camera at height ``d`` looking straight down."""
    import bpy

    from pipeline.core.camera.geometry import BLENDER_FROM_CV

    scene = bpy.data.scenes.new(f"plane_{d}")
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    plane = bpy.context.active_object
    for col in plane.users_collection:
        col.objects.unlink(plane)
    scene.collection.objects.link(plane)
    mat = bpy.data.materials.new("matte_white")
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Metallic"].default_value = 0.0
    plane.data.materials.append(mat)
    plane.pass_index = 0
    cam_data = bpy.data.cameras.new("cam")
    cam_data.lens, cam_data.sensor_width, cam_data.sensor_fit = focal_mm, sensor_mm, "HORIZONTAL"
    cam_data.clip_start, cam_data.clip_end = 0.01, 100.0
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    R = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes in the world: looking down -z
    assert np.allclose(R @ BLENDER_FROM_CV.T, np.eye(3))  # so Blender's camera keeps its rest rotation
    cam.location, cam.rotation_mode, cam.rotation_euler = (0.0, 0.0, d), "XYZ", (0.0, 0.0, 0.0)
    scene.camera = cam
    world = bpy.data.worlds.new("grey")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.0
    scene.world = world
    r = scene.render
    r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage = "CYCLES", width, height, 100
    scene.cycles.samples, scene.cycles.use_denoising, scene.cycles.use_adaptive_sampling = 4, False, False
    r.filter_size = 1.5
    vl = scene.view_layers[0]
    for name in ("use_pass_z", "use_pass_object_index", "use_pass_normal", "use_pass_diffuse_color",
                 "use_pass_glossy_color", "use_pass_transmission_color"):
        setattr(vl, name, True)
    return scene, R


def run_plane(width: int = 640, height: int = 480, focal_mm: float = 32.5, sensor_mm: float = 36.0) -> bool:
    import tempfile

    from pipeline.blender.render_result import render_to_arrays
    from pipeline.blender.sensor_depth import tof_surfaces
    from pipeline.core.camera.geometry import intrinsics
    from pipeline.core.scene.sampling import depth_sensor_rng
    from pipeline.core.sensors.tof import simulate_tof

    ok = True
    K = intrinsics(focal_mm, sensor_mm, width, height)
    print(f"matte white plane (albedo 0.8), {width}x{height}, f = {focal_mm} mm; RMS over the central half")
    print(f"{'profile':28s} {'d m':>5s} {'valid %':>8s} {'RMS mm':>8s} {'published mm':>13s} {'ratio':>6s} "
          f"{'mean mm':>8s} {'bound mm':>9s}  verdict")
    for profile in sensor_profiles():
        if profile.kind != "tof":
            continue  # active stereo: benchmarks/stereo's plane check (owner: stereo)
        for i, d in enumerate(DISTANCES):
            scene, R = _plane_scene(d, width, height, focal_mm, sensor_mm)
            with tempfile.TemporaryDirectory() as tmp:
                ch, _ = render_to_arrays(scene, tmp, "plane")
            spec = SimpleNamespace(camera=SimpleNamespace(R_world_from_cam=R), objects=(),
                                   bin=SimpleNamespace(material=SimpleNamespace(roughness=1.0, metallic=0.0)))
            z = simulate_tof(profile, tof_surfaces(ch, spec), K, depth_sensor_rng(1000 + i))
            ideal = ch["Depth.Z"].astype(np.float64)
            c = (slice(height // 4, 3 * height // 4), slice(width // 4, 3 * width // 4))
            valid = z[c] > 0
            pub = published_rms_m(profile, d)
            bound = 0.011 + 0.001 * d
            if pub is None:
                verdict = "ok (no depth, as published)" if not valid.any() else "FAIL (depth out of range)"
                ok &= not valid.any()
                print(f"{profile.name:28s} {d:5.2f} {100 * valid.mean():8.1f} {'-':>8s} {'no depth':>13s} "
                      f"{'-':>6s} {'-':>8s} {'-':>9s}  {verdict}")
                continue
            err = z[c][valid] - ideal[c][valid]
            rms = float(np.sqrt(np.mean(err ** 2)))
            ratio = rms / pub
            good = 1 / TOLERANCE <= ratio <= TOLERANCE and abs(err.mean()) < bound and valid.mean() > 0.99
            ok &= good
            print(f"{profile.name:28s} {d:5.2f} {100 * valid.mean():8.1f} {1000 * rms:8.2f} {1000 * pub:13.2f} "
                  f"{ratio:6.2f} {1000 * err.mean():8.2f} {1000 * bound:9.1f}  {'ok' if good else 'FAIL'}")
            import bpy

            bpy.data.scenes.remove(scene)
    return ok


def _material_classes(result) -> dict:
    """{row name: (H, W) bool} of one image: pixels by the material of the surface they show, and depth edges."""
    ids = result.passes.instance_ids
    kind_of = {o.pass_index: o.material for o in result.spec.objects}
    out = {}
    for name, test in (("glass/PET (clear)", lambda m: m.kind == "glass" and m.transmission > 0 and not m.filled),
                       ("glass (filled jar)", lambda m: m.kind == "glass" and m.filled),
                       ("metal", lambda m: m.kind == "metal"), ("cardboard", lambda m: m.kind == "cardboard"),
                       ("plastic", lambda m: m.kind == "plastic")):
        keys = [k for k, m in kind_of.items() if test(m)]
        out[name] = np.isin(ids, keys) if keys else np.zeros(ids.shape, bool)
    d = np.where(np.isfinite(result.passes.depth) & (result.passes.depth < 1e9), result.passes.depth, np.nan)
    pad = np.pad(d, 1, mode="edge")
    stack = np.stack([pad[y:y + d.shape[0], x:x + d.shape[1]] for y in range(3) for x in range(3)])
    with np.errstate(invalid="ignore"):
        out["depth edges"] = (np.nanmax(stack, 0) - np.nanmin(stack, 0)) > 0.01
    out["bin and ground"] = (ids == 0) & np.isfinite(d)
    out["all pixels"] = np.isfinite(d)
    return out


def run_bin(images: int, preset: str, sets: list, picture: str = "", profiles: str = "", rounds: int = 1) -> bool:
    import bpy

    # The empty factory scene pipeline/render.py renders in: the startup file's cube, light and
    # camera would otherwise stay in the scene (its RGB came out black).
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)

    from pipeline.cli import preset_config
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_drop

    base = preset_config(preset, sets)
    chosen = sensor_profiles(profiles)
    configs = [("ideal", base)] + [(p.name, base.replace(depth_sensor={"kind": p.kind, "profile": p.name}))
                                   for p in chosen]
    jobs = plan_images(base)[:images]
    libraries = load_libraries(base)
    counts = {name: {} for name, _ in configs}
    seconds = {name: [] for name, _ in configs}
    firsts = []
    # Interleaved rounds: each image by every sensor before the next image, the order turned each
    # time (a process's first render pays its warm-up); a round renders every image once more.
    for i, job in enumerate(j for _ in range(rounds) for j in jobs):
        for name, cfg in (configs if i % 2 == 0 else configs[::-1]):
            t, c = time.perf_counter(), time.process_time()
            (result,) = list(render_drop(cfg, libraries, [job], bpy.context.scene))
            seconds[name].append((time.perf_counter() - t, time.process_time() - c, result.seconds))
            if i == 0:
                firsts.append((name, result))
            ideal = np.where(np.isfinite(result.passes.depth) & (result.passes.depth < 1e9), result.passes.depth, 0)
            sensor = result.passes.sensor_depth if result.passes.sensor_depth is not None else ideal
            for row, mask in (_material_classes(result).items() if i < len(jobs) else ()):
                c = counts[name].setdefault(row, np.zeros(3))
                invalid = mask & (sensor <= 0)
                wrong = mask & (sensor > 0) & (np.abs(sensor - ideal) > 0.01)
                c += (mask.sum(), invalid.sum(), wrong.sum())
            st = result.seconds
            print(f"  {job.split} {job.image_id:06d} {name}: {seconds[name][-1][0]:.1f} s wall, "
                  f"{seconds[name][-1][1]:.1f} s CPU (physics {st['physics']:.1f}, photoreal "
                  f"{st['photoreal']:.1f}, sensor {st['sensor']:.1f}, masks {st['amodal']:.1f} s wall)",
                  flush=True)
    rows = list(counts["ideal"])
    names = [n for n, _ in configs]
    print(f"\n{len(jobs)} images of {preset} ({rounds} rounds); per row: share of the pixels invalid / more than 1 cm wrong, %")
    print(f"{'pixels showing':20s} {'share %':>8s}  " + "  ".join(f"{n:>27s}" for n in names))
    for row in rows:
        total = counts["ideal"][row][0]
        cells = []
        for n in names:
            px, inv, wrong = counts[n][row]
            cells.append(f"{100 * inv / max(px, 1):12.1f} / {100 * wrong / max(px, 1):12.1f}")
        all_px = counts["ideal"]["all pixels"][0]
        print(f"{row:20s} {100 * total / max(all_px, 1):8.1f}  " + "  ".join(f"{c:>27s}" for c in cells))
    ok = True
    wall_i = np.mean([w for w, _, _ in seconds["ideal"]])
    cpu_i = np.mean([c for _, c, _ in seconds["ideal"]])
    print(f"\ntime per image (interleaved, same images; the target is judged on process CPU seconds, which a "
          f"shared machine's load disturbs less): ideal {wall_i:.1f} s wall, {cpu_i:.1f} s CPU")
    for n in names[1:]:
        wall = np.mean([w for w, _, _ in seconds[n]])
        cpu = np.mean([c for _, c, _ in seconds[n]])
        stage = np.mean([st.get("sensor", 0.0) for _, _, st in seconds[n]])
        photo = np.mean([st["photoreal"] for _, _, st in seconds[n]]) / np.mean(
            [st["photoreal"] for _, _, st in seconds["ideal"]])
        extra = cpu / cpu_i - 1
        kind = next(p.kind for p in chosen if p.name == n)
        target = SHARE_TARGETS[kind]
        good = extra <= target
        ok &= good
        print(f"  {n}: {wall:.1f} s wall ({100 * (wall / wall_i - 1):+.1f} %), {cpu:.1f} s CPU: x{cpu / cpu_i:.3f} "
              f"the ideal image ({100 * extra:+.1f} %, target <= x{1 + target:.2f}: {'ok' if good else 'FAIL'}); sensor stage "
              f"{stage:.2f} s wall ({100 * stage / wall_i:.1f} % of the ideal image), photoreal render x{photo:.3f}")
    if picture:
        draw_picture(picture, firsts, jobs[0], preset)
    return ok


def run_cost(preset: str, sets: list, profiles: str = "", pairs: int = 4) -> bool:
    """What each sensor adds to an image, measured on the work that differs, in one process.

    The whole-image ratio of ``bin`` subtracts two totals that this machine's speed moves by up to
    a quarter between two renders of the same scene a minute apart, more than ToF's whole cost.
    Here the first default-preset image is built and dropped once; then, ``pairs`` times with the
    order turned each time, the photoreal render without the sensor's data passes (what kind ideal
    and active stereo render) and with them (what ToF renders), each followed by every profile's
    own sensor stage on that render's passes. A profile's extra work is the median over the pairs
    of (photoreal with its passes - photoreal without, 0 when it adds none) plus its sensor stage,
    as a share of the ideal image's physics and photoreal render (its masks and file writing are
    left out, so the share is an upper bound).
    """
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)

    from pipeline.blender.passes import render_photoreal_passes
    from pipeline.blender.sensor_depth import render_sensor_depth, wants_sensor_passes
    from pipeline.cli import preset_config
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries
    from pipeline.views import build_and_drop

    base = preset_config(preset, sets)
    chosen = sensor_profiles(profiles)
    configs = [(p, base.replace(depth_sensor={"kind": p.kind, "profile": p.name})) for p in chosen]
    job = plan_images(base)[0]
    libraries = load_libraries(base)

    def timed(fn, *a, **k):
        t, c = time.perf_counter(), time.process_time()
        out = fn(*a, **k)
        return out, (time.perf_counter() - t, time.process_time() - c)

    (spec, built, _), physics = timed(build_and_drop, base, libraries, job, bpy.context.scene)
    timed(render_photoreal_passes, built, base.render, sensor=False)  # warm-up, not counted
    photo = {False: [], True: []}
    stage = {p.name: [] for p, _ in configs}
    for k in range(pairs):
        for with_passes in ((False, True) if k % 2 == 0 else (True, False)):
            (_, channels), dt = timed(render_photoreal_passes, built, base.render, sensor=with_passes)
            photo[with_passes].append(dt)
            for p, cfg in configs:
                if wants_sensor_passes(cfg) == with_passes:
                    _, st = timed(render_sensor_depth, built, spec, cfg, job.seed, channels)
                    stage[p.name].append(st)
            print(f"  pair {k + 1}/{pairs}: photoreal {'with' if with_passes else 'without'} the data passes "
                  f"{dt[0]:.1f} s wall, {dt[1]:.1f} s CPU", flush=True)
    ideal_cpu = physics[1] + np.mean([c for _, c in photo[False]])
    ideal_wall = physics[0] + np.mean([w for w, _ in photo[False]])
    diffs = np.array([(w1 - w0, c1 - c0) for (w0, c0), (w1, c1) in zip(photo[False], photo[True])])
    ratios = [c1 / c0 for (_, c0), (_, c1) in zip(photo[False], photo[True])]
    print(f"\n{job.split} image {job.image_id:06d} of {preset}, {pairs} pairs (order turned each pair); the ideal "
          f"image's physics and photoreal render: {ideal_wall:.1f} s wall, {ideal_cpu:.1f} s CPU")
    print(f"photoreal render with / without the data passes, per pair (CPU): "
          + ", ".join(f"x{r:.3f}" for r in ratios) + f"; median difference {np.median(diffs[:, 1]):+.2f} s CPU, "
          f"{np.median(diffs[:, 0]):+.2f} s wall")
    ok = True
    for p, cfg in configs:
        passes = np.median(diffs[:, 1]) if wants_sensor_passes(cfg) else 0.0
        st_cpu = np.mean([c for _, c in stage[p.name]])
        st_wall = np.mean([w for w, _ in stage[p.name]])
        extra = (passes + st_cpu) / ideal_cpu
        target = SHARE_TARGETS[p.kind]
        good = extra <= target
        ok &= good
        print(f"  {p.name} ({p.kind}): data passes {passes:+.2f} s CPU, sensor stage {st_wall:.2f} s wall / "
              f"{st_cpu:.2f} s CPU: adds {100 * extra:.1f} % to the ideal image (target <= {100 * target:.0f} %: "
              f"{'ok' if good else 'FAIL'})")
    return ok


def run_picture(out: str, preset: str, sets: list) -> None:
    import bpy

    # The empty factory scene pipeline/render.py renders in: the startup file's cube, light and
    # camera would otherwise stay in the scene (its RGB came out black).
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)

    from pipeline.cli import preset_config
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_drop

    base = preset_config(preset, sets)
    job = plan_images(base)[0]
    libraries = load_libraries(base)
    rows = []
    for p in sensor_profiles():
        cfg = base.replace(depth_sensor={"kind": p.kind, "profile": p.name})
        (result,) = list(render_drop(cfg, libraries, [job], bpy.context.scene))
        rows.append((p.name, result))
    draw_picture(out, rows, job, preset)


def draw_picture(out: str, rows: list, job, preset: str) -> None:
    """RGB | ideal depth | sensor depth | error, one row per (profile name, ImageResult) of the same image."""
    from PIL import Image, ImageDraw

    from pipeline.core.sensors.depth_sensor import depth_picture

    rows = [(n, r) for n, r in rows if r.passes.sensor_depth is not None]
    ideal = rows[0][1].passes.depth
    ideal = np.where(np.isfinite(ideal) & (ideal < 1e9), ideal, 0)
    lo, hi = np.percentile(ideal[ideal > 0], [1, 99])

    def depth_img(d):
        return depth_picture(d, lo, hi)

    def error_img(sensor):
        e = np.where((sensor > 0) & (ideal > 0), sensor - ideal, 0.0)
        v = np.clip(e / 0.02, -1, 1)  # +-2 cm full scale: red = too far, blue = too near
        rgb = np.full(e.shape + (3,), 255, np.uint8)
        rgb[..., 1] = (255 * (1 - np.abs(v))).astype(np.uint8)
        rgb[..., 0] = np.where(v < 0, 255 * (1 + v), 255).astype(np.uint8)
        rgb[..., 2] = np.where(v > 0, 255 * (1 - v), 255).astype(np.uint8)
        rgb[sensor <= 0] = (200, 0, 200)
        return rgb

    H, W = ideal.shape
    sheet = Image.new("RGB", (4 * W, len(rows) * (H + 18)), "white")
    draw = ImageDraw.Draw(sheet)
    for r, (name, result) in enumerate(rows):
        tiles = [result.passes.rgb, depth_img(ideal), depth_img(result.passes.sensor_depth),
                 error_img(result.passes.sensor_depth)]
        y = r * (H + 18)
        for c, tile in enumerate(tiles):
            sheet.paste(Image.fromarray(tile), (c * W, y + 18))
        s = result.passes.sensor_depth
        draw.text((4, y + 3), f"{name}: RGB | ideal depth | sensor depth (magenta: invalid, "
                              f"{100 * (s <= 0).mean():.1f} %) | error (+-2 cm, red = too far, blue = too near)",
                  fill="black")
    from pipeline.core.base.fileio import atomic_write
    import io

    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    atomic_write(out, buf.getvalue())
    print(f"wrote {out} ({len(rows)} profiles, image {job.split} {job.image_id:06d} of {preset})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    sub.add_parser("plane", help="matte plane at 0.4-1.0 m against the published figures")
    b = sub.add_parser("bin", help="invalid / wrong shares per material on the default bin, and the time")
    b.add_argument("--images", type=int, default=4)
    b.add_argument("--rounds", type=int, default=1, help="render the images this many times (interleaved rounds: "
                                                         "the time ratios steady on a loaded machine; the table "
                                                         "counts the first round)")
    b.add_argument("--profiles", default="", help="comma-separated profiles (default: every built-in one)")
    b.add_argument("--picture", default="", help="also draw the first image's picture (as `picture` does) here")
    cost = sub.add_parser("cost", help="what each sensor adds to an image, on the work that differs")
    cost.add_argument("--pairs", type=int, default=4, help="photoreal renders with and without the data passes")
    cost.add_argument("--profiles", default="", help="comma-separated profiles (default: every built-in one)")
    pic = sub.add_parser("picture", help="RGB / ideal / sensor / error per profile")
    pic.add_argument("--out", default=os.path.join(ROOT, "docs", "depth_sensors.png"))
    for q in (b, cost, pic):
        q.add_argument("--preset", default=os.path.join(ROOT, "presets", "default.toml"))
        q.add_argument("--set", action="append", default=[])
    args = p.parse_args(argv)
    if args.what == "plane":
        return 0 if run_plane() else 1
    if args.what == "cost":
        return 0 if run_cost(args.preset, args.set, args.profiles, args.pairs) else 1
    if args.what == "bin":
        return 0 if run_bin(args.images, args.preset, args.set, args.picture, args.profiles, args.rounds) else 1
    run_picture(args.out, args.preset, args.set)
    return 0


if __name__ == "__main__":
    sys.exit(main())
