"""True colour: does the stored image reproduce an object's own colour, and how much of it clips?

Lays a flat 24-patch colour chart (the ColorChecker's 2005 sRGB values) on the bin floor
under random draws of the preset's lights (HDRI, its strength and turn, area lights, their
power and colour temperature, camera pose), next to two user meshes that carry their own
look: a glTF slab whose PBR base colour is (255, 140, 0), and an OBJ slab with a uniform
texture (200, 40, 40). Each draw renders once with the preset's sampling (scene-linear);
each candidate colour management (``--candidate``: view transform, look, exposure) turns
that light into the 8-bit sRGB image the dataset would store. On each image a white balance
and one gain (three channel gains, least squares in linear light) are fitted on the chart's
six neutral patches, as a camera pipeline would; then every patch's and slab top's mean
colour is compared with its own colour by CIEDE2000 (Sharma, Wu and Dalal 2005, in numpy).
Clipping is measured on default-preset scenes (objects dropped in the bin): the share of
object pixels with a channel at 255, per image; the median image counts.

    python benchmarks/colour.py                         # 10 draws, 6 scenes, 320x240
    python benchmarks/colour.py --draws 2 --scenes 1 --set camera.width_px=96 --set camera.height_px=72

Targets (issue 24): the preset's colour management reproduces the chart with a median
CIEDE2000 of at most 5 and a maximum of at most 12 over all draws and patches, the user
meshes' colours within the same bounds, and the median image clips at most 1 % of its
object pixels. Exit code 1 when the preset misses any of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import runpy
import statistics
import sys
import tempfile
from pathlib import Path

if __name__ == "__main__":  # also run inside a Blender program, where the package is not installed
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "pipeline" / "render.py"))["find_dependencies"]()

import numpy as np  # noqa: E402

TARGET_MEDIAN_DE, TARGET_MAX_DE, TARGET_CLIPPED = 5.0, 12.0, 0.01

# The ColorChecker's 24 patches, 2005 sRGB values (8-bit), row by row from dark skin.
CHART_SRGB = (
    ("dark skin", (115, 82, 68)), ("light skin", (194, 150, 130)), ("blue sky", (98, 122, 157)),
    ("foliage", (87, 108, 67)), ("blue flower", (133, 128, 177)), ("bluish green", (103, 189, 170)),
    ("orange", (214, 126, 44)), ("purplish blue", (80, 91, 166)), ("moderate red", (193, 90, 99)),
    ("purple", (94, 60, 108)), ("yellow green", (157, 188, 64)), ("orange yellow", (224, 163, 46)),
    ("blue", (56, 61, 150)), ("green", (70, 148, 73)), ("red", (175, 54, 60)),
    ("yellow", (231, 199, 31)), ("magenta", (187, 86, 149)), ("cyan", (8, 133, 161)),
    ("white 9.5", (243, 243, 242)), ("neutral 8", (200, 200, 200)), ("neutral 6.5", (160, 160, 160)),
    ("neutral 5", (122, 122, 121)), ("neutral 3.5", (85, 85, 85)), ("black 2", (52, 52, 52)),
)
NEUTRALS = slice(18, 24)
USER_SRGB = {"orange": (255, 140, 0), "texture": (200, 40, 40)}

# View transform, look, exposure: the candidates compared by default.
CANDIDATES = (("standard", "none", 0.0), ("standard", "none", -0.5), ("standard", "none", -1.0),
              ("standard", "none", -1.5), ("agx", "none", 0.0), ("agx", "none", 0.5), ("agx", "punchy", 0.0),
              ("filmic", "none", 0.0), ("khronos_pbr_neutral", "none", 0.0))


def srgb_to_linear(c) -> np.ndarray:
    """sRGB values 0-1 to linear light (IEC 61966-2-1)."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


_SRGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                         [0.0193339, 0.1191920, 0.9503041]])
_D65 = _SRGB_TO_XYZ.sum(axis=1)


def linear_to_lab(rgb) -> np.ndarray:
    """(..., 3) linear sRGB to CIELAB under D65."""
    xyz = np.asarray(rgb, np.float64) @ _SRGB_TO_XYZ.T / _D65
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def ciede2000(lab1, lab2) -> np.ndarray:
    """CIEDE2000 colour difference of (..., 3) CIELAB arrays (Sharma, Wu and Dalal 2005, kL = kC = kH = 1)."""
    L1, a1, b1 = np.moveaxis(np.asarray(lab1, np.float64), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab2, np.float64), -1, 0)
    c_mean = 0.5 * (np.hypot(a1, b1) + np.hypot(a2, b2))
    g = 0.5 * (1 - np.sqrt(c_mean ** 7 / (c_mean ** 7 + 25.0 ** 7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.where((a1p == 0) & (b1 == 0), 0.0, np.degrees(np.arctan2(b1, a1p)) % 360)
    h2p = np.where((a2p == 0) & (b2 == 0), 0.0, np.degrees(np.arctan2(b2, a2p)) % 360)
    dl, dc = L2 - L1, c2p - c1p
    dh = h2p - h1p
    # Hues exactly opposite (180 degrees apart) are a boundary the formula resolves one way;
    # floating point may land a hair past it: compare with a tolerance.
    eps = 1e-9
    dh = np.where(c1p * c2p == 0, 0.0, np.where(dh > 180 + eps, dh - 360, np.where(dh < -180 - eps, dh + 360, dh)))
    dH = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2))
    l_mean, cp_mean = 0.5 * (L1 + L2), 0.5 * (c1p + c2p)
    h_sum = h1p + h2p
    h_mean = np.where(c1p * c2p == 0, h_sum,
                      np.where(np.abs(h1p - h2p) <= 180 + eps, 0.5 * h_sum,
                               np.where(h_sum < 360, 0.5 * (h_sum + 360), 0.5 * (h_sum - 360))))
    t = (1 - 0.17 * np.cos(np.radians(h_mean - 30)) + 0.24 * np.cos(np.radians(2 * h_mean))
         + 0.32 * np.cos(np.radians(3 * h_mean + 6)) - 0.20 * np.cos(np.radians(4 * h_mean - 63)))
    d_theta = 30 * np.exp(-(((h_mean - 275) / 25) ** 2))
    rc = 2 * np.sqrt(cp_mean ** 7 / (cp_mean ** 7 + 25.0 ** 7))
    sl = 1 + 0.015 * (l_mean - 50) ** 2 / np.sqrt(20 + (l_mean - 50) ** 2)
    sc, sh = 1 + 0.045 * cp_mean, 1 + 0.015 * cp_mean * t
    rt = -np.sin(np.radians(2 * d_theta)) * rc
    return np.sqrt((dl / sl) ** 2 + (dc / sc) ** 2 + (dH / sh) ** 2 + rt * (dc / sc) * (dH / sh))


def fit_gains(measured, reference) -> np.ndarray:
    """(3,) per-channel gains (a white balance and one gain) that bring (N, 3) linear ``measured``
    closest to ``reference`` in least squares."""
    m, r = np.asarray(measured, np.float64), np.asarray(reference, np.float64)
    return (m * r).sum(0) / np.maximum((m * m).sum(0), 1e-12)


def colour_errors(measured_srgb8, reference_srgb8, neutrals=NEUTRALS, extra=None) -> tuple:
    """CIEDE2000 of each patch after gains fitted on ``neutrals``.

    Args:
        measured_srgb8: (N, 3) mean displayed colours (0-255, means of linear-decoded pixels
            re-encoded), as the stored image shows them.
        reference_srgb8: (N, 3) the patches' own sRGB colours.
        extra: optional (M, 3) further measured colours, corrected with the same gains.
    Returns:
        (N,) errors, and the (M,) errors of ``extra`` against its reference if given as
        (measured, reference), else None.
    """
    lin = srgb_to_linear(np.asarray(measured_srgb8) / 255.0)
    ref = srgb_to_linear(np.asarray(reference_srgb8) / 255.0)
    g = fit_gains(lin[neutrals], ref[neutrals])
    err = ciede2000(linear_to_lab(np.clip(lin * g, 0, 1)), linear_to_lab(ref))
    more = None
    if extra is not None:
        m, r = extra
        more = ciede2000(linear_to_lab(np.clip(srgb_to_linear(np.asarray(m) / 255.0) * g, 0, 1)),
                         linear_to_lab(srgb_to_linear(np.asarray(r) / 255.0)))
    return err, more


def _write_user_meshes(folder: str) -> None:
    """Two 8 x 5 x 1 cm slabs with their own looks: a glTF whose PBR base colour factor is
    (255, 140, 0) in sRGB (the factor is linear, as glTF says), and an OBJ + MTL with a uniform
    PNG texture (sRGB, as textures are)."""
    import trimesh
    from PIL import Image

    os.makedirs(folder, exist_ok=True)
    slab = trimesh.creation.box(extents=(0.08, 0.01, 0.05))  # glTF is y up: 1 cm thick once turned z up
    factor = [*srgb_to_linear(np.array(USER_SRGB["orange"]) / 255.0), 1.0]
    slab.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=factor, metallicFactor=0.0, roughnessFactor=0.6))
    slab.export(os.path.join(folder, "orange.glb"))
    x, y, z = 0.04, 0.025, 0.005
    corners = [(sx * x, sy * y, sz * z) for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    uv = [(0, 0), (1, 0), (1, 1), (0, 1)]
    lines = ["mtllib texture.mtl", *(f"v {a:.4f} {b:.4f} {c:.4f}" for a, b, c in corners),
             *(f"vt {u} {v}" for u, v in uv), "usemtl texture"]
    lines += ["f " + " ".join(f"{i + 1}/{k + 1}" for k, i in enumerate(q)) for q in quads]
    Path(folder, "texture.obj").write_text("\n".join(lines) + "\n")
    Image.new("RGB", (8, 8), USER_SRGB["texture"]).save(os.path.join(folder, "texture.png"))
    Path(folder, "texture.mtl").write_text("newmtl texture\nKd 1 1 1\nmap_Kd texture.png\n")


def _chart(built, centre=(0.0, -0.02), size=0.04, gap=0.006) -> dict:
    """24 flat matte patches on the bin floor, pass indices 101..124; returns {pass index: patch number}."""
    import bpy

    half = size / 2
    out = {}
    for i, (name, colour) in enumerate(CHART_SRGB):
        row, col = divmod(i, 6)
        cx = centre[0] + (col - 2.5) * (size + gap)
        cy = centre[1] + (1.5 - row) * (size + gap)
        me = bpy.data.meshes.new(f"chart_{i}")
        me.from_pydata([(cx - half, cy - half, 0.0005), (cx + half, cy - half, 0.0005),
                        (cx + half, cy + half, 0.0005), (cx - half, cy + half, 0.0005)], [], [(0, 1, 2, 3)])
        me.polygons.foreach_set("use_smooth", [False])
        mat = bpy.data.materials.new(f"chart_{i}")
        if bpy.app.version < (5, 0, 0):
            mat.use_nodes = True
        bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
        bsdf.inputs["Base Color"].default_value = (*srgb_to_linear(np.array(colour) / 255.0), 1.0)
        bsdf.inputs["Roughness"].default_value = 0.9  # a chart is matte
        bsdf.inputs["Metallic"].default_value = 0.0
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"chart_{i}", me)
        built.collection.objects.link(ob)
        ob.pass_index = 101 + i
        out[101 + i] = i
    return out


def _inner_mean(linear_display: np.ndarray, mask: np.ndarray, erode: int = 1) -> np.ndarray | None:
    """Mean colour of ``mask``'s pixels at least ``erode`` px from its edge, or None if none are."""
    inner = mask.copy()
    for _ in range(erode):
        inner[1:-1, 1:-1] &= inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
        inner[[0, -1], :] = False
        inner[:, [0, -1]] = False
    if inner.sum() < 2:
        return None
    return linear_display[inner].mean(axis=0)


def _render_linear(built, render_cfg):
    """(linear (H, W, 3) float32, Object Index (H, W) int) of one photoreal render."""
    from pipeline.blender.cycles import configure_photoreal
    from pipeline.blender.render_result import render_to_arrays

    configure_photoreal(built.scene, render_cfg)
    with tempfile.TemporaryDirectory() as tmp:
        ch, _ = render_to_arrays(built.scene, tmp, "colour")
    linear = np.stack([ch[f"Combined.{c}"] for c in "RGB"], axis=-1).astype(np.float32)
    return linear, np.rint(ch["Object Index.X"]).astype(np.int32)


def _shown(scene, render_cfg, candidate, linear) -> np.ndarray:
    """The 8-bit image ``candidate`` (view transform, look, exposure) stores for ``linear``."""
    from benchmarks.render_quality import display_rgb
    from pipeline.blender.colour import configure_colour

    view, look, exposure = candidate
    configure_colour(scene, dataclasses.replace(render_cfg, view_transform=view, look=look, exposure=exposure))
    return display_rgb(scene, linear)


def chart_draws(cfg, draws: int, candidates, mesh_dir: str) -> dict:
    """Per candidate: chart errors (draws, 24) and user-mesh errors (draws, 2)."""
    import bpy

    from pipeline.blender.scene import build_scene
    from pipeline.core.scene.materials import own_look
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries

    ucfg = cfg.replace(objects={"mesh_dir": mesh_dir, "families": [], "count": [2, 2], "val_fraction": 0.0,
                                "mesh_units": "m"})
    library = load_libraries(ucfg)["train"]
    users = {os.path.basename(a.source).split(".")[0]: a for a in library}
    out = {c: {"chart": [], "user": []} for c in candidates}
    for n, job in enumerate(plan_images(cfg.replace(output={"num_train": draws, "num_val": 0}))):
        spec = sample_scene(ucfg, library, job.image_id, job.split, job.seed)
        objects = tuple(dataclasses.replace(spec.objects[0], pass_index=k + 1, asset=users[name],
                                            material=own_look(users[name].look), position=(x, 0.115, 0.005),
                                            quaternion=(1.0, 0.0, 0.0, 0.0))
                        for k, (name, x) in enumerate((("orange", -0.06), ("texture", 0.06))))
        built = build_scene(dataclasses.replace(spec, objects=objects), bpy.context.scene,
                            world_map_px=cfg.render.world_map_px, sharp_edge_deg=cfg.render.sharp_edge_deg)
        patches = _chart(built)
        linear, ids = _render_linear(built, cfg.render)
        for cand in candidates:
            shown = _shown(built.scene, cfg.render, cand, linear)
            decoded = srgb_to_linear(shown / 255.0)
            means = {k: _inner_mean(decoded, ids == k) for k in (*patches, 1, 2)}
            if any(v is None for v in means.values()):
                raise SystemExit(f"error: draw {n + 1}: a patch or slab is not in view; see --set camera.*")
            chart = 255 * linear_to_srgb(np.array([means[101 + i] for i in range(24)]))
            user = 255 * linear_to_srgb(np.array([means[1], means[2]]))
            err, more = colour_errors(chart, [c for _, c in CHART_SRGB],
                                      extra=(user, [USER_SRGB["orange"], USER_SRGB["texture"]]))
            out[cand]["chart"].append(err)
            out[cand]["user"].append(more)
        print(f"  draw {n + 1}: HDRI {spec.lighting.hdri or 'grey'}, {len(spec.lighting.area_lights)} area lights; "
              f"chart median/max, orange, texture: " + ", ".join(
                  f"{_label(c)} {np.median(out[c]['chart'][-1]):.1f}/{np.max(out[c]['chart'][-1]):.1f}, "
                  f"{out[c]['user'][-1][0]:.1f}, {out[c]['user'][-1][1]:.1f}" for c in candidates), flush=True)
    return out


def clipping(cfg, scenes: int, candidates) -> dict:
    """Per candidate: each default scene's share of object pixels with a channel at 255."""
    import bpy

    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import build_and_drop, load_libraries

    libraries = load_libraries(cfg)
    out = {c: [] for c in candidates}
    for job in plan_images(cfg.replace(output={"num_train": scenes, "num_val": 0})):
        _, built, _ = build_and_drop(cfg, libraries, job, bpy.context.scene)
        linear, ids = _render_linear(built, cfg.render)
        objects = ids > 0
        for cand in candidates:
            shown = _shown(built.scene, cfg.render, cand, linear)
            out[cand].append(float((shown[objects] == 255).any(axis=1).mean()) if objects.any() else 0.0)
        print(f"  scene {job.image_id}: clipped object pixels " + ", ".join(
            f"{_label(c)} {100 * out[c][-1]:.2f} %" for c in candidates), flush=True)
    return out


def _label(c) -> str:
    view, look, exposure = c
    return f"{view}{'' if look == 'none' else ' ' + look}{'' if exposure == 0 else f' {exposure:+g}'}"


def parse_candidate(text: str) -> tuple:
    """'VIEW[,LOOK[,EXPOSURE]]' -> (view, look, exposure)."""
    parts = [p.strip() for p in text.split(",")]
    try:
        return parts[0], parts[1] if len(parts) > 1 else "none", float(parts[2]) if len(parts) > 2 else 0.0
    except ValueError:
        raise SystemExit(f"error: --candidate {text!r}: expected VIEW[,LOOK[,EXPOSURE]]") from None


def verdicts(chart: dict, clipped: dict) -> dict:
    """Per candidate: (chart median, chart max, user median, user max, median clipped share, met)."""
    out = {}
    for c in chart:
        e = np.concatenate(chart[c]["chart"])
        u = np.concatenate(chart[c]["user"])
        clip = statistics.median(clipped[c]) if clipped.get(c) else 0.0
        met = (np.median(e) <= TARGET_MEDIAN_DE and e.max() <= TARGET_MAX_DE and np.median(u) <= TARGET_MEDIAN_DE
               and u.max() <= TARGET_MAX_DE and clip <= TARGET_CLIPPED)
        out[c] = (float(np.median(e)), float(e.max()), float(np.median(u)), float(u.max()), clip, bool(met))
    return out


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p, set_help="override one preset value (with no --set: camera.width_px=320 and "
                                     "camera.height_px=240)")
    p.add_argument("--draws", type=int, default=10, help="random light draws under the chart (default 10)")
    p.add_argument("--scenes", type=int, default=6, help="default scenes the clipping is measured on (default 6)")
    p.add_argument("--candidate", action="append", default=[], metavar="VIEW[,LOOK[,EXPOSURE]]",
                   help="a colour management to compare (default: Standard, AgX, Filmic, Khronos PBR Neutral and "
                        "exposures of Standard and AgX)")
    if argv is None and "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1:]
    args = p.parse_args(argv)
    argv_sets = args.set or ["camera.width_px=320", "camera.height_px=240"]

    import bpy

    from benchmarks.render_cost import load_config

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    try:
        cfg = load_config(args.preset, argv_sets, None)
    except Exception as exc:
        raise SystemExit(f"error: {exc}")
    r = cfg.render
    preset = (r.view_transform, r.look, r.exposure)
    candidates = [parse_candidate(t) for t in args.candidate] or list(CANDIDATES)
    if preset not in candidates:
        candidates.insert(0, preset)
    c = cfg.camera
    print(f"Blender {bpy.app.version_string}; {args.draws} light draws of {args.preset} under the chart, "
          f"{args.scenes} scenes for clipping, {c.width_px}x{c.height_px}, {r.samples} samples", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        _write_user_meshes(tmp)
        chart = chart_draws(cfg, args.draws, candidates, tmp)
    clipped = clipping(cfg, args.scenes, candidates) if args.scenes else {}
    table = verdicts(chart, clipped)
    print()
    print("| colour management | chart CIEDE2000 median | chart max | user meshes median | user meshes max | "
          "clipped object pixels, median image | met |")
    print("|---|---|---|---|---|---|---|")
    for cand, (med, mx, umed, umx, clip, met) in table.items():
        tag = " (the preset)" if cand == preset else ""
        print(f"| {_label(cand)}{tag} | {med:.2f} | {mx:.2f} | {umed:.2f} | {umx:.2f} | {100 * clip:.2f} % | "
              f"{'yes' if met else 'no'} |")
    med, mx, umed, umx, clip, met = table[preset]
    print(f"  {'met' if met else 'MISSED'}: the preset ({_label(preset)}) reproduces the chart at a median CIEDE2000 "
          f"of {med:.2f} (target <= {TARGET_MEDIAN_DE:g}), max {mx:.2f} (<= {TARGET_MAX_DE:g}); the user meshes' "
          f"own colours at {umed:.2f} / {umx:.2f}; the median image clips {100 * clip:.2f} % of its object pixels "
          f"(<= {100 * TARGET_CLIPPED:g} %)")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
