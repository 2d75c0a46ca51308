"""Convert an exported dataset for other amodal tools.

    python -m pipeline.convert DIR --to cocoa --out OUTDIR    # COCO_amodal_<split>.json (regions)
    python -m pipeline.convert DIR --to kins --out OUTDIR     # update_<split>_2020.json (a_segm, i_segm)
    python -m pipeline.convert DIR --to kins --split val --out val_kins.json

Image ``file_name`` entries stay relative to DIR, so DIR is the image root for readers.
Exit status: 0 written, 1 a dataset it cannot convert, 2 no dataset folder.
"""

from __future__ import annotations

import argparse
import os
import sys

from .core.convert import FORMATS, convert_dataset

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pipeline.convert", description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="dataset folder written by pipeline/render.py")
    p.add_argument("--to", required=True, choices=FORMATS, help="cocoa: original COCOA regions; kins: KINS-2020 fields")
    p.add_argument("--out", required=True, metavar="FILE_OR_DIR",
                   help="output folder (one file per split) or a .json file (with one --split)")
    p.add_argument("--split", action="append", metavar="NAME",
                   help="split to convert (repeatable; default: every split with images)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not os.path.isdir(args.dataset):
        print(f"error: dataset folder not found: {args.dataset}", file=sys.stderr)
        return 2
    try:
        paths = convert_dataset(args.dataset, args.to, args.out, args.split)
    except (ValueError, KeyError, OSError) as exc:
        print(f"error: cannot convert {args.dataset} to {args.to}: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
