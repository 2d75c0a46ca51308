"""Predict amodal masks for visible masks and write COCO results JSON.

    python -m train.predict --checkpoint runs/a/last.pt --data DIR --split val --out results.json
    python -m train.predict --checkpoint model.onnx --ann images.json --visible segmenter.json --out amodal.json
    python -m train.predict --checkpoint model.onnx --ann images.json --yolo runs/segment/predict/labels --out amodal.json

The images are those of ``--ann`` (or ``--data DIR --split NAME``): a COCO file whose
``images`` entries give ``id``, ``file_name`` (relative to ``--images``), ``width`` and
``height``. The visible masks come from its own ``visible_mask`` entries, or from a segmenter:

- ``--visible FILE``: a COCO results file, a list of ``{"image_id", "segmentation", "score",
  "category_id"}`` with the segmentation an RLE (compressed or not) or polygons (a COCO file
  with an ``annotations`` list is read the same way). A string ``image_id`` names the image by
  its file name's stem, as Ultralytics' ``predictions.json`` does for non-numeric names.
- ``--yolo DIR``: Ultralytics YOLO segmentation predictions saved as text (``save_txt=True``):
  ``DIR/<image stem>.txt``, one line per instance, ``class x1 y1 x2 y2 ... [confidence]`` with
  coordinates divided by the image width and height (the confidence is there with
  ``save_conf=True``, else 1). Class k is the k-th category of ``--ann`` by id, as
  ``pipeline.convert --to yolo-seg`` numbers them (k + 1 when the file lists no categories).

``--score-threshold`` drops detections scoring below it. Scores are confidences in [0, 1].
Every entry is checked before any prediction runs; one that cannot be used (a score outside
[0, 1] among them) is refused (exit 2) naming the file and the entry.

The output is a COCO results list, one result per detection kept (per visible mask): its
``image_id`` and ``category_id``; ``segmentation`` = the amodal mask (compressed RLE, string
counts; ``COCO.loadRes`` reads the list), ``bbox``, ``score`` (the detection's score times the
mean amodal probability inside the mask), ``visible_mask`` (the input mask), ``occluded_mask``,
and ``source_id``: the annotation id, the entry's index in the results file, or
``"<stem>.txt:<line>"`` for YOLO input.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from pipeline.core.annotation.rle import decode_checked, polygons_to_rle
from pipeline.core.base.fileio import atomic_write, read_json
from pipeline.core.base.runner import ArgumentParser, check_output_file, command

from .cli import annotation_source, check_at_least, check_model_files
from .data import load_annotations, read_rgb
from .data.depth import image_depth_m
from .data.formats import ImageInfo, check_depth_files, check_image_files, depth_entries
from .data.picture import check_entry_size
from .data.rle import decode_mask, encode_mask, mask_bbox
from .device import resolve_device
from .errors import InputError, MissingInput
from .predictor import Predictor


def read_image_list(ann_file: Path, image_root: Path) -> tuple[dict[int, ImageInfo], list[int]]:
    """The images of a COCO file (its ``annotations``, if any, are not read), and its category
    ids in id order.

    Raises:
        MissingInput: naming a missing file or image folder.
        InputError: naming the file and the entry that is not a usable image entry.
    """
    if not ann_file.is_file():
        raise MissingInput(f"annotation file not found: {ann_file}")
    if not image_root.is_dir():
        raise MissingInput(f"image folder not found: {image_root}")
    try:
        data = read_json(str(ann_file))
    except ValueError as e:  # read_json names the file
        raise InputError(str(e)) from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise InputError(f"{ann_file}: not a COCO file (an object with an 'images' list)")
    images: dict[int, ImageInfo] = {}
    for n, im in enumerate(data["images"]):
        ok = isinstance(im, dict) and isinstance(im.get("file_name"), str) and all(
            type(im.get(k)) is int for k in ("id", "width", "height"))
        if not ok or im["width"] < 1 or im["height"] < 1:
            raise InputError(f"{ann_file}: images[{n}] needs an integer id, a file_name and positive integer "
                             f"width and height (got {im!r:.120})")
        check_entry_size(im["width"], im["height"], f"{ann_file}: images[{n}] (image {im['id']})")
        if im["id"] in images:
            raise InputError(f"{ann_file}: images[{n}]: image id {im['id']} appears twice")
        images[im["id"]] = ImageInfo(im["id"], image_root / im["file_name"], im["height"], im["width"],
                                     **depth_entries(im, image_root, f"{ann_file}: images[{n}]"))
    cats = data.get("categories") or []
    if not isinstance(cats, list) or not all(isinstance(c, dict) and type(c.get("id")) is int for c in cats):
        raise InputError(f"{ann_file}: 'categories' must be a list of objects with an integer id")
    return images, sorted({c["id"] for c in cats})


def is_results_list(path) -> bool:
    """Whether ``path`` is a JSON list, as this command's COCO results files are (it may replace one)."""
    with open(path, "rb") as fh:
        return fh.read(4096).lstrip().startswith(b"[")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _stems(images: dict[int, ImageInfo]) -> dict[str, ImageInfo]:
    """Images by file-name stem; a stem that two images share cannot name one of them."""
    by_stem: dict[str, ImageInfo] = {}
    shared = set()
    for im in images.values():
        if im.path.stem in by_stem:
            shared.add(im.path.stem)
        by_stem[im.path.stem] = im
    for stem in shared:
        by_stem.pop(stem)
    return by_stem


def visible_mask(segm, im: ImageInfo) -> tuple[np.ndarray | None, str]:
    """Decode a results entry's segmentation (RLE or polygons) for image ``im``: (mask, "") or (None, why)."""
    if isinstance(segm, dict):
        return decode_checked(segm, im.height, im.width)
    if isinstance(segm, list) and segm and all(
            isinstance(p, list) and len(p) >= 6 and len(p) % 2 == 0 and all(_number(v) for v in p) for p in segm):
        return decode_mask(polygons_to_rle(segm, im.height, im.width)), ""
    return None, "is neither an RLE nor a list of polygons (each an even list of at least 6 numbers)"


def read_visible_results(path: Path, images: dict[int, ImageInfo], min_score: float) -> tuple[dict, dict]:
    """A segmenter's COCO results file: ({image id: [detection]}, counts of what was left out).

    Each detection is ``{"visible": (H, W) bool, "category_id", "score", "source"}``; entries
    scoring below ``min_score`` and empty masks are left out and counted.

    Raises:
        MissingInput: naming a missing file.
        InputError: naming the file and the first entry that cannot be used.
    """
    if not path.is_file():
        raise MissingInput(f"visible-mask results file not found: {path}")
    try:
        dets = read_json(str(path))
    except ValueError as e:
        raise InputError(str(e)) from None
    if isinstance(dets, dict) and isinstance(dets.get("annotations"), list):
        dets = dets["annotations"]
    if not isinstance(dets, list):
        raise InputError(f"{path}: expected a COCO results list (or a COCO file with an 'annotations' list)")
    by_stem = _stems(images)
    out: dict[int, list[dict]] = defaultdict(list)
    left = {"below_threshold": 0, "empty": 0}
    for n, d in enumerate(dets):
        where = f"{path}: entry {n}"
        if not isinstance(d, dict):
            raise InputError(f"{where}: a {type(d).__name__}, not an object")
        iid = d.get("image_id")
        if type(iid) is int:
            im = images.get(iid)
            if im is None:
                raise InputError(f"{where}: image_id {iid} is not an image of the annotation file")
        elif isinstance(iid, str):
            im = by_stem.get(iid)
            if im is None:
                raise InputError(f"{where}: image_id {iid!r} names no image (by file-name stem) of the annotation file")
        else:
            raise InputError(f"{where}: image_id must be an integer image id (or a file-name stem), got {iid!r:.60}")
        score = d.get("score", 1.0)
        if not _number(score) or not 0 <= score <= 1:
            raise InputError(f"{where} (image {im.id}): score must be a number in [0, 1] (a detection's "
                             f"confidence), got {score!r:.60}")
        cat = d.get("category_id", 1)
        if type(cat) is not int:
            raise InputError(f"{where} (image {im.id}): category_id must be an integer, got {cat!r:.60}")
        if "segmentation" not in d:
            raise InputError(f"{where} (image {im.id}): no segmentation")
        mask, why = visible_mask(d["segmentation"], im)
        if mask is None:
            raise InputError(f"{where} (image {im.id}): segmentation {why}")
        if score < min_score:
            left["below_threshold"] += 1
        elif not mask.any():
            left["empty"] += 1
        else:
            out[im.id].append({"visible": mask, "category_id": cat, "score": float(score), "source": n})
    return out, left


def read_yolo_labels(folder: Path, images: dict[int, ImageInfo], category_ids: list[int],
                     min_score: float) -> tuple[dict, dict]:
    """Ultralytics YOLO segmentation text predictions (module docstring): as ``read_visible_results``.

    Raises:
        MissingInput: naming a missing folder.
        InputError: naming the file and line that cannot be used, or a file naming no image.
    """
    if not folder.is_dir():
        raise MissingInput(f"YOLO labels folder not found: {folder}")
    by_stem = _stems(images)
    out: dict[int, list[dict]] = defaultdict(list)
    left = {"below_threshold": 0, "empty": 0}
    for txt in sorted(folder.glob("*.txt")):
        im = by_stem.get(txt.stem)
        if im is None:
            raise InputError(f"{txt}: names no image of the annotation file (no single image has the stem {txt.stem!r})")
        try:
            lines = txt.read_text().splitlines()
        except UnicodeDecodeError:
            raise InputError(f"{txt}: not a text file") from None
        for i, line in enumerate(lines, 1):
            if not line.strip():
                continue
            where = f"{txt}: line {i}"
            fields = line.split()
            try:
                cls, values = int(fields[0]), [float(v) for v in fields[1:]]
            except ValueError:
                raise InputError(f"{where}: expected 'class x1 y1 x2 y2 ... [confidence]' numbers") from None
            score = values.pop() if len(values) % 2 else 1.0
            bad = [f"{'xy'[k % 2]}{k // 2 + 1} {v!r}" for k, v in enumerate(values) if not math.isfinite(v)]
            if not math.isfinite(score):
                bad.append(f"confidence {score!r}")
            if bad:  # a NaN or an infinity, named where it sits
                raise InputError(f"{where}: {', '.join(bad)} is not a finite number")
            if len(values) < 6:
                raise InputError(f"{where}: a polygon needs at least 3 points, got {len(values) // 2}")
            if cls < 0 or (category_ids and cls >= len(category_ids)):
                raise InputError(f"{where}: class {cls} is not one of the annotation file's "
                                 f"{len(category_ids)} categories (0-{len(category_ids) - 1})")
            if not 0 <= score <= 1:
                raise InputError(f"{where}: the confidence (the last of an odd number of values) must be in [0, 1], "
                                 f"got {score:g}")
            if min(values) < -0.01 or max(values) > 1.01:  # normalised; a hair over from rounding is kept
                raise InputError(f"{where}: coordinates must be divided by the image size (0..1), got "
                                 f"{min(values):g}..{max(values):g}")
            xy = np.clip(np.asarray(values).reshape(-1, 2), 0, 1) * (im.width, im.height)
            mask = decode_mask(polygons_to_rle([xy.reshape(-1).tolist()], im.height, im.width))
            if score < min_score:
                left["below_threshold"] += 1
            elif not mask.any():
                left["empty"] += 1
            else:
                cat = category_ids[cls] if category_ids else cls + 1
                out[im.id].append({"visible": mask, "category_id": cat, "score": score, "source": f"{txt.name}:{i}"})
    return out, left


def depth_inputs(a, predictor: Predictor, images: dict[int, ImageInfo], used: list[int],
                 fmt: str) -> tuple[dict[int, ImageInfo], str | None]:
    """The images with the depth an RGB-D model reads, and its source name (None for an RGB model).

    ``--depth-images DIR`` replaces each used image's ideal depth with ``DIR/<stem>.png`` (unit
    ``--depth-scale-mm`` or the entry's ``depth_scale_mm``); otherwise the entries' own files of
    ``--depth`` (or the model's training source) are read. Every depth file is checked first.

    Raises:
        InputError: a depth flag given for an RGB model, or an image without usable depth, named.
    """
    flags = [f for f, v in (("--depth", a.depth), ("--depth-images", a.depth_images),
                            ("--depth-scale-mm", a.depth_scale_mm)) if v is not None]
    if not predictor.takes_depth:
        if flags:
            raise InputError(f"{flags[0]}: {a.checkpoint} takes RGB only (trained with data.depth none)")
        return images, None
    if a.depth_scale_mm is not None and not (math.isfinite(a.depth_scale_mm) and a.depth_scale_mm > 0):
        raise InputError(f"--depth-scale-mm: expected a positive number, got {a.depth_scale_mm}")
    if a.depth_images is None:
        if a.depth_scale_mm is not None:
            raise InputError("--depth-scale-mm: only with --depth-images (the entries' depth files carry their unit)")
        source = a.depth or predictor.depth_source
        flag = "--depth" if a.depth else f"{a.checkpoint} (trained on depth)"
        check_depth_files([images[i] for i in used], source, fmt, "the annotation file", flag)
        return images, source
    if a.depth is not None:
        raise InputError("--depth and --depth-images: give one (--depth picks the entries' files, --depth-images a folder)")
    folder = Path(a.depth_images)
    if not folder.is_dir():
        raise MissingInput(f"--depth-images folder not found: {folder}")
    out = dict(images)
    for i in used:
        im = images[i]
        scale = a.depth_scale_mm or im.depth_scale_mm
        if scale is None:
            raise InputError(f"--depth-scale-mm: image {im.id} ({im.path.name}) has no depth_scale_mm; give the unit")
        out[i] = dataclasses.replace(im, depth_path=folder / f"{im.path.stem}.png", depth_scale_mm=scale)
    check_depth_files([out[i] for i in used], "ideal", "", str(folder), "--depth-images")
    return out, "ideal"


def main(argv=None) -> list[dict]:
    p = ArgumentParser(prog="python -m train.predict", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="trainer checkpoint (.pt) or exported model (.onnx)")
    p.add_argument("--data", help="dataset folder with annotations/<split>.json")
    p.add_argument("--split", default="val")
    p.add_argument("--ann", help="COCO file giving the images (and, without --visible / --yolo, the visible masks)")
    p.add_argument("--images", help="image folder for --ann (default: the file's folder)")
    p.add_argument("--format", default="auto")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--visible", "--detections", dest="visible", metavar="RESULTS_JSON",
                     help="a segmenter's visible masks as a COCO results file (--detections: the same)")
    src.add_argument("--yolo", metavar="LABELS_DIR", help="a folder of Ultralytics YOLO segmentation .txt predictions")
    p.add_argument("--score-threshold", type=float, default=0.0,
                   help="leave out detections scoring below this (default 0: keep all)")
    p.add_argument("--out", required=True, help="results JSON to write")
    p.add_argument("--depth", choices=("ideal", "sensor"),
                   help="RGB-D models: the image entries' depth to feed them (ideal: depth_file, sensor: "
                        "depth_sensor_file; default: the one the model was trained on)")
    p.add_argument("--depth-images", metavar="DIR",
                   help="RGB-D models: a folder of uint16 depth PNGs registered to the images, DIR/<image stem>.png "
                        "(value * --depth-scale-mm = mm, 0 = invalid), instead of the entries' depth files")
    p.add_argument("--depth-scale-mm", type=float,
                   help="millimetres per --depth-images unit (default: each image entry's depth_scale_mm)")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--backend", default="auto", choices=("auto", "eager", "compile", "onnxruntime"),
                   help="auto: onnxruntime for a .onnx file, else PyTorch eager")
    p.add_argument("--force", action="store_true",
                   help="write --out even over one of the inputs, a checkpoint, a COCO file or a dataset's file")
    a = p.parse_args(argv)
    check_model_files(a.checkpoint)
    ann, image_root = annotation_source(a)
    yolo = sorted(Path(a.yolo).glob("*.txt")) if a.yolo and Path(a.yolo).is_dir() else []
    inputs = [("--checkpoint", a.checkpoint), ("--ann" if a.ann else "--data", ann), ("--visible", a.visible),
              *(("--yolo", t) for t in yolo)]
    check_output_file(a.out, "--out", inputs=inputs, own=is_results_list, force=a.force)
    check_at_least(a.batch_size, 1, "--batch-size")
    resolve_device(a.device)  # a device this machine lacks, before any work
    if not 0 <= a.score_threshold <= 1:  # NaN fails too
        raise InputError(f"--score-threshold: expected a score in [0, 1], got {a.score_threshold}")
    left = None
    if a.visible or a.yolo:
        images, category_ids = read_image_list(ann, image_root)
        if a.visible:
            groups, left = read_visible_results(Path(a.visible), images, a.score_threshold)
        else:
            groups, left = read_yolo_labels(Path(a.yolo), images, category_ids, a.score_threshold)
    else:
        data = load_annotations(ann, image_root, a.format)
        images = data.images
        groups = defaultdict(list)
        for i, inst in enumerate(data.instances):
            groups[inst.image_id].append({"visible": data.masks(i)[1], "category_id": inst.category_id,
                                          "score": 1.0, "source": inst.ann_id})
    check_image_files(images[i] for i in sorted(groups))  # a missing, undecodable or resized picture, before any prediction
    check_output_file(a.out, "--out", inputs=[("image", images[i].path) for i in groups], own=is_results_list,
                      force=a.force)
    predictor = Predictor.load(a.checkpoint, a.device, a.batch_size, a.backend)
    images, source = depth_inputs(a, predictor, images, sorted(groups), data.format if not (a.visible or a.yolo) else "")
    results = []
    for n, image_id in enumerate(sorted(groups)):
        items = groups[image_id]
        depth = image_depth_m(images[image_id], source) if source else None
        pred = predictor.predict(read_rgb(images[image_id].path), np.stack([d["visible"] for d in items]), depth=depth)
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
    dropped = "" if left is None else (f" ({left['below_threshold']} detections below --score-threshold "
                                       f"{a.score_threshold:g} and {left['empty']} with empty masks left out)")
    print(f"wrote {len(results)} results for {len(groups)} images to {a.out}{dropped}")
    return results


cli = command(main, what="predicting")


if __name__ == "__main__":
    raise SystemExit(cli())
