"""Measure how a built scene shades: its Normal pass against the geometry's own face normals.

Builds the quick preset's first scene through ``build_scene`` with two objects placed by
hand (a can lying on its side, a box turned 30 degrees, both on the bin floor, no physics),
renders 1 sample through each pixel's centre with the Normal and Object Index passes, and
reports per pixel group how far the shading normal lies from the nearest face normal of the
mesh it hit (world space, degrees). Flat faces must read ~0; a smooth-shaded can side reads
normals between its facets'.

Runs with the bpy module (``measure()``) and inside a Blender program:

    blender -b --python tests/shading_probe.py -- RESULT.json
"""

import dataclasses
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _quaternion(axis, angle_rad) -> tuple:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return (float(np.cos(angle_rad / 2)), *map(float, np.sin(angle_rad / 2) * axis))


def _world_face_normals(ob) -> np.ndarray:
    """(F, 3) unit face normals of ``ob``'s mesh in world space, from its vertices (not Blender's)."""
    from pipeline.core.scene.shading import face_normals

    me = ob.data
    v = np.empty(len(me.vertices) * 3, np.float64)
    me.vertices.foreach_get("co", v)
    f = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", f)
    m = np.array(ob.matrix_world)
    n = face_normals(v.reshape(-1, 3) @ m[:3, :3].T, f.reshape(-1, 3))
    return n[np.linalg.norm(n, axis=1) > 0.5]


def _angle_to_nearest(normals: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Degrees from each of (N, 3) ``normals`` to the nearest of (M, 3) ``candidates``."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((n @ candidates.T).max(axis=1), -1.0, 1.0)))


def build(width: int = 160, height: int = 120):
    """The probe scene in the current Blender scene. Returns (config, BuiltScene, can key, box key)."""
    import bpy

    from pipeline.blender.scene import build_scene
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.materials import sample_material
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries

    bpy.ops.wm.read_factory_settings(use_empty=True)
    cfg = load_preset(os.path.join(ROOT, "presets", "quick.toml")).replace(
        objects={"families": ["can", "box"], "count": [2, 2]}, camera={"width_px": width, "height_px": height,
                                                                       "tilt_jitter_deg": 0.0, "xy_jitter_m": 0.0})
    job = plan_images(cfg)[0]
    library = load_libraries(cfg)[job.split]
    spec = sample_scene(cfg, library, job.image_id, job.split, job.seed)
    can = next(a for a in library if a.family == "can")
    box = next(a for a in library if a.family == "box")
    template = spec.objects[0]
    r_can = float(np.abs(can.mesh.vertices[:, :2]).max())
    half_box = float(-box.mesh.vertices[:, 2].min())
    lying = _quaternion([1, 0, 0], np.pi / 2)  # the can's axis along world y: its side faces the camera
    rng = np.random.default_rng(5)
    objects = (dataclasses.replace(template, pass_index=1, asset=can, material=sample_material(can, rng),
                                   position=(-0.06, 0.0, r_can), quaternion=lying),
               dataclasses.replace(template, pass_index=2, asset=box, material=sample_material(box, rng),
                                   position=(0.08, 0.02, half_box), quaternion=_quaternion([0, 0, 1], np.radians(30))))
    spec = dataclasses.replace(spec, objects=objects)
    built = build_scene(spec, bpy.context.scene, sharp_edge_deg=cfg.render.sharp_edge_deg)
    return cfg, built, 1, 2


def measure(width: int = 160, height: int = 120) -> dict:
    """Degrees between the Normal pass and the nearest geometric face normal, per pixel group."""
    import tempfile

    from pipeline.blender.cycles import Sampling, configure_photoreal
    from pipeline.blender.render_result import render_to_arrays

    cfg, built, can, box = build(width, height)
    scene = built.scene
    configure_photoreal(scene, cfg.render, Sampling(1))
    scene.render.filter_size = 0.01  # one ray through each pixel's centre: one face per pixel
    scene.view_layers[0].use_pass_normal = True
    with tempfile.TemporaryDirectory() as tmp:
        ch, _ = render_to_arrays(scene, tmp, "normals")
    normal = np.stack([ch[f"Normal.{c}"] for c in "XYZ"], axis=-1).reshape(-1, 3)
    index = np.rint(ch["Object Index.X"]).astype(int).ravel()
    hit = np.linalg.norm(normal, axis=1) > 0.5  # the world behind has no normal
    statics = np.concatenate([_world_face_normals(ob) for ob in built.statics])
    out = {"blender": ".".join(map(str, __import__("bpy").app.version))}
    groups = {"statics": (index == 0) & hit, "box": index == box, "can": index == can}
    faces = {"statics": statics, "box": _world_face_normals(built.objects[box]),
             "can": _world_face_normals(built.objects[can])}
    for name, sel in groups.items():
        err = _angle_to_nearest(normal[sel], faces[name])
        out[name] = {"pixels": int(sel.sum()), "max_deg": float(err.max(initial=0.0)),
                     "p50_deg": float(np.median(err)) if len(err) else 0.0}
    # Walls and floor apart: a vertical face's normal is horizontal.
    n = normal[groups["statics"]]
    out["statics"]["wall_pixels"] = int((np.abs(n[:, 2]) < 0.1).sum())
    out["statics"]["floor_pixels"] = int((n[:, 2] > 0.99).sum())
    # The can's side: its pixels whose normal is near-perpendicular to the can's axis (world y).
    side = groups["can"] & (np.abs(normal[:, 1]) < 0.2)
    err = _angle_to_nearest(normal[side], faces["can"])
    out["can_side"] = {"pixels": int(side.sum()), "between_facets": float((err > 0.5).mean()) if len(err) else 0.0,
                       "facet_step_deg": 360.0 / 40}
    return out


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from pipeline.render import find_dependencies

    find_dependencies()
    result = measure()
    with open(sys.argv[sys.argv.index("--") + 1], "w") as fh:
        json.dump(result, fh)
