"""Evaluate checkpoints with ViTA-Seg's protocol (or C2F-Seg's) and the "amodal = visible" baseline.

    python -m train.evaluate --checkpoint runs/a/last.pt --data DIR [--split val]
    python -m train.evaluate --checkpoint ckpt.pt --ann update_test_2020.json --images DIR --protocol c2f

Prints the paper's table layout (mIoU_A / mIoU_V / mIoU_O and mIoU_O by occlusion bin, in
percent) and writes the same numbers as JSON (``--out``). An annotation file with entries
it cannot read (an image that does not decode, a mask that is not a valid RLE of its image's
size) is refused naming them (exit 2), or with ``--skip-unreadable`` scored without them and
the count reported; every instance left out is said.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pipeline.core.annotation.rle import decode_checked
from pipeline.core.base.fileio import atomic_write, read_json
from pipeline.core.base.runner import ArgumentParser, check_output_file, command

from .cli import annotation_source, check_at_least, check_model_files
from .data import CropSpec, load_annotations
from .data.crop import CROP_SIZE_RULE, crop_size_ok
from .data.picture import check_entry_size, read_rgb_image
from .device import resolve_device
from .errors import InputError, MissingInput
from .metrics import BINS, PROTOCOLS
from .predictor import Predictor
from .scoring import instances_by_image, score_split

BIN_TITLES = {"non_occluded": "non-occ", "low": "low", "medium": "medium", "high": "high"}


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def format_table(dataset: str, rows: dict[str, dict]) -> str:
    """The paper's layout: one row per model, mIoU_A / mIoU_V / mIoU_O, then mIoU_O per bin.

    The header names the metric of the per-bin columns (mIoU_O), and a last line says what the
    bins are: in the non-occluded bin the occluded ground truth is empty, so its mIoU_O is the
    share of those instances for which no hidden part is predicted ("amodal = visible": 100).
    """
    head = f"{'model':<28}{'mIoU_A':>8}{'mIoU_V':>8}{'mIoU_O':>8}  |" + "".join(f"{BIN_TITLES[b]:>9}" for b in BINS)
    group = f"{'':<52}  |  mIoU_O per occlusion bin"
    lines = [f"dataset: {dataset}", group, head, "-" * len(head)]
    for name, r in rows.items():
        lines.append(
            f"{name:<28}{_fmt(r['mIoU_A']):>8}{_fmt(r['mIoU_V']):>8}{_fmt(r['mIoU_O']):>8}  |"
            + "".join(f"{_fmt(r['bins'][b]['mIoU_O']):>9}" for b in BINS)
        )
    any_row = next(iter(rows.values()))
    lines.append(
        f"{'instances per bin (%)':<52}  |" + "".join(f"{_fmt(any_row['bins'][b]['share']):>9}" for b in BINS)
    )
    lines.append(f"{any_row['n_instances']} instances, {any_row['n_occluded']} occluded")
    lines.append("bins by the hidden share of the amodal mask: non-occ <= 0.1 %, low 0.1-20 %, medium 20-50 %, "
                 "high >= 50 %;")
    lines.append("non-occ has no hidden part to find: its mIoU_O is the share of those instances predicted with none")
    return "\n".join(lines)


def _polygons_ok(segm) -> bool:
    return isinstance(segm, list) and all(
        isinstance(p, list) and len(p) >= 6 and len(p) % 2 == 0
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in p)
        for p in segm)


def unreadable_instances(ann_file: Path, image_root: Path, fmt: str = "auto",
                         max_images: int = 0) -> tuple[list[str], set]:
    """What in an annotation file cannot be read: (one line per problem, {annotation ids to leave out}).

    Checked before scoring so nothing is dropped without a word: the file is strict JSON with
    COCO lists, every image an instance refers to decodes, and every mask of every instance
    is a valid RLE of its image's size (or well-formed polygons). With ``max_images`` > 0 only
    the images that are scored (the first N ids with annotations) are checked.

    Raises:
        InputError: naming the file when it is not JSON or not an annotation file at all.
    """
    try:
        data = read_json(str(ann_file))
    except ValueError as e:  # read_json names the file
        raise InputError(str(e)) from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list) \
            or not isinstance(data.get("annotations"), list):
        raise InputError(f"{ann_file}: not a COCO annotation file (an object with images and annotations lists)")
    problems, bad = [], set()
    images, unreadable_images = {}, set()
    for im in data["images"]:
        if not (isinstance(im, dict) and isinstance(im.get("id"), int) and isinstance(im.get("file_name"), str)
                and isinstance(im.get("width"), int) and isinstance(im.get("height"), int)):
            raise InputError(f"{ann_file}: image entry {im!r:.80} lacks an integer id, width, height or a file_name")
        check_entry_size(im["width"], im["height"], f"{ann_file}: image {im['id']}")  # before masks decode at it
        images[im["id"]] = im
    keys = ("a_segm", "i_segm") if fmt == "kins2020" or (
        fmt == "auto" and data["annotations"] and isinstance(data["annotations"][0], dict)
        and "a_segm" in data["annotations"][0]) else ("segmentation", "visible_mask")
    for ann in data["annotations"]:
        if not isinstance(ann, dict):
            raise InputError(f"{ann_file}: an annotation is a {type(ann).__name__}, not an object")
    scored = sorted({a.get("image_id") for a in data["annotations"] if isinstance(a.get("image_id"), int)})
    scored = set(scored[:max_images] if max_images > 0 else scored)
    checked = {}
    for ann in data["annotations"]:
        aid, im = ann.get("id"), images.get(ann.get("image_id"))
        if im is None or im["id"] not in scored:
            continue  # an unknown image_id: load_annotations names it
        if im["id"] not in checked:
            path = image_root / im["file_name"]
            try:
                size = read_rgb_image(path).size  # the reader scoring uses: its size limit and modes
                checked[im["id"]] = "" if size == (im["width"], im["height"]) else (
                    f"image {path} is {size[0]}x{size[1]} pixels, its entry says {im['width']}x{im['height']}")
            except MissingInput:
                checked[im["id"]] = f"image {path} is missing"
            except InputError as exc:  # names the image: damaged, too large, or a mode without an 8-bit scale
                checked[im["id"]] = str(exc)
            if checked[im["id"]]:
                unreadable_images.add(im["id"])
                problems.append(f"{ann_file}: {checked[im['id']]}")
        if im["id"] in unreadable_images:
            bad.add(aid)
            continue
        for key in keys:
            if key not in ann:
                continue
            segm = ann[key]
            if isinstance(segm, dict):
                _, why = decode_checked(segm, im["height"], im["width"])
            else:
                why = "" if _polygons_ok(segm) else "is neither an RLE nor polygons"
            if why:
                problems.append(f"{ann_file}: annotation {aid} (image {im['id']}): {key} {why}")
                bad.add(aid)
    return problems, bad


def parse_args(argv=None) -> argparse.Namespace:
    p = ArgumentParser(prog="python -m train.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", action="append", default=[],
                   help="trainer checkpoint (.pt) or exported model (.onnx); repeat to compare models")
    p.add_argument("--backend", default="auto", choices=("auto", "eager", "compile", "onnxruntime"),
                   help="auto: onnxruntime for a .onnx file, else PyTorch eager")
    src = p.add_argument_group("data (a folder in this project's layout, or an explicit file)")
    src.add_argument("--data", help="dataset folder with annotations/<split>.json")
    src.add_argument("--split", default="val", help="split name under --data (default: val)")
    src.add_argument("--ann", help="annotation file (COCOA-cls, KINS 2020, UOAIS or this project's)")
    src.add_argument("--images", help="image folder for --ann (default: the file's folder)")
    src.add_argument("--format", default="auto", help="auto | amodal_studio | uoais | cocoa_cls | kins2020")
    p.add_argument("--protocol", default="vita", choices=PROTOCOLS, help="vita (default) or c2f")
    p.add_argument("--crop-enlarge", type=float, help="override the crop convention (c2f defaults to 2.0)")
    p.add_argument("--crop-size", type=int, help="override the network input side (c2f uses 256 crops)")
    p.add_argument("--crop-on", default="visible", choices=("visible", "amodal"), help="ground-truth box to crop on")
    p.add_argument("--depth", choices=("ideal", "sensor"),
                   help="RGB-D models: the records' depth to feed them (ideal: depth_file, sensor: depth_sensor_file; "
                        "default: the one each was trained on); RGB models ignore it")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--max-images", type=int, default=0, help="evaluate the first N images only")
    p.add_argument("--out", help="write the results as JSON here")
    p.add_argument("--skip-unreadable", action="store_true",
                   help="score the readable instances and report the rest, instead of refusing the file")
    p.add_argument("--force", action="store_true",
                   help="write --out even over one of the inputs, a checkpoint, a COCO file or a dataset's file")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    a = parse_args(argv)
    ann, images = annotation_source(a)
    if a.out is not None:  # before the scoring, not after it
        inputs = [*(("--checkpoint", c) for c in a.checkpoint), ("--ann" if a.ann else "--data", ann)]
        check_output_file(a.out, "--out", inputs=inputs, force=a.force)
    check_at_least(a.batch_size, 1, "--batch-size")
    check_at_least(a.max_images, 0, "--max-images")
    resolve_device(a.device)  # a device this machine lacks, before the scoring
    if a.crop_size is not None and not crop_size_ok(a.crop_size):
        raise InputError(f"--crop-size: expected {CROP_SIZE_RULE}, got {a.crop_size}")
    if a.crop_enlarge is not None and not (math.isfinite(a.crop_enlarge) and a.crop_enlarge >= 0):
        raise InputError(f"--crop-enlarge: expected a finite number >= 0, got {a.crop_enlarge}")
    check_model_files(a.checkpoint)
    problems, bad = unreadable_instances(ann, images, a.format, a.max_images)
    if problems and not a.skip_unreadable:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise InputError(f"{len(problems)} unreadable entries: {'; '.join(problems[:3])}{more}; fix them, or pass "
                         f"--skip-unreadable to score the rest")
    for line in problems:
        print(f"warning: left out: {line}", file=sys.stderr)
    if bad:
        import json as _json
        import tempfile

        raw = read_json(str(ann))
        raw["annotations"] = [x for x in raw["annotations"] if x.get("id") not in bad]
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as tmp:
            _json.dump(raw, tmp)
        try:
            data = load_annotations(tmp.name, images, a.format)
        finally:
            Path(tmp.name).unlink()
    else:
        data = load_annotations(ann, images, a.format)
    total = sum(1 for x in read_json(str(ann))["annotations"])
    groups = instances_by_image(data, a.max_images)  # what score_split scores
    scored = sum(len(idx) for _, idx in groups)
    left = [f"{len(bad)} unreadable", f"{total - len(bad) - len(data.instances)} with no visible pixels"]
    if a.max_images:
        left.append(f"{len(data.instances) - scored} on images after the first {len(groups)} (--max-images "
                    f"{a.max_images})")
    print(f"{ann}: scoring {scored} of {total} instances ({', '.join(left)})", file=sys.stderr)
    enlarge = a.crop_enlarge if a.crop_enlarge is not None else (2.0 if a.protocol == "c2f" else None)
    predictors = []  # every model is read (and refused, if it must be) before any scoring
    for path in a.checkpoint:
        predictor = Predictor.load(path, a.device, a.batch_size, a.backend)
        c = predictor.crop
        if a.crop_size and a.crop_size != c.size and predictor.model is None:
            raise InputError(f"{path} takes {c.size}x{c.size} crops; --crop-size {a.crop_size} needs a checkpoint")
        predictor.crop = CropSpec(a.crop_size or c.size, c.pad, c.enlarge if enlarge is None else enlarge)
        if predictor.takes_depth:  # every image's depth exists and has its size, before any scoring
            predictor.depth_source = a.depth or predictor.depth_source
            data.check_depth(predictor.depth_source, "--depth" if a.depth else f"{path} (trained on depth)")
        predictors.append((path, predictor))
    rows = {"amodal = visible": score_split(data, None, a.protocol, a.crop_on, a.max_images)}
    for path, predictor in predictors:
        print(f"evaluating {path} on {ann} ({data.format}, {scored} instances)", file=sys.stderr)
        rows[Path(path).parent.name + "/" + Path(path).name] = score_split(
            data, predictor, a.protocol, a.crop_on, a.max_images, progress=True
        )
    name = f"{ann} ({data.format}, protocol {a.protocol})"
    print(format_table(name, rows))
    result = {"dataset": str(ann), "format": data.format, "protocol": a.protocol, "results": rows,
              "instances": {"in_file": total, "scored": scored, "unreadable": len(bad)},
              "unreadable": problems}
    if a.out:
        atomic_write(str(a.out), json.dumps(result, indent=2).encode())
        print(f"wrote {a.out}")
    return result


cli = command(main, what="evaluating")


if __name__ == "__main__":
    raise SystemExit(cli())
