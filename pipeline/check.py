"""Check an exported dataset and draw pictures of it.

    python -m pipeline.check DIR [--pictures OUTDIR] [--no-pictures] [--sheet-columns N] [--reproject-images N]

Prints the images and instances per split and the occlusion-rate distribution in the
paper's bins (for a dataset rendered with ``occlusion.target``: target, reached and
difference per bin, a miss flagged, and the choice's side effects against untargeted), writes overlays, a contact sheet and a histogram (default ``DIR/check/``),
then lists every violation. Exit status: 0 clean, 1 violations or a whole dataset that misses
its occlusion target by more than ``occlusion.tolerance`` (``MISSED``), 2 bad input: no readable
folder, a folder that is no dataset of this studio (a BOP or YOLO folder is named as such),
a bad flag, or pictures that cannot be written (the data's verdict is printed first). A folder
``pipeline.convert`` wrote is checked against its manifest instead (0 as written, 1 changed).
"""

from __future__ import annotations

import argparse
import os
import sys

from .core.annotation.occlusion import OCCLUSION_BINS
from .core.base.runner import ArgumentParser, BadInput, MissingInput, run
from .core.checks.checks import CHECKS, Report, check_dataset, load_dataset

__all__ = ["build_parser", "format_report", "foreign_format", "main"]

# What a rendered dataset folder holds at least one of (``pipeline/core/folder/layout.py``); a broken
# dataset still has some, a folder with none of them is something else.
_OURS = ("config.toml", "records", "annotations", "fingerprint.json", "shards")


def foreign_format(folder: str) -> tuple[str, list[str]] | None:
    """(format, [the files that show it]) for a folder that holds no dataset of this studio but
    a ``pipeline.convert`` target's layout (BOP, YOLO, COCOA, KINS ...); None otherwise."""
    from .core.formats.convert_targets import TARGETS

    markers = {"bop": ["camera.json", "models/models_info.json"], "yolo-seg": ["data.yaml", "labels/"]}
    for name, target in TARGETS.items():
        markers.setdefault(name, []).extend(target.annotations.values())
    for name, rels in markers.items():
        found = [rel for rel in dict.fromkeys(rels)
                 if (os.path.isdir if rel.endswith("/") else os.path.isfile)(os.path.join(folder, rel.rstrip("/")))]
        if found:
            return name, found
    return None


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m pipeline.check", description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="dataset folder (holds config.toml, images/, annotations/ ...)")
    p.add_argument("--pictures", metavar="OUTDIR", help="where to write pictures (default DATASET/check)")
    p.add_argument("--no-pictures", action="store_true", help="only check, draw nothing")
    p.add_argument("--reproject-images", type=int, default=None, metavar="N",
                   help="draw each exported mesh with K and its pose over its amodal mask in only N images "
                        "spread over the dataset (default every image; 0 skips the reprojection check)")
    p.add_argument("--sheet-columns", type=int, default=4, metavar="N",
                   help="overlays per row of the contact sheet (default 4)")
    p.add_argument("--target", metavar="LOW,MEDIUM,HIGH",
                   help="print the occlusion distribution's difference to this one, in percent "
                        "(e.g. the paper's ViTA-SimData: 43.50,33.69,22.81)")
    return p


def parse_target(text: str) -> list[float]:
    """``"43.5,33.69,22.81"`` -> one percentage per occlusion bin; ValueError naming the problem."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--target {text!r}: expected {len(OCCLUSION_BINS)} numbers separated by commas") from None
    if len(values) != len(OCCLUSION_BINS) or any(not 0 <= v <= 100 for v in values):
        raise ValueError(f"--target {text!r}: expected {len(OCCLUSION_BINS)} percentages (0-100), one per bin")
    return values


def format_target(report: Report, target: list[float]) -> str:
    """Each bin's share over all splits next to the target, and the largest gap in points."""
    names = [n for n, _, _ in OCCLUSION_BINS]
    total = sum(n for _, n in report.counts.values())
    got = [100.0 * sum(report.occlusion[s][n] for s in report.occlusion) / max(total, 1) for n in names]
    cells = [f"{n} {g:.2f} % (target {t:.2f}, {g - t:+.2f})" for n, g, t in zip(names, got, target)]
    worst = max(abs(g - t) for g, t in zip(got, target))
    return f"occlusion vs target over {total} instances: " + "; ".join(cells) + f"; largest gap {worst:.2f} points"


def format_report(report: Report) -> str:
    """The counts and occlusion distribution as a text table, then the per-check results."""
    names = [n for n, _, _ in OCCLUSION_BINS]
    heads = [f"{n} {int(lo * 100)}-{int(hi * 100)} %" for n, lo, hi in OCCLUSION_BINS]
    rows = [["split", "images", "instances", *heads]]
    tot = {"images": 0, "instances": 0, **{n: 0 for n in names}}
    for split, (ni, na) in report.counts.items():
        occ = report.occlusion[split]
        rows.append([split, str(ni), str(na), *(f"{occ[n]} ({100 * occ[n] / max(na, 1):.1f} %)" for n in names)])
        tot["images"] += ni
        tot["instances"] += na
        for n in names:
            tot[n] += occ[n]
    na = tot["instances"]
    rows.append(["all", str(tot["images"]), str(na), *(f"{tot[n]} ({100 * tot[n] / max(na, 1):.1f} %)" for n in names)])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"dataset {report.root}"]
    for i, r in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if j == 0 else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths))))
        if i == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append("")
    for name in CHECKS:
        n = len(report.violations[name])
        note = report.notes.get(name)
        lines.append(f"  {'ok  ' if not n else 'FAIL'} {name}" + (f" ({n} violations)" if n else "")
                     + (f" [{note}]" if note else ""))
    return "\n".join(lines)


def _print_occlusion_target(root: str) -> bool:
    """Print the dataset's own occlusion target against what it reached (nothing without one; a
    config.toml that does not read is a violation the checks name); returns whether the whole
    dataset missed it."""
    from .core.config.config import ConfigError
    from .core.folder.dataset import read_dataset_config
    from .core.targets.occlusion_report import target_report

    try:
        cfg, _ = read_dataset_config(root, paths_must_exist=False)
    except ConfigError:
        return False
    lines, missed = target_report(load_dataset(root), cfg)
    if lines:
        print("\n" + "\n".join(lines))
    return missed


def main(argv=None) -> int:
    """The checker's command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_check, argv, what="checking")


def _check_converted(root: str, target: str) -> int:
    """Check a folder ``pipeline.convert`` wrote against its manifest: 0 when every file is as written, 1 otherwise."""
    from .core.formats.convert_manifest import MANIFEST_NAME, check_converted

    print(f"converted folder {root}: found a {target} folder written by python -m pipeline.convert; "
          f"checking every file it wrote against {MANIFEST_NAME}")
    vs = check_converted(root)
    if not vs:
        print("\nno violations")
        return 0
    print(f"\n{len(vs)} violations:", file=sys.stderr)
    for v in vs:
        print(f"  [converted_files] {v}", file=sys.stderr)
    return 1


def _check(argv) -> int:
    args = build_parser().parse_args(argv)
    root = args.dataset
    target = None
    if args.target is not None:
        try:
            target = parse_target(args.target)
        except ValueError as exc:
            raise BadInput(str(exc)) from None
    if args.reproject_images is not None and args.reproject_images < 0:
        raise BadInput(f"--reproject-images {args.reproject_images}: expected 0 (skip) or a number of images")
    if args.sheet_columns < 1:
        raise BadInput(f"--sheet-columns {args.sheet_columns}: expected at least 1")
    if not os.path.isdir(root):
        raise MissingInput(f"dataset folder not found: {root}")
    if not os.access(root, os.R_OK | os.X_OK):
        raise BadInput(f"dataset folder is not readable: {root}")
    if not any(os.path.exists(os.path.join(root, name)) for name in _OURS):
        from .core.formats.convert_manifest import converted_target

        if converted_target(root) is not None:
            return _check_converted(root, converted_target(root))
        found = foreign_format(root)
        what = (f"found a {found[0]} folder ({', '.join(found[1])})" if found
                else f"it holds none of {', '.join(_OURS)}")
        raise BadInput(f"{root}: not a dataset of this studio: {what}; pipeline.check checks the folders "
                       f"pipeline/render.py writes (python -m pipeline.convert writes the other formats from one)")
    report = check_dataset(root, args.reproject_images)
    print(format_report(report))
    if target is not None:
        print(format_target(report, target))
    missed = _print_occlusion_target(root)
    pictures_failed = None
    if not args.no_pictures:
        from .core.checks.pictures import write_pictures

        out = args.pictures or os.path.join(root, "check")
        try:
            pics = write_pictures(load_dataset(root), out, sheet_columns=args.sheet_columns)
        except OSError as exc:  # an unwritable pictures folder (a read-only dataset): bad input, not a bad dataset
            pictures_failed = (f"error: cannot write the pictures to {out} ({exc.strerror or exc}); pass "
                               f"--pictures OUTDIR to write them elsewhere, or --no-pictures")
        except Exception as exc:  # data the checks below name; still report them
            print(f"\npictures not drawn: {type(exc).__name__}: {exc}", file=sys.stderr)
        else:
            print(f"\npictures: {len(pics['overlays'])} overlays in {os.path.join(out, 'overlays')}, "
                  f"contact sheet {pics['contact_sheet']}, histogram {pics['histogram']}")
    warned = [f"[{name}] {w}" for name, ws in report.warnings.items() for w in ws]
    if warned:
        print(f"\n{len(warned)} warnings (they do not fail the check):")
        for w in warned:
            print(f"  {w}")
    if report.ok:
        if pictures_failed:
            print("\nno violations in the data, but the pictures were not written (see the error)")
            print(pictures_failed, file=sys.stderr)
            return 2
        if missed:
            print("\nno violations in the data, but it misses its occlusion.target (MISSED above)")
            return 1
        print("\nno violations")
        return 0
    vs = report.all_violations
    print(f"\n{len(vs)} violations:", file=sys.stderr)
    for v in vs:
        print(f"  {v}", file=sys.stderr)
    if pictures_failed:
        print(pictures_failed, file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
