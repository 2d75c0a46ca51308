"""Convert an exported dataset into a folder that public amodal code reads as it is.

    python -m pipeline.convert DIR --to vitaseg   --out OUT   # ViTA-Seg, data.vitasim
    python -m pipeline.convert DIR --to cocoa-cls --out OUT   # ViTA-Seg, data.cocoa
    python -m pipeline.convert DIR --to kins      --out OUT   # ViTA-Seg, data.kins (and train/)
    python -m pipeline.convert DIR --to c2f-cocoa --out OUT   # C2F-Seg --dataset COCOA
    python -m pipeline.convert DIR --to c2f-kins  --out OUT   # C2F-Seg --dataset KINS
    python -m pipeline.convert DIR --to cocoa-regions --out OUT   # the original COCOA format
    python -m pipeline.convert DIR --to bop       --out OUT   # BOP scenes (BOP toolkit, 6D pose)
    python -m pipeline.convert DIR --to yolo-seg  --out OUT   # Ultralytics YOLO segmentation

OUT gets the annotation files under the names the code opens, the images in the folders it
looks in (copies; --link makes hard links) and the side files its loaders open, and
amodal_studio_manifest.json, the hashes that pipeline.check compares on a converted folder.
docs/dataset.md lists, per repository, the one setting to change and what you still provide.
Exit status: 0 written, 2 bad input (nothing is written), 1 writing failed (nothing is left at OUT).
"""

from __future__ import annotations

import argparse
import sys

from .core.base.runner import ArgumentParser, BadInput, Failed, run
from .core.formats.bop import DEFAULT_SPLITS
from .core.formats.convert_targets import BOP_RGB_CHOICES, DEPTH_CHOICES, IMAGE_MODES, MASK_CHOICES, TARGETS, convert_dataset

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m pipeline.convert", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="targets:\n" + "\n".join(f"  {t.name:14s} {t.summary}" for t in TARGETS.values()))
    p.add_argument("dataset", help="dataset folder written by pipeline/render.py")
    p.add_argument("--to", required=True, metavar="TARGET", help=f"one of {', '.join(TARGETS)} (below)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder to write (must not exist or be empty; missing parent folders are made)")
    p.add_argument("--split", action="append", metavar="NAME",
                   help="split to convert (repeatable; default: train and val, those with images)")
    p.add_argument("--images", choices=IMAGE_MODES,
                   help="copy (default: editing OUT's images leaves the dataset alone); link: hard links, "
                        "copies where links are impossible (the files are the dataset's own); "
                        "symlink: absolute symbolic links (OUT may move, DIR may not)")
    p.add_argument("--link", action="store_true", help="the same as --images link")
    p.add_argument("--list-root", metavar="ABS_DIR",
                   help="c2f-cocoa: the folder its VQ list files (vq_*_list.txt) name images under (default: OUT's "
                        "absolute path); give the path OUT will have on the training machine")
    p.add_argument("--gt-visible-eval", action="store_true",
                   help="c2f-kins: also write kins_intersection.pkl/_list.txt for C2F-Seg's KINS test, with the "
                        "ground-truth visible masks in place of AISFormer's predictions")
    p.add_argument("--yolo-masks", choices=MASK_CHOICES, metavar="KIND",
                   help="yolo-seg: which masks the label polygons outline: visible (default) or amodal")
    p.add_argument("--depth", choices=DEPTH_CHOICES, default="ideal",
                   help="bop: depth/ from the ideal depth (default) or the simulated sensor's (depth_sensor_file)")
    p.add_argument("--bop-split", action="append", metavar="OURS=FOLDER",
                   help=f"bop: the BOP split folder of one of our splits (repeatable; default "
                        f"{' '.join(f'{k}={v}' for k, v in DEFAULT_SPLITS.items())})")
    p.add_argument("--bop-rgb", choices=BOP_RGB_CHOICES, default="auto",
                   help="bop: RGB as JPEG in *_pbr folders and PNG elsewhere, as bop_toolkit expects (auto, "
                        "default), or jpg / png everywhere")
    p.add_argument("--force", action="store_true", help="replace a non-empty OUT")
    return p


def main(argv=None) -> int:
    """The converter's command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_convert, argv, what="converting")


def _convert(argv) -> int:
    args = build_parser().parse_args(argv)
    if args.link and args.images not in (None, "link"):
        raise BadInput(f"--link and --images {args.images} contradict each other; give one")
    bop_splits = None
    if args.bop_split:
        bop_splits = {}
        for item in args.bop_split:
            ours, eq, folder = item.partition("=")
            if not eq or not ours or not folder:
                raise BadInput(f"--bop-split {item!r}: give OURS=FOLDER, e.g. val=test")
            bop_splits[ours] = folder
    try:
        done = convert_dataset(args.dataset, args.to, args.out, args.split,
                               images="link" if args.link else (args.images or "copy"),
                               list_root=args.list_root, force=args.force,
                               gt_visible_eval=args.gt_visible_eval, yolo_masks=args.yolo_masks,
                               depth=args.depth, bop_splits=bop_splits, bop_rgb=args.bop_rgb,
                               log=lambda line: print(line, flush=True))
    except OSError as exc:
        raise Failed(f"writing {args.out} failed, nothing was left there: {exc}") from None
    for w in done.warnings:
        print(f"warning: {w}", file=sys.stderr)
    made = ", ".join(f"{n} {how}" for how, n in (("copied", done.images["copy"]), ("hard-linked", done.images["link"]),
                                                  ("symlinked", done.images["symlink"]),
                                                  ("encoded as JPEG", done.images["jpeg"])) if n)
    per_image = f", {done.per_image} per-image mask or label files" if done.per_image else ""
    print(f"wrote {done.out} for --to {args.to}: {len(done.files)} files{per_image}, images {made or 'none'}")
    for name in done.files:
        print(f"  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
