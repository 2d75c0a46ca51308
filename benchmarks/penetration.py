"""Measure, from a finished dataset alone, how deep objects lie inside the floor and each other.

Reads only what the dataset exports: ``meshes/*.ply``, each annotation's camera-frame pose
and each image's camera. The floor is the plane z = 0 of the world (the bin floor's top
face); walls are not in the dataset, so they are not measured here. Prints the deepest
penetration per image and the worst over the dataset, and the time the check took::

    python benchmarks/penetration.py out/vita [--tolerance 0.002]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from types import SimpleNamespace

import numpy as np
import trimesh

from pipeline.core.scene.contacts import MeshProbe, find_penetrations


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset")
    p.add_argument("--tolerance", type=float, default=0.002, help="allowed depth, m (default 2 mm)")
    args = p.parse_args()
    meshes, probes = {}, {}
    # A footprint large enough to cover every object: the floor plane everywhere, no walls.
    floor_only = SimpleNamespace(inner_length=100.0, inner_width=100.0, wall_height=0.0, wall_thickness=0.0)
    worst, n_bad, n_img, seconds = 0.0, 0, 0, 0.0
    for split in ("train", "val"):
        path = os.path.join(args.dataset, "annotations", f"{split}.json")
        if not os.path.isfile(path):
            continue
        with open(path) as fh:
            data = json.load(fh)
        by_image = {}
        for a in data["annotations"]:
            by_image.setdefault(a["image_id"], []).append(a)
        for im in data["images"]:
            R_wc, c = np.array(im["cam_R_world_from_cam"]), np.array(im["cam_position"])
            objects, local = {}, {}
            for a in by_image.get(im["id"], []):
                if a["mesh_file"] not in meshes:
                    meshes[a["mesh_file"]] = trimesh.load(os.path.join(args.dataset, a["mesh_file"]),
                                                          process=False, force="mesh")
                    probes[a["mesh_file"]] = MeshProbe(meshes[a["mesh_file"]])
                pose = np.eye(4)
                pose[:3, :3] = R_wc @ np.array(a["pose"]["R_cam"])
                pose[:3, 3] = R_wc @ np.array(a["pose"]["t_cam"]) + c
                objects[a["pass_index"]] = (meshes[a["mesh_file"]], pose)
                local[a["pass_index"]] = probes[a["mesh_file"]]
            t = time.perf_counter()
            found = find_penetrations(objects, floor_only, args.tolerance, local)
            seconds += time.perf_counter() - t
            n_img += 1
            deepest = max((f.depth_m for f in found), default=0.0)
            worst = max(worst, deepest)
            n_bad += bool(found)
            print(f"{split} image {im['id']:06d}: {len(objects)} objects, "
                  + (f"{len(found)} over {args.tolerance * 1000:.1f} mm, deepest {deepest * 1000:.1f} mm "
                     f"({found[0].pass_index} in {found[0].other})" if found else "none too deep"))
    print(f"{n_img} images: {n_bad} with an object over {args.tolerance * 1000:.1f} mm deep, worst "
          f"{worst * 1000:.2f} mm; the check took {seconds / max(n_img, 1):.2f} s per image")
    return 1 if n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
