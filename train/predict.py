"""Predict amodal masks for visible masks and write COCO results JSON.

    python -m train.predict --checkpoint runs/a/last.pt --data DIR --split val --out results.json
    python -m train.predict --checkpoint ckpt.pt --ann val.json --detections dets.json --out results.json

Visible masks come from the annotation file's ``visible_mask`` entries, or from any detector's
COCO results file (``--detections``: ``image_id``, ``segmentation`` RLE or polygons, ``score``,
``category_id``). Each result holds the amodal mask as ``segmentation`` (compressed RLE with
string counts, loadable by ``COCO.loadRes``), plus ``visible_mask`` and ``occluded_mask``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from pipeline.core.fileio import atomic_write
from pipeline.core.runner import ArgumentParser, check_output_file, run

from .cli import annotation_source, check_at_least, check_model_files
from .data import load_annotations, read_rgb
from .data.rle import decode_mask, encode_mask, mask_bbox, to_rle
from .errors import InputError, MissingInput
from .predictor import Predictor


def read_detections(path: Path, images: dict) -> dict[int, list[dict]]:
    """Detector results grouped by image id, each with a decoded ``visible`` (H, W) bool mask."""
    if not path.is_file():
        raise MissingInput(f"detections file not found: {path}")
    try:
        dets = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a JSON results file ({e})") from None
    if not isinstance(dets, list):
        raise InputError(f"{path}: expected a COCO results list")
    out: dict[int, list[dict]] = defaultdict(list)
    for n, d in enumerate(dets):
        im = images.get(int(d.get("image_id", -1)))
        if im is None or "segmentation" not in d:
            raise InputError(f"{path}: detection {n} has no known image_id or no segmentation")
        vis = decode_mask(to_rle(d["segmentation"], im.height, im.width))
        if vis.any():
            out[im.id].append({"visible": vis, "category_id": int(d.get("category_id", 1)),
                               "score": float(d.get("score", 1.0)), "source": n})
    return out


def main(argv=None) -> list[dict]:
    p = ArgumentParser(prog="python -m train.predict", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="trainer checkpoint (.pt) or exported model (.onnx)")
    p.add_argument("--data", help="dataset folder with annotations/<split>.json")
    p.add_argument("--split", default="val")
    p.add_argument("--ann", help="annotation file giving the images (and visible masks)")
    p.add_argument("--images", help="image folder for --ann (default: the file's folder)")
    p.add_argument("--format", default="auto")
    p.add_argument("--detections", help="COCO results JSON of visible masks from a detector")
    p.add_argument("--out", required=True, help="results JSON to write")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--backend", default="auto", choices=("auto", "eager", "compile", "onnxruntime"),
                   help="auto: onnxruntime for a .onnx file, else PyTorch eager")
    a = p.parse_args(argv)
    check_model_files(a.checkpoint)
    check_output_file(a.out, "--out")
    check_at_least(a.batch_size, 1, "--batch-size")
    ann, images = annotation_source(a)
    data = load_annotations(ann, images, a.format)
    data.check_images()  # a missing, undecodable or resized picture is named before any prediction
    if a.detections:
        groups = read_detections(Path(a.detections), data.images)
    else:
        groups = defaultdict(list)
        for i, inst in enumerate(data.instances):
            groups[inst.image_id].append({"visible": data.masks(i)[1], "category_id": inst.category_id,
                                          "score": 1.0, "source": inst.ann_id})
    predictor = Predictor.load(a.checkpoint, a.device, a.batch_size, a.backend)
    results = []
    for n, image_id in enumerate(sorted(groups)):
        items = groups[image_id]
        pred = predictor.predict(read_rgb(data.images[image_id].path), np.stack([d["visible"] for d in items]))
        for k, d in enumerate(items):
            results.append({
                "image_id": image_id,
                "category_id": d["category_id"],
                "segmentation": encode_mask(pred.amodal[k]),
                "bbox": mask_bbox(pred.amodal[k]),
                "score": round(d["score"] * float(pred.scores[k]), 6),
                "visible_mask": encode_mask(d["visible"]),
                "occluded_mask": encode_mask(pred.occluded[k]),
                "source_id": d["source"],
            })
        if (n + 1) % 50 == 0:
            print(f"  {n + 1}/{len(groups)} images", file=sys.stderr, flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(a.out, json.dumps(results).encode())
    print(f"wrote {len(results)} results for {len(groups)} images to {a.out}")
    return results


def cli(argv=None) -> int:
    """The command, for ``python -m`` and its entry point; returns the runner's exit code."""
    return run(main, argv, what="predicting")


if __name__ == "__main__":
    raise SystemExit(cli())
