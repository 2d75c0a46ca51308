"""Evaluate checkpoints with ViTA-Seg's protocol (or C2F-Seg's) and the "amodal = visible" baseline.

    python -m train.evaluate --checkpoint runs/a/last.pt --data DIR [--split val]
    python -m train.evaluate --checkpoint ckpt.pt --ann update_test_2020.json --images DIR --protocol c2f

Prints the paper's table layout (mIoU_A / mIoU_V / mIoU_O and mIoU_O by occlusion bin, in
percent) and writes the same numbers as JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cli import annotation_source, run_cli
from .data import CropSpec, load_annotations
from .metrics import BINS, PROTOCOLS
from .predictor import Predictor
from .scoring import score_split

BIN_TITLES = {"non_occluded": "non-occ", "low": "low", "medium": "medium", "high": "high"}


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def format_table(dataset: str, rows: dict[str, dict]) -> str:
    """The paper's layout: one row per model, mIoU_A / mIoU_V / mIoU_O, then mIoU_O per bin."""
    head = f"{'model':<28}{'mIoU_A':>8}{'mIoU_V':>8}{'mIoU_O':>8}  |" + "".join(f"{BIN_TITLES[b]:>9}" for b in BINS)
    lines = [f"dataset: {dataset}", head, "-" * len(head)]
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
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m train.evaluate", description=__doc__.split("\n\n")[0])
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
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--max-images", type=int, default=0, help="evaluate the first N images only")
    p.add_argument("--out", help="write the results as JSON here")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    a = parse_args(argv)
    ann, images = annotation_source(a)
    for path in a.checkpoint:
        if not Path(path).is_file():
            raise FileNotFoundError(f"checkpoint not found: {path}")
    data = load_annotations(ann, images, a.format)
    enlarge = a.crop_enlarge if a.crop_enlarge is not None else (2.0 if a.protocol == "c2f" else None)
    rows = {"amodal = visible": score_split(data, None, a.protocol, a.crop_on, a.max_images)}
    for path in a.checkpoint:
        predictor = Predictor.load(path, a.device, a.batch_size, a.backend)
        c = predictor.crop
        if a.crop_size and a.crop_size != c.size and predictor.model is None:
            raise ValueError(f"{path} takes {c.size}x{c.size} crops; --crop-size {a.crop_size} needs a checkpoint")
        predictor.crop = CropSpec(a.crop_size or c.size, c.pad, c.enlarge if enlarge is None else enlarge)
        print(f"evaluating {path} on {ann} ({data.format}, {len(data.instances)} instances)", file=sys.stderr)
        rows[Path(path).parent.name + "/" + Path(path).name] = score_split(
            data, predictor, a.protocol, a.crop_on, a.max_images, progress=True
        )
    name = f"{ann} ({data.format}, protocol {a.protocol})"
    print(format_table(name, rows))
    result = {"dataset": str(ann), "format": data.format, "protocol": a.protocol, "results": rows}
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(result, indent=2))
        print(f"wrote {a.out}")
    return result


if __name__ == "__main__":
    run_cli(main)
