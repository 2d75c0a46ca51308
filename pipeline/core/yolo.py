"""Ultralytics YOLO segmentation labels from masks: one polygon per instance, every part and hole in it.

An Ultralytics label line holds one polygon (``class x1 y1 x2 y2 ...``, coordinates divided by
the image width and height). A mask with several parts or holes therefore has to become one
ring, which Ultralytics' own COCO converter does with ``merge_multi_segment``: neighbouring
segments are joined at their two closest points by a bridge walked out and back. This module
does the same with the exact pixel-edge rings of ``convert.trace_rings``, holes included: the
holes keep the opposite winding of their outer ring, and every bridge is walked twice in
opposite directions, so under the even-odd rule of pycocotools' ``frPyObjects`` (and the
non-zero rule) the bridges cancel and the polygon fills exactly the mask's pixels. Ultralytics
rasterises label polygons with OpenCV's ``fillPoly``, which also paints the polygon's edges:
there the bridges add a one-pixel line and the outline widens by up to half a pixel.
"""

from __future__ import annotations

import json
import os

import numpy as np

from .convert import BadInput, decoded_instances, signed_area, trace_rings

__all__ = ["merge_rings", "mask_to_yolo_polygon", "label_line", "data_yaml", "class_names", "write_yolo"]


def merge_rings(rings: list[np.ndarray]) -> np.ndarray:
    """One closed vertex sequence that runs along every ring, joined at closest points.

    The rings are chained greedily (the largest first, then each time the ring nearest to the
    last one chained); consecutive rings are bridged at their closest vertices. The walk goes
    out along the chain, round the last ring, and back, so every bridge is walked once each
    way and every ring exactly once, in its own direction.

    Args:
        rings: (N_i, 2) arrays of (x, y) vertices.

    Returns:
        (M, 2) vertices; the first vertex is repeated at the end.
    """
    if not rings:
        return np.zeros((0, 2))
    order = sorted(range(len(rings)), key=lambda k: -abs(signed_area(rings[k])))
    chain, left = [order[0]], order[1:]
    links = []  # (exit vertex on chain[i], entry vertex on chain[i + 1])
    while left:
        pts = np.concatenate([rings[k] for k in left]).astype(float)
        owner = np.repeat(np.arange(len(left)), [len(rings[k]) for k in left])
        last = rings[chain[-1]].astype(float)
        d = ((last[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
        i, flat = np.unravel_index(int(np.argmin(d)), d.shape)
        pick = int(owner[flat])
        j = int(flat - np.flatnonzero(owner == pick)[0])
        links.append((int(i), j))
        chain.append(left.pop(pick))
    entries = [links[0][0] if links else 0] + [j for _, j in links]
    exits = [i for i, _ in links]
    out, back = [], []
    for pos, k in enumerate(chain):
        ring, n, entry = rings[k], len(rings[k]), entries[pos]
        if pos == len(chain) - 1:
            out.append(ring[(entry + np.arange(n + 1)) % n])  # round the last ring, back to its entry
            break
        exit_ = exits[pos]
        forward = (exit_ - entry) % n
        out.append(ring[(entry + np.arange(forward + 1)) % n])  # entry .. exit
        back.append(ring[(exit_ + np.arange(n - forward + 1)) % n])  # exit .. round to entry
    return np.concatenate(out + back[::-1])


def mask_to_yolo_polygon(mask: np.ndarray) -> np.ndarray:
    """(M, 2) pixel-corner vertices of one polygon holding every part and hole of ``mask``; empty for an empty mask."""
    return merge_rings(trace_rings(mask))


def _number(v: float) -> str:
    text = f"{v:.6f}".rstrip("0").rstrip(".")
    return text if text not in ("", "-0") else "0"


def label_line(class_index: int, polygon: np.ndarray, width: int, height: int) -> str:
    """``class x1 y1 x2 y2 ...`` with coordinates normalised by the image size (0..1)."""
    xy = np.asarray(polygon, float) / np.array([width, height], float)
    return " ".join([str(int(class_index))] + [_number(v) for v in xy.reshape(-1)])


def data_yaml(path: str, splits: dict, names: list[str], comment: str) -> str:
    """Ultralytics ``data.yaml``: ``path``, the split image folders (relative to it) and ``names``.

    Strings are written JSON-quoted, which YAML reads as double-quoted scalars.

    Args:
        path: the dataset root.
        splits: {"train": "images/train", "val": "images/val"}.
        names: class names, index = class id.
    """
    lines = [f"# {comment}", f"path: {json.dumps(path)}"]
    lines += [f"{k}: {json.dumps(v)}" for k, v in splits.items()]
    lines += ["names:"] + [f"  {i}: {json.dumps(n)}" for i, n in enumerate(names)]
    return "\n".join(lines) + "\n"


def class_names(view, splits) -> tuple[dict, list[str]]:
    """({category id: class index}, [class name per index]) over the splits' categories, by id."""
    found = {}
    for split in splits:
        data = view.split_files.get(split) or {}
        for c in data.get("categories") or []:
            if isinstance(c, dict) and type(c.get("id")) is int:
                found.setdefault(c["id"], str(c.get("name", c["id"])))
        for a in view.annotations(split):
            cid = a.get("category_id", 1)
            if type(cid) is int:
                found.setdefault(cid, str(a.get("category", cid)))
    ids = sorted(found) or [1]
    return {cid: k for k, cid in enumerate(ids)}, [found.get(cid, "object") for cid in ids]


def write_yolo(view, splits, out, masks: str = "visible", log=None, warnings=None) -> None:
    """Write an Ultralytics segmentation dataset of ``splits`` into ``out`` (module docstring).

    ``images/<split>/<name>`` (the dataset's images), ``labels/<split>/<stem>.txt`` (one line per
    instance with a non-empty mask; an image without one gets an empty file, which Ultralytics
    reads as background) and ``data.yaml``.

    Args:
        masks: ``visible`` or ``amodal``: which mask each polygon outlines.
        out: the folder being built: ``place(src, rel)``, ``write(rel, content, listed=True)``,
            ``target`` (the path it will have, which ``data.yaml`` names).
        warnings: a list that gets what a user should know (no val split).
    """
    index, names = class_names(view, splits)
    for split in splits:
        n_images = n_lines = skipped = 0
        seen = {}
        for im, rows in decoded_instances(view, split):
            name = os.path.basename(im["file_name"])
            stem = os.path.splitext(name)[0]
            src = os.path.join(view.root, im["file_name"])
            if stem in seen:
                raise BadInput(f"{split}: images {seen[stem]} and {src} share the label name {stem}.txt")
            if not os.path.isfile(src):
                raise BadInput(f"{split} image {im.get('id')}: {src} is missing; run python -m pipeline.check")
            seen[stem] = src
            out.place(src, f"images/{split}/{name}")
            lines = []
            for a, amodal, visible in rows:
                mask = visible if masks == "visible" else amodal
                if not mask.any():
                    skipped += 1
                    continue
                lines.append(label_line(index[a.get("category_id", 1)], mask_to_yolo_polygon(mask),
                                        int(im["width"]), int(im["height"])))
            out.write(f"labels/{split}/{stem}.txt", "".join(line + "\n" for line in lines), listed=False)
            n_images, n_lines = n_images + 1, n_lines + len(lines)
        if log:
            log(f"{split}: {n_images} images, {n_lines} {masks} polygons -> images/{split}/, labels/{split}/"
                + (f" ({skipped} empty masks left out)" if skipped else ""))
    folders = {s: f"images/{s}" for s in splits}
    if "val" not in folders:  # Ultralytics requires a val entry
        folders["val"] = folders[splits[0]]
        if warnings is not None:
            warnings.append(f"data.yaml: no val split converted; val names {folders['val']}")
    folders.setdefault("train", folders["val"])
    out.write("data.yaml", data_yaml(out.target, {"train": folders["train"], "val": folders["val"]}, names,
                                     f"written by python -m pipeline.convert --to yolo-seg ({masks} masks)"))
