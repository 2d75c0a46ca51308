"""A calibrated camera's labels against its own geometry, and what the label supersampling costs.

Renders the same images of a calibrated preset once per ``camera.label_supersampling`` value
(interleaved image by image, so the machine's load falls on every row alike), then draws
every exported mesh of at least 400 amodal pixels with the record's ``K`` and ``dist_coeffs``
(``geometry.rasterize_silhouette``, numpy) and prints its IoU with the amodal mask; the
``pinhole`` column draws the same meshes with ``K`` alone, which is what a consumer that
ignores the distortion would see.

    python benchmarks/calibrated_camera.py                                # presets/calibrated.toml, 2 images
    python benchmarks/calibrated_camera.py --preset my_cell.toml --num 4 --factors 1,2,3
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile

import numpy as np


def mesh_ious(root: str, use_distortion: bool = True) -> np.ndarray:
    """IoU of every exported mesh (instances of >= 400 amodal px) drawn through the record's camera."""
    import trimesh

    from pipeline.core.camera.geometry import rasterize_silhouette, record_distortion
    from pipeline.core.annotation.rle import decode_rle

    out = []
    for split in ("train", "val"):
        path = os.path.join(root, "annotations", f"{split}.json")
        if not os.path.exists(path):
            continue
        with open(path) as fh:
            data = json.load(fh)
        for im in data["images"]:
            for a in (a for a in data["annotations"] if a["image_id"] == im["id"]):
                amodal = decode_rle(a["segmentation"])
                if amodal.sum() < 400:
                    continue
                mesh = trimesh.load(os.path.join(root, a["mesh_file"]), process=False, force="mesh")
                v = mesh.vertices @ np.array(a["pose"]["R_cam"]).T + np.array(a["pose"]["t_cam"])
                drawn = rasterize_silhouette(v, mesh.faces, np.array(im["K"]), im["height"], im["width"],
                                             dist=record_distortion(im) if use_distortion else None)
                out.append((drawn & amodal).sum() / max(int((drawn | amodal).sum()), 1))
    return np.array(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="presets/calibrated.toml")
    p.add_argument("--num", type=int, default=2, help="images per row")
    p.add_argument("--factors", default="1,2", help="camera.label_supersampling values, one row each")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = p.parse_args(argv)
    import bpy  # noqa: F401  (the renderer)

    from pipeline.core.config.config import apply_overrides, config_from_dict
    from pipeline.core.config.strict_toml import read_toml
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import generate_dataset

    data = apply_overrides(read_toml(args.preset, "preset"), args.set)
    base = os.path.dirname(os.path.abspath(args.preset))
    factors = [int(f) for f in args.factors.split(",")]
    cfgs = {}
    for f in factors:
        d = {s: dict(v) for s, v in data.items()}
        d.setdefault("camera", {})["label_supersampling"] = f
        d.setdefault("output", {}).update(num_train=args.num, num_val=0)
        cfgs[f] = config_from_dict(d, source=args.preset, base_dir=base)
    seconds = {f: np.zeros(2) for f in factors}  # (photoreal render, label renders) per row
    with tempfile.TemporaryDirectory() as tmp:
        jobs = plan_images(cfgs[factors[0]])
        for job in jobs:  # interleaved: image 1 at every factor, then image 2, ...
            for f in factors:
                def log(line, f=f):
                    m = re.search(r"render ([0-9.]+), masks ([0-9.]+)", str(line))
                    if m:
                        seconds[f] += [float(m.group(1)), float(m.group(2))]
                generate_dataset(cfgs[f], os.path.join(tmp, str(f)), jobs=[job], log=log)
        cam = cfgs[factors[0]].camera
        print(f"{args.preset}: {cam.calibration} ({cam.width_px}x{cam.height_px}, distortion {cam.distortion}), "
              f"{len(jobs)} images per row")
        print("| label_supersampling | render s/image | labels s/image | instances | IoU min | IoU mean | "
              "pinhole IoU min | pinhole IoU mean |")
        print("|---|---|---|---|---|---|---|---|")
        for f in factors:
            a, b = mesh_ious(os.path.join(tmp, str(f))), mesh_ious(os.path.join(tmp, str(f)), use_distortion=False)
            r, m = seconds[f] / len(jobs)
            print(f"| {f} | {r:.1f} | {m:.1f} | {len(a)} | {a.min():.3f} | {a.mean():.3f} | "
                  f"{b.min():.3f} | {b.mean():.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
