"""Active stereo checked against its own error model: a matte plane at 0.4, 0.6, 0.8 and 1.0 m.

For each stereo profile, Cycles renders the profile's IR pair of a matte grey plane facing the
sensor (the projector's dots on it, the room light dimmed to the IR ambient share), the
profile's matcher turns it into depth, and the table prints, per distance:

- ``sigma_d``: the matcher's subpixel error, the RMS of the disparity's residuals from a plane
  fit (a plane's disparity is linear in the pixel coordinates), over the central 80 % of the
  matched window;
- ``rms``: the depth's plane-fit RMS error (Intel's "RMS error" figure) over the same pixels;
- ``model``: z^2 * sigma_d / (f * B) with ``sigma_d`` pooled over all four distances (one number
  per matcher), and ``rms / model``, which must lie within 1/1.5 and 1.5 at every distance;
- ``datasheet``: the same formula with the profile's published subpixel figure
  (``subpixel_sigma_px``), for comparison; the valid share of the window; and ``contrast``, the
  dot pattern's contrast in the left IR image over the same pixels, (p95 - p5) / (p95 + p5):
  ambient infrared (``--ambient``) lifts the gaps between the dots and the exposure drops.

    python benchmarks/stereo_plane.py                      # every built-in active_stereo profile
    python benchmarks/stereo_plane.py --profiles realsense_d435 --ambient 0,0.5,2 --distances 1.0

Exit status 1 if a ratio falls outside [1/1.5, 1.5].
"""

from __future__ import annotations

import argparse
import os
import sys
import types

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

DISTANCES_M = (0.4, 0.6, 0.8, 1.0)
FACTOR = 1.5


def _shade(owner, node_type: str, output_type: str, colour, **inputs):
    """Give ``owner`` (a material or a world) one ``node_type`` node of ``colour`` (grey level) and
    ``inputs``, wired into its ``output_type`` output."""
    from pipeline.blender.materials import empty_node_tree

    nodes, links = empty_node_tree(owner)
    node = nodes.new(node_type)
    node.inputs["Color"].default_value = (colour, colour, colour, 1.0)
    for name, value in inputs.items():
        node.inputs[name].default_value = value
    links.new(node.outputs[0], nodes.new(output_type).inputs["Surface"])


def plane_scene(distance_m: float):
    """A fresh scene: a 6 x 6 m matte grey plane at z = 0, a grey world and one area lamp; and the
    RGB camera's spec (640 x 480, 32 mm on 36 mm, straight down from ``distance_m``)."""
    import bpy

    from pipeline.core.scene.sampling import CameraSpec

    scene = bpy.data.scenes.new(f"stereo_plane_{distance_m:.2f}")
    me = bpy.data.meshes.new("plane")
    me.from_pydata([(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)], [], [(0, 1, 2, 3)])
    me.update()
    mat = bpy.data.materials.new("matte")
    _shade(mat, "ShaderNodeBsdfDiffuse", "ShaderNodeOutputMaterial", 0.5, Roughness=0.0)
    me.materials.append(mat)
    scene.collection.objects.link(bpy.data.objects.new("plane", me))
    scene.world = bpy.data.worlds.new("grey")
    _shade(scene.world, "ShaderNodeBackground", "ShaderNodeOutputWorld", 0.5, Strength=0.5)
    lamp = bpy.data.lights.new("lamp", "AREA")
    lamp.size, lamp.energy = 0.5, 100.0
    ob = bpy.data.objects.new("lamp", lamp)
    ob.location = (0.4, 0.3, 1.5)
    scene.collection.objects.link(ob)
    cam = CameraSpec(position=(0.0, 0.0, distance_m), R_world_from_cam=((1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)),
                     focal_mm=32.0, sensor_width_mm=36.0, width=640, height=480)
    return scene, types.SimpleNamespace(camera=cam)


def central(shape, share: float = 0.8) -> np.ndarray:
    """(H, W) bool: the central ``share`` of each axis."""
    H, W = shape
    m = np.zeros(shape, bool)
    dy, dx = int(round(H * (1 - share) / 2)), int(round(W * (1 - share) / 2))
    m[dy:H - dy, dx:W - dx] = True
    return m


def measure(profile, distance_m: float, samples: int, cfg, seed: int = 0) -> dict:
    """One plane capture (``cfg``: a SceneConfig, for the render settings and the ambient light):
    the disparity and depth residuals over the central matched window."""
    import bpy

    from pipeline.blender.ir_stereo import render_active_stereo
    from pipeline.core.sensors.stereo import disparity_to_depth, plane_fit_rms, rig_from_profile

    scene, spec = plane_scene(distance_m)
    try:
        depth = np.full((spec.camera.height, spec.camera.width), distance_m, np.float32)
        cap = render_active_stereo(types.SimpleNamespace(scene=scene), spec, profile, seed, cfg, rgb_depth=depth,
                                   samples=samples)
    finally:
        bpy.data.scenes.remove(scene)
    rig = rig_from_profile(profile)
    disp = cap.disparity.copy()
    disp[:, :rig.num_disparities] = np.nan  # the matcher's blind strip (no match can lie left of the image)
    roi = np.zeros(disp.shape, bool)
    roi[:, rig.num_disparities:] = central((disp.shape[0], disp.shape[1] - rig.num_disparities))
    z = disparity_to_depth(disp, rig.fx_px, rig.baseline_m, rig.min_depth_m, rig.max_depth_m)
    ok = roi & (z > 0)
    sd, n = plane_fit_rms(np.nan_to_num(disp), ok)
    rms, _ = plane_fit_rms(z, ok)
    lo, hi = np.percentile(cap.left_ir[roi], [5, 95]).astype(float)
    return {"distance_m": distance_m, "sigma_d_px": sd, "rms_m": rms, "valid": ok.sum() / max(roi.sum(), 1),
            "contrast": (hi - lo) / max(hi + lo, 1.0),
            "pixels": n, "fB": rig.fx_px * rig.baseline_m, "seconds": sum(cap.seconds.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profiles", default="", help="comma-separated profile names (default: every built-in "
                                                   "active_stereo profile)")
    ap.add_argument("--samples", type=int, default=None, help="IR samples per view (default: ir_stereo.IR_SAMPLES)")
    ap.add_argument("--ambient", default="0", help="depth_sensor.ambient_light, or several comma-separated (one "
                                                   "table per value; default 0: a dark cell)")
    ap.add_argument("--distances", default=",".join(str(d) for d in DISTANCES_M),
                    help="plane distances, m, comma-separated (default 0.4,0.6,0.8,1.0)")
    args = ap.parse_args(argv)
    import dataclasses

    from pipeline.blender.ir_stereo import IR_SAMPLES
    from pipeline.core.config import depth_profiles
    from pipeline.core.config.config import SceneConfig

    base = SceneConfig()
    samples = args.samples or IR_SAMPLES
    names = [n for n in args.profiles.split(",") if n] or [
        n for n, p in depth_profiles.BUILTIN_PROFILES.items() if p.kind == "active_stereo"]
    distances = [float(d) for d in args.distances.split(",") if d]
    failed = False
    print(f"matte plane, IR samples {samples}; rms, model, datasheet in mm; contrast: (p95 - p5) / (p95 + p5) of "
          f"the left IR image")
    print("| profile | ambient | z m | valid | contrast | sigma_d px | rms | model | rms/model | datasheet | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for ambient in (float(a) for a in args.ambient.split(",")):
        cfg = dataclasses.replace(base, depth_sensor=dataclasses.replace(base.depth_sensor, ambient_light=ambient))
        for name in names:
            profile = depth_profiles.load_profile(name, ROOT)
            rows = [measure(profile, z, samples, cfg) for z in distances]
            pixels = sum(r["pixels"] for r in rows)
            pooled = float(np.sqrt(sum(r["sigma_d_px"] ** 2 * r["pixels"] for r in rows) / max(pixels, 1)))
            for r in rows:
                model, sheet = (r["distance_m"] ** 2 * sigma / r["fB"] for sigma in (pooled, profile.subpixel_sigma_px))
                ratio = r["rms_m"] / model if model > 0 else float("nan")
                failed |= not (1 / FACTOR <= ratio <= FACTOR)
                print(f"| {name} | {ambient:g} | {r['distance_m']:.1f} | {r['valid']:.3f} | {r['contrast']:.2f} "
                      f"| {r['sigma_d_px']:.3f} | {r['rms_m'] * 1e3:.2f} | {model * 1e3:.2f} | {ratio:.2f} "
                      f"| {sheet * 1e3:.2f} | {r['seconds']:.1f} |", flush=True)
            print(f"| {name} | {ambient:g} | pooled sigma_d {pooled:.3f} px (datasheet {profile.subpixel_sigma_px:g}) "
                  f"| | | | | | | | |")
    print("FAIL: a ratio outside [1/1.5, 1.5]" if failed else "all ratios within [1/1.5, 1.5]")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
