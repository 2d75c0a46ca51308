"""Ultralytics YOLO segmentation labels from masks: one polygon per instance, traced for ``cv2.fillPoly``.

An Ultralytics label line holds one polygon (``class x1 y1 x2 y2 ...``, coordinates divided by
the image width and height). Ultralytics turns it into a training mask with ``polygon2mask``
(``ultralytics/data/utils.py``): the coordinates, scaled to pixels, are cast to int32
(truncated) and filled with OpenCV's ``fillPoly``, which paints the pixels of the polygon's
edges as well as those inside. A polygon along the pixel edges of a mask (pycocotools' rule)
therefore comes back one pixel wider on the right and bottom. So each vertex here is a pixel
corner of the mask's exact boundary (``convert.trace_rings``) moved ``INSET`` px towards the
foreground: truncation puts it on the boundary pixel itself, which ``fillPoly`` paints, and
pycocotools, which rounds vertices to a fifth of a pixel, still sees the pixel corner and fills
exactly the mask's pixels.

A mask with several parts or holes has to become one ring, which Ultralytics' own COCO
converter does with ``merge_multi_segment``: segments joined at their closest points by a
bridge walked out and back. Here the rings are joined along a shortest-bridge tree (holes to
their part, parts to each other), each bridge walked once each way. A hole's bridge runs
through foreground and costs nothing; a bridge between two parts paints a one-pixel line over
the gap under ``fillPoly`` (under pycocotools' even-odd rule it cancels). A part smaller in
pixels than the bridge it would need is left out (it would add more wrong pixels than it
brings right ones); ``join_rings`` says how many.
"""

from __future__ import annotations

import json
import os

import numpy as np

from .convert import RIGHT_TURN, BadInput, decoded_instances, group_rings, signed_area

__all__ = ["INSET", "inset_ring", "join_rings", "mask_to_yolo_polygon", "label_line", "data_yaml", "class_names",
           "write_yolo"]

INSET = 0.05  # px; above float32 and 6-decimal rounding error, below pycocotools' 0.1 px rounding


def inset_ring(ring: np.ndarray) -> np.ndarray:
    """A ``trace_rings`` ring with every vertex moved ``INSET`` px towards the foreground.

    Each vertex joins a horizontal and a vertical pixel edge; the foreground lies to the right
    of both (the rings' winding), so the vertex moves by ``INSET`` times the sum of the two
    edges' right-hand directions.

    Args:
        ring: (N, 2) int (x, y) pixel-corner vertices.

    Returns:
        (N, 2) float vertices.
    """
    v = np.asarray(ring, int)
    d_in = np.sign(v - np.roll(v, 1, axis=0))
    d_out = np.sign(np.roll(v, -1, axis=0) - v)
    shift = np.array([[a + b for a, b in zip(RIGHT_TURN[tuple(i)], RIGHT_TURN[tuple(o)])]
                      for i, o in zip(d_in.tolist(), d_out.tolist())], float)
    return v + INSET * shift


def _closest(a: np.ndarray, b: np.ndarray) -> tuple[float, int, int]:
    """(squared distance, index in a, index in b) of the closest vertex pair."""
    best = (np.inf, 0, 0)
    for start in range(0, len(a), 512):
        d = ((a[start:start + 512, None, :] - b[None, :, :]) ** 2).sum(-1)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[i, j] < best[0]:
            best = (float(d[i, j]), start + int(i), int(j))
    return best


def _tree(rings: list[list[np.ndarray]], keep=None) -> tuple[list, list]:
    """Prim's shortest-bridge tree over groups of rings, from group 0.

    A bridge enters a group at its first ring and may leave a group already in the tree from
    any of its rings (an island in a hole joins at the hole).

    Args:
        rings: per group, its rings (the first is where bridges enter).
        keep: (group, pixels its bridge paints: the larger of its x and y extent) -> whether to
            attach the group; None attaches all.

    Returns:
        (edges [((group, ring in it), vertex, child group, vertex on its first ring)], left-out groups).
    """
    edges, dropped = [], []
    best = {g: (np.inf, 0, 0, (0, 0)) for g in range(1, len(rings))}

    def offer(g):
        for other in best:
            for q, ring in enumerate(rings[g]):
                d2, i, j = _closest(ring, rings[other][0])
                if d2 < best[other][0]:
                    best[other] = (d2, i, j, (g, q))

    offer(0)
    while best:
        g = min(best, key=lambda k: best[k][0])
        _, i, j, (pg, q) = best.pop(g)
        if keep is not None and not keep(g, float(np.abs(rings[pg][q][i] - rings[g][0][j]).max())):
            dropped.append(g)
            continue
        edges.append(((pg, q), i, g, j))
        offer(g)
    return edges, dropped


def _walk(rings: list[np.ndarray], edges: list) -> np.ndarray:
    """One closed walk round ring 0 from its vertex 0 that detours round each child ring where its
    bridge leaves (out along the bridge, round the child, back to the same vertex)."""
    kids = {}
    for parent, i, child, j in edges:
        kids.setdefault((parent, i), []).append((child, j))

    def visit(r, entry):
        n = len(rings[r])
        for step in range(n + 1):
            k = (entry + step) % n
            yield r, k, None
            if step < n:
                for child in kids.get((r, k), ()):
                    yield r, k, child

    out, stack = [], [visit(0, 0)]
    while stack:  # an explicit stack: a chain of many small parts must not hit the recursion limit
        item = next(stack[-1], None)
        if item is None:
            stack.pop()
            continue
        r, k, child = item
        if child is None:
            out.append(rings[r][k])
        else:
            stack.append(iter([(r, k, None)]))  # back on this vertex once the child is walked
            stack.append(visit(*child))
    return np.asarray(out, float)


def join_rings(mask: np.ndarray, drop_small_parts: bool = True) -> tuple[np.ndarray, int]:
    """One closed polygon of ``mask`` for ``fillPoly`` (module docstring) and the number of parts left out.

    Args:
        drop_small_parts: leave out a part with fewer pixels than its bridge paints (the
            converter's choice); False keeps every part (pycocotools then fills exactly ``mask``).

    Returns:
        ((M, 2) float vertices, the first repeated at the end, empty for an empty mask; parts left out).
    """
    groups = group_rings(mask)
    if not groups:
        return np.zeros((0, 2)), 0
    parts = [[inset_ring(r) for r in (outer, *holes)] for outer, holes in groups]
    pixels = [signed_area(o) + sum(signed_area(h) for h in hs) for o, hs in groups]
    part_edges, dropped = _tree(parts, (lambda p, length: pixels[p] > length) if drop_small_parts else None)
    kept = [0] + [child for _, _, child, _ in part_edges]
    rings, first, edges = [], {}, []
    for p in kept:
        first[p] = len(rings)
        hole_edges, _ = _tree([[r] for r in parts[p]])  # holes join within their part
        edges += [(first[p] + a, i, first[p] + b, j) for (a, _), i, b, j in hole_edges]
        rings += parts[p]
    edges += [(first[pg] + q, i, first[child], j) for (pg, q), i, child, j in part_edges]
    return _walk(rings, edges), len(dropped)


def mask_to_yolo_polygon(mask: np.ndarray, drop_small_parts: bool = True) -> np.ndarray:
    """(M, 2) vertices of the one polygon ``join_rings`` makes of ``mask``; empty for an empty mask."""
    return join_rings(mask, drop_small_parts)[0]


def _number(v: float) -> str:
    text = f"{v:.6f}".rstrip("0").rstrip(".")
    return text if text not in ("", "-0") else "0"


def label_line(class_index: int, polygon: np.ndarray, width: int, height: int) -> str:
    """``class x1 y1 x2 y2 ...`` with coordinates normalised by the image size (0..1)."""
    xy = np.asarray(polygon, float) / np.array([width, height], float)
    return " ".join([str(int(class_index))] + [_number(v) for v in xy.reshape(-1)])


def data_yaml(splits: dict, names: list[str], comment: str) -> str:
    """Ultralytics ``data.yaml``: the split image folders and ``names``, without a ``path:`` key.

    Without ``path:`` Ultralytics resolves the folders relative to the yaml file's own folder,
    so the converted folder can be moved, copied or unpacked anywhere. Strings are written
    JSON-quoted, which YAML reads as double-quoted scalars.

    Args:
        splits: {"train": "images/train", "val": "images/val"}, relative to the yaml's folder.
        names: class names, index = class id.
    """
    lines = [f"# {comment}"]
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
        out: the folder being built: ``place(src, rel)``, ``write(rel, content, listed=True)``.
        warnings: a list that gets what a user should know (no val split, parts left out).
    """
    index, names = class_names(view, splits)
    for split in splits:
        n_images = n_lines = skipped = 0
        left_out = []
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
                polygon, dropped = join_rings(mask)
                if dropped:
                    left_out.append(f"annotation {a.get('id')} ({dropped})")
                lines.append(label_line(index[a.get("category_id", 1)], polygon, int(im["width"]), int(im["height"])))
            out.write(f"labels/{split}/{stem}.txt", "".join(line + "\n" for line in lines), listed=False)
            n_images, n_lines = n_images + 1, n_lines + len(lines)
        if log:
            log(f"{split}: {n_images} images, {n_lines} {masks} polygons -> images/{split}/, labels/{split}/"
                + (f" ({skipped} empty masks left out)" if skipped else ""))
        if left_out and warnings is not None:
            warnings.append(f"{split}: {len(left_out)} polygons leave out parts smaller than the bridge that would "
                            f"join them (annotation id (parts): {', '.join(left_out[:10])}"
                            f"{' ...' if len(left_out) > 10 else ''})")
    folders = {s: f"images/{s}" for s in splits}
    if "val" not in folders:  # Ultralytics requires a val entry
        folders["val"] = folders[splits[0]]
        if warnings is not None:
            warnings.append(f"data.yaml: no val split converted; val names {folders['val']}")
    folders.setdefault("train", folders["val"])
    out.write("data.yaml", data_yaml({"train": folders["train"], "val": folders["val"]}, names,
                                     f"written by python -m pipeline.convert --to yolo-seg ({masks} masks)"))
