"""Make the README's and docs' dataset pictures, and the text that states their facts.

    python docs/scripts/dataset_pictures.py DATASET [--docs docs] [--readme README.md]

``make pictures`` runs it on the default preset's dataset after ``python -m pipeline.check
DATASET`` drew its pictures into ``DATASET/check/``. It writes

- ``docs/example.png``: the image holding the instance with the largest hidden area (at most
  85 % hidden, so part of it shows), its photo beside the check's overlay of it;
- ``docs/contact_sheet.png`` and ``docs/occlusion_histogram.png``: the check's own;
- ``docs/pictures.json``: the facts the captions state (ids, rates, the annotation shown)
  and the SHA-256 of each picture;

and rewrites, from those facts, the text between ``<!-- pictures:NAME -->`` and
``<!-- /pictures:NAME -->`` markers in README.md and docs/*.md (``example-caption``,
``example-annotation``, ``contact-sheet-caption``, ``histogram-caption``).
``tests/test_readme_commands.py`` checks that the text and the pictures agree with the facts.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import sys
import textwrap
import tomllib

from PIL import Image
from PIL import ImageDraw

from pipeline.core.annotation.occlusion import OCCLUSION_BINS, dataset_bin
from pipeline.core.checks.checks import load_dataset
from pipeline.core.checks.pictures import font, label_size, text_height, text_left_middle

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MAX_RATE = 0.85  # the example instance must still show this much of itself: 15 %
MARKER = re.compile(r"(<!-- pictures:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /pictures:(?P=name) -->)", re.S)


def pick_example(view) -> tuple[str, dict, dict]:
    """(split, image entry, annotation) of the instance with the largest hidden area, at most
    ``MAX_RATE`` hidden; ties go to the lower annotation id."""
    best = None
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            for a in anns:
                if a["occlude_rate"] > MAX_RATE:
                    continue
                key = (a["occluded_area"], -a["id"])
                if best is None or key > best[0]:
                    best = (key, split, im, a)
    if best is None:
        raise SystemExit("error: the dataset holds no annotation to show")
    return best[1], best[2], best[3]


def _ids(ids: list) -> str:
    ids = [str(i) for i in ids]
    return ids[0] if len(ids) == 1 else ", ".join(ids[:-1]) + " and " + ids[-1]


def _sampling(cfg: dict) -> str:
    r = cfg["render"]
    adaptive = f" (adaptive, threshold {r['adaptive_threshold']:g})" if r.get("adaptive_threshold", 0) > 0 else ""
    sensor = cfg.get("sensor", {})
    camera = ", through the default camera's effects (docs/camera.md)" if sensor.get("enabled") else ""
    return f"Cycles, at most {r['samples']} samples{adaptive}, {'denoised' if r['denoise'] else 'undenoised'}{camera}"


def _paragraph(text: str) -> str:
    return textwrap.fill(text, width=96, break_on_hyphens=False, break_long_words=False) + "\n"


def caption_texts(facts: dict) -> dict:
    """{marker name: the text between its markers}, from ``facts`` alone."""
    ex, a = facts["example"], facts["example"]["annotation"]
    hidden = f"{a['family'].capitalize()} {a['id']}" + (f" (under {_ids(a['occluded_by'])})" if a["occluded_by"] else "")
    bins = facts["bins"]
    return {
        "example-caption": _paragraph(
            f"*Left: image `{ex['file_name']}` of the default preset (`make demo` renders the same; "
            f"{ex['width']}x{ex['height']}, {facts['sampling']}). Right: the overlay `python -m pipeline.check` "
            f"draws for it: visible masks tinted per object, occluded parts hatched in the object's colour over "
            f"whatever hides them, amodal outlines, annotation ids. {hidden} is {round(100 * a['occlude_rate'])} % "
            f"hidden; its annotation is below.*"),
        "example-annotation": "```json\n" + annotation_block(a) + "\n```\n",
        "contact-sheet-caption": _paragraph(
            f"*The contact sheet `python -m pipeline.check` wrote for the {facts['images']} images of the default "
            f"preset ({facts['instances']} instances; `--sheet-columns 2`, as `make pictures` runs it).*"),
        "histogram-caption": _paragraph(
            f"*Its occlusion histogram: {', '.join(f'{n} {bins[n]:.1f} %' for n, _, _ in OCCLUSION_BINS)} of the "
            f"{facts['instances']} instances.*"),
    }


def _short(value):
    """Masks with their counts cut to 32 characters, poses to 4 decimals."""
    if isinstance(value, dict) and "counts" in value:
        return {"size": value["size"], "counts": value["counts"][:32] + "..."}
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, list):
        return [_short(v) for v in value]
    if isinstance(value, dict):
        return {k: _short(v) for k, v in value.items()}
    return value


def annotation_block(a: dict, width: int = 100) -> str:
    """One (``_short``) annotation as README shows it: its fields in file order, packed into lines
    of at most ``width`` characters, a mask or the pose on a line of its own."""
    parts = []
    for k, v in a.items():
        v = {"...": "same as visible_mask"} if k == "inmodal_seg" else v
        text = f"{json.dumps(k)}: {json.dumps(v)}"
        if isinstance(v, dict) and len(text) > width:  # the pose: one line per entry
            indent = " " * (len(json.dumps(k)) + 4)
            text = f"{json.dumps(k)}: {{" + f",\n{indent}".join(f"{json.dumps(ik)}: {json.dumps(iv)}"
                                                               for ik, iv in v.items()) + "}"
        parts.append((text, isinstance(v, dict)))
    lines, line = [], ""
    for text, alone in parts:
        if line and (alone or len(line) + 2 + len(text) > width):
            lines.append(line + ",")
            line = ""
        line = f"{line}, {text}" if line else text
        if alone:
            lines.append(line + ",")
            line = ""
    if line:
        lines.append(line + ",")
    lines[-1] = lines[-1][:-1]
    return "{" + "\n ".join(lines) + "}"


def sha256(path: str) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def example_picture(dataset: str, check_dir: str, split: str, im: dict) -> Image.Image:
    """The photo beside the check's overlay of it, under title bars of one height."""
    overlay = Image.open(os.path.join(check_dir, "overlays", f"{split}_{int(im['id']):06d}.png")).convert("RGB")
    photo = Image.open(os.path.join(dataset, im["file_name"])).convert("RGB")
    photo = photo.resize((overlay.width, round(photo.height * overlay.width / photo.width)), Image.LANCZOS)
    bar = overlay.height - photo.height
    gap = 8
    out = Image.new("RGB", (2 * overlay.width + gap, overlay.height), (32, 32, 32))
    out.paste(photo, (0, bar))
    out.paste(overlay, (overlay.width + gap, 0))
    draw = ImageDraw.Draw(out)
    fnt = font(label_size(overlay.width))
    if bar > text_height(draw, fnt):
        text_left_middle(draw, (4, bar / 2), im["file_name"], fnt, (235, 235, 235))
    return out


def rewrite_markers(path: str, texts: dict) -> list[str]:
    """Replace the body of every known marker in ``path``; the names replaced."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    done = []

    def sub(m):
        if m.group("name") not in texts:
            return m.group(0)
        done.append(m.group("name"))
        return m.group(1) + texts[m.group("name")] + m.group(4)

    new = MARKER.sub(sub, text)
    if new != text:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(new)
    return done


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="a rendered default-preset dataset, checked (its check/ folder drawn)")
    p.add_argument("--check", help="the check's pictures folder (default DATASET/check)")
    p.add_argument("--docs", default=os.path.join(ROOT, "docs"), help="where the pictures go")
    p.add_argument("--readme", default=os.path.join(ROOT, "README.md"))
    args = p.parse_args(argv)
    check_dir = args.check or os.path.join(args.dataset, "check")
    view = load_dataset(args.dataset)
    with open(os.path.join(args.dataset, "config.toml"), "rb") as fh:
        cfg = tomllib.load(fh)
    split, im, ann = pick_example(view)
    rates = [a["occlude_rate"] for s in view.splits for _, anns in view.image_annotations(s) for a in anns]
    bins = {n: 100 * sum(dataset_bin(r) == n for r in rates) / max(1, len(rates)) for n, _, _ in OCCLUSION_BINS}
    os.makedirs(args.docs, exist_ok=True)
    example_picture(args.dataset, check_dir, split, im).save(os.path.join(args.docs, "example.png"), optimize=True)
    for name in ("contact_sheet.png", "occlusion_histogram.png"):
        shutil.copyfile(os.path.join(check_dir, name), os.path.join(args.docs, name))
    facts = {
        "example": {"split": split, "image_id": im["id"], "file_name": im["file_name"], "width": im["width"],
                    "height": im["height"], "annotation": _short(ann)},
        "sampling": _sampling(cfg), "images": sum(len(list(view.image_annotations(s))) for s in view.splits),
        "instances": len(rates), "bins": bins,
        "files": {n: sha256(os.path.join(args.docs, n))
                  for n in ("example.png", "contact_sheet.png", "occlusion_histogram.png")},
    }
    with open(os.path.join(args.docs, "pictures.json"), "w", encoding="utf-8") as fh:
        json.dump(facts, fh, indent=1)
        fh.write("\n")
    texts = caption_texts(facts)
    pages = [args.readme, *sorted(os.path.join(args.docs, f) for f in os.listdir(args.docs) if f.endswith(".md"))]
    for path in dict.fromkeys(os.path.realpath(p) for p in pages):
        done = rewrite_markers(path, texts)
        if done:
            print(f"{os.path.relpath(path, ROOT)}: {', '.join(done)}")
    print(f"example: {split} image {im['id']}, annotation {ann['id']} ({ann['family']}, "
          f"{100 * ann['occlude_rate']:.1f} % hidden, {ann['occluded_area']} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
