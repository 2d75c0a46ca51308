"""Write a folder of user object models in the formats robotics users bring, and optionally render it.

The folder holds, each with its own look and a known real size:

- ``parts/crate.obj`` + ``crate.mtl`` + ``crate.png``: a textured box, 12 x 8 x 6 cm, in cm;
- ``parts/bottle.glb``: a glTF bottle with a PBR base-colour texture, 7 cm wide, 20 cm tall;
- ``parts/ball.ply``: a ball with vertex colours, 6.5 cm across;
- ``bop/models_info.json`` + ``obj_000001.ply``, ``obj_000002.ply`` (+ ``.png``): a BOP model
  folder in mm: a 9 x 9 x 3 cm puck with vertex colours and a 15 x 5 x 5 cm bar with a
  texture (BOP's ``comment TextureFile`` and per-vertex ``texture_u/v``).

Non-BOP files are written in centimetres, so a preset reads them with
``mesh_units = "cm"``. Usage::

    python benchmarks/user_objects.py OUTDIR            # write the folder
    python benchmarks/user_objects.py OUTDIR --render   # and render README's example into OUTDIR/render
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np
import trimesh
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# {relative file: (sRGB colour of its look, longest side in metres)}
MODELS = {
    "parts/crate.obj": ((210, 40, 35), 0.12),
    "parts/bottle.glb": ((40, 180, 60), 0.20),
    "parts/ball.ply": ((40, 70, 220), 0.065),
    "bop/obj_000001.ply": ((230, 200, 30), 0.09),
    "bop/obj_000002.ply": ((200, 60, 200), 0.15),
}


def _checker(color, size=32) -> Image.Image:
    """A texture in one colour with a faint checker, so it reads as a texture but keeps one hue."""
    y, x = np.mgrid[0:size, 0:size]
    shade = np.where(((x // 8) + (y // 8)) % 2 == 0, 1.0, 0.85)[..., None]
    return Image.fromarray((np.asarray(color, float)[None, None] * shade).astype(np.uint8), "RGB")


def _uv_box(extents) -> trimesh.Trimesh:
    """A box with per-face texture coordinates (24 vertices, each face the whole texture)."""
    box = trimesh.creation.box(extents=extents)
    tri = box.vertices[box.faces]
    verts, faces, uv = tri.reshape(-1, 3), np.arange(len(tri) * 3).reshape(-1, 3), []
    for t in tri:
        axis = np.argmax(np.abs(np.cross(t[1] - t[0], t[2] - t[0])))
        a, b = [i for i in range(3) if i != axis]
        uv.append([(p[a] / extents[a] + 0.5, p[b] / extents[b] + 0.5) for p in t])
    return trimesh.Trimesh(verts, faces, visual=trimesh.visual.TextureVisuals(uv=np.array(uv).reshape(-1, 2)),
                           process=False)


def write_object_folder(folder: str) -> dict:
    """Write the models above into ``folder``; returns ``MODELS``."""
    os.makedirs(os.path.join(folder, "parts"), exist_ok=True)
    os.makedirs(os.path.join(folder, "bop"), exist_ok=True)
    cm, mm = 100.0, 1000.0

    crate = _uv_box(np.array([0.12, 0.08, 0.06]) * cm)
    with open(os.path.join(folder, "parts", "crate.obj"), "w") as fh:
        fh.write("mtllib crate.mtl\nusemtl crate\n")
        fh.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in crate.vertices)
        fh.writelines(f"vt {u:.6f} {v:.6f}\n" for u, v in crate.visual.uv)
        fh.writelines(f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n" for a, b, c in crate.faces)
    with open(os.path.join(folder, "parts", "crate.mtl"), "w") as fh:
        fh.write("newmtl crate\nKd 1.0 1.0 1.0\nmap_Kd crate.png\n")
    _checker(MODELS["parts/crate.obj"][0]).save(os.path.join(folder, "parts", "crate.png"))

    profile = [(0, 0), (3.5, 0), (3.5, 13), (1.4, 16.5), (1.4, 20), (0, 20)]
    bottle = trimesh.creation.revolve(np.array(profile, float), sections=32)
    # glTF is y-up: stand the bottle along +y in the file.
    bottle.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    uv = np.stack([np.arctan2(bottle.vertices[:, 2], bottle.vertices[:, 0]) / (2 * np.pi) + 0.5,
                   bottle.vertices[:, 1] / 20.0], axis=1)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=_checker(MODELS["parts/bottle.glb"][0]),
                                                   metallicFactor=0.0, roughnessFactor=0.6)
    bottle.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    bottle.export(os.path.join(folder, "parts", "bottle.glb"))

    ball = trimesh.creation.icosphere(subdivisions=3, radius=3.25)
    ball.visual.vertex_colors = np.array([*MODELS["parts/ball.ply"][0], 255], np.uint8)
    ball.export(os.path.join(folder, "parts", "ball.ply"))

    info = {}
    puck = trimesh.creation.cylinder(radius=0.045 * mm, height=0.03 * mm, sections=40)
    puck.visual.vertex_colors = np.array([*MODELS["bop/obj_000001.ply"][0], 255], np.uint8)
    puck.export(os.path.join(folder, "bop", "obj_000001.ply"))
    # BOP's textured models: per-vertex texture_u/v and a "comment TextureFile" naming the PNG.
    bar = _uv_box(np.array([0.15, 0.05, 0.05]) * mm)
    _checker(MODELS["bop/obj_000002.ply"][0]).save(os.path.join(folder, "bop", "obj_000002.png"))
    with open(os.path.join(folder, "bop", "obj_000002.ply"), "w") as fh:
        fh.write(f"ply\nformat ascii 1.0\ncomment TextureFile obj_000002.png\nelement vertex {len(bar.vertices)}\n"
                 "property float x\nproperty float y\nproperty float z\nproperty float texture_u\n"
                 f"property float texture_v\nelement face {len(bar.faces)}\nproperty list uchar int vertex_indices\n"
                 "end_header\n")
        fh.writelines(f"{x:.4f} {y:.4f} {z:.4f} {u:.6f} {v:.6f}\n" for (x, y, z), (u, v) in zip(bar.vertices, bar.visual.uv))
        fh.writelines(f"3 {a} {b} {c}\n" for a, b, c in bar.faces)
    for i, mesh in ((1, puck), (2, bar)):
        lo, size = mesh.bounds[0], mesh.extents
        info[str(i)] = {"diameter": float(np.linalg.norm(size)), "min_x": float(lo[0]), "min_y": float(lo[1]),
                        "min_z": float(lo[2]), "size_x": float(size[0]), "size_y": float(size[1]),
                        "size_z": float(size[2])}
    with open(os.path.join(folder, "bop", "models_info.json"), "w") as fh:
        json.dump(info, fh, indent=1)
    return MODELS


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder to write the models into (OUT/objects) and render into (OUT/render)")
    p.add_argument("--render", action="store_true", help="also render 1 image (640x480) with these models")
    args = p.parse_args()
    objects = os.path.join(args.out, "objects")
    write_object_folder(objects)
    for rel, (_, size) in MODELS.items():
        print(f"{rel}: longest side {size * 100:.1f} cm")
    if args.render:
        preset = os.path.join(args.out, "objects.toml")
        with open(preset, "w") as fh:
            fh.write('[objects]\nfamilies = []\nmesh_dir = "objects"\nmesh_units = "cm"\ncount = [10, 12]\n'
                     'val_fraction = 0.0\ncategories = "folder"\n[camera]\nheight_m = 0.8\n[render]\nsamples = 32\n'
                     '[output]\nnum_train = 1\nnum_val = 0\nseed = 3\n')
        return subprocess.call([sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset", preset,
                                "--out", os.path.join(args.out, "render")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
