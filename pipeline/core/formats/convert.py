"""Annotation files in the formats other amodal code reads, built from an exported dataset.

Polygons come from exact boundary tracing: every ring runs along pixel edges (vertices on
pixel corners), which pycocotools' polygon rasteriser (``frPyObjects``) fills back to the
very same pixels. COCO polygons cannot hold holes or several parts in one list entry, so
a ring's holes are joined to it by a zero-width "keyhole" bridge (there and back along the
same segment); under the even-odd fill pycocotools uses, the bridge cancels and the hole
stays empty. Rasterisers that also paint polygon edges (OpenCV's ``fillPoly``) would fill
the one-pixel bridge line.

Formats (REFERENCE.md section 4; folder layouts and side files: ``convert_targets.py``):

- COCOA regions (``to_cocoa_regions``): one annotation per image holding ``regions``,
  each with ``segmentation`` (one flat polygon of the whole amodal mask: every part and
  hole bridged into it), ``visible_mask`` (RLE, only when occluded), ``invisible_mask``
  (RLE of the occluded part, always present, empty when not occluded), ``occlude_rate``,
  ``order``, ``isStuff`` 0, ``name`` (the object family), ``area``; plus ``size`` (region
  count) and ``depth_constraint``.
- COCOA-cls (``to_cocoa_cls``): one annotation per object, ``segmentation`` and
  ``visible_mask`` RLE, amodal ``bbox``, ``invisible_mask``, ``occlude_rate``.
- KINS-2020 (``to_kins``): one annotation per object with ``a_segm`` / ``i_segm`` (lists of
  polygons, one per 4-connected part, holes bridged), integer ``a_bbox`` / ``i_bbox``,
  ``a_area``, ``i_area``, ``category_id``, ``iscrowd``.
- KINS-COCO as AISFormer writes it (``to_kins(..., style="aisformer")``): ``segmentation`` /
  ``inmodal_seg`` RLE, ``bbox`` / ``inmodal_bbox``, ``area`` / ``inmodal_area``.
"""

from __future__ import annotations

import os

import numpy as np

from ..annotation.occlusion import occlusion_rate
from ..annotation.rle import decode_checked, encode_rle, mask_bbox
from ..base.runner import BadInput  # the dataset, the target or the output folder cannot be used as given (exit 2)
from ..folder.dataset import DatasetView

__all__ = ["BadInput", "RIGHT_TURN", "trace_rings", "signed_area", "group_rings", "mask_to_polygons", "mask_to_polygon",
           "decoded_instances", "to_cocoa_regions", "to_cocoa_cls", "KINS_STYLES", "to_kins"]


# {step direction: the direction to its right} on screen (y down); rings keep the foreground there.
RIGHT_TURN = {(1, 0): (0, 1), (0, 1): (-1, 0), (-1, 0): (0, -1), (0, -1): (1, 0)}


def trace_rings(mask: np.ndarray) -> list[np.ndarray]:
    """Closed boundary rings of a mask along pixel edges.

    Rings keep the foreground on their right (clockwise on screen for outer boundaries,
    anticlockwise for holes); at a corner where two pixels touch diagonally the trace turns
    right, so the parts it separates are 4-connected.

    Args:
        mask: (H, W) bool.

    Returns:
        (N, 2) int arrays of (x, y) pixel-corner vertices, corners only (no collinear points).
    """
    ys0, xs0 = np.nonzero(mask)
    if len(xs0) == 0:
        return []
    oy, ox = int(ys0.min()), int(xs0.min())
    m = np.pad(mask[oy:ys0.max() + 1, ox:xs0.max() + 1].astype(bool), 1)
    c = m[1:-1, 1:-1]
    out = {}
    for d, free, (sx, sy) in (((1, 0), ~m[:-2, 1:-1], (0, 0)), ((0, 1), ~m[1:-1, 2:], (1, 0)),
                              ((-1, 0), ~m[2:, 1:-1], (1, 1)), ((0, -1), ~m[1:-1, :-2], (0, 1))):
        ys, xs = np.nonzero(c & free)
        for x, y in zip((xs + sx + ox).tolist(), (ys + sy + oy).tolist()):
            out.setdefault((x, y), []).append(d)
    rings = []
    for start in sorted(out, key=lambda v: (v[1], v[0])):
        if not out.get(start):
            continue
        d = out[start].pop()
        verts, v = [start], (start[0] + d[0], start[1] + d[1])
        while v != start:
            choices = out[v]
            r = RIGHT_TURN[d]
            nd = r if r in choices else choices[0]
            choices.remove(nd)
            if nd != d:
                verts.append(v)
            d, v = nd, (v[0] + nd[0], v[1] + nd[1])
        if len(verts) > 1 and (verts[-1][0] == start[0] == verts[1][0] or verts[-1][1] == start[1] == verts[1][1]):
            verts = verts[1:]  # the start lay mid-edge
        rings.append(np.asarray(verts, int))
    return rings


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area of a ring of (x, y) vertices; positive for ``trace_rings``' outer rings (y down)."""
    x, y = ring[:, 0].astype(float), ring[:, 1].astype(float)
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _contains(ring: np.ndarray, px: float, py: float) -> bool:
    """Even-odd point-in-polygon test (the point is a pixel centre, never on an edge)."""
    x0, y0 = ring[:, 0].astype(float), ring[:, 1].astype(float)
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    return bool(np.count_nonzero(crosses & (px < xc)) % 2)


def group_rings(mask: np.ndarray) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """[(outer ring, [its holes])] of ``trace_rings(mask)``, one per 4-connected part, largest outer ring first."""
    rings = trace_rings(mask)
    outers = [r for r in rings if signed_area(r) > 0]
    holes = [r for r in rings if signed_area(r) < 0]
    groups = [(o, []) for o in sorted(outers, key=lambda r: -signed_area(r))]
    for h in holes:
        # The foreground pixel to the right of the hole's first edge belongs to the part
        # whose outer ring is the smallest one containing it.
        (x, y), (nx, ny) = h[0], h[1]
        d = (int(np.sign(nx - x)), int(np.sign(ny - y)))
        r = RIGHT_TURN[d]
        px, py = x + 0.5 * d[0] + 0.5 * r[0], y + 0.5 * d[1] + 0.5 * r[1]
        owners = [g for g in groups if _contains(g[0], px, py)]
        min(owners, key=lambda g: signed_area(g[0]))[1].append(h)
    return groups


def _bridged(outer: np.ndarray, inner: list[np.ndarray]) -> list[float]:
    """One flat polygon: ``outer``, then each ring of ``inner`` reached from outer[0] and back."""
    pts = [outer, outer[:1]]
    for ring in inner:
        pts += [ring, ring[:1], outer[:1]]
    return [float(v) for v in np.concatenate(pts).reshape(-1)]


def mask_to_polygons(mask: np.ndarray) -> list[list[float]]:
    """COCO polygons ``[[x0, y0, x1, y1, ...], ...]``, one per 4-connected part, holes bridged in.

    ``pycocotools.mask.frPyObjects(polys, H, W)`` merged gives back exactly ``mask``.
    """
    return [_bridged(o, hs) for o, hs in group_rings(mask)]


def mask_to_polygon(mask: np.ndarray) -> list[float]:
    """The whole mask as one flat polygon ``[x0, y0, ...]`` (every part and hole bridged to the largest part).

    Empty masks give an empty list.
    """
    groups = group_rings(mask)
    if not groups:
        return []
    (first, first_holes), rest = groups[0], groups[1:]
    return _bridged(first, first_holes + [r for o, hs in rest for r in (o, *hs)])


def _decoded(im: dict, ann: dict, key: str) -> np.ndarray:
    m, why = decode_checked(ann.get(key), im["height"], im["width"])
    if m is None:
        raise BadInput(f"image {im.get('id')} annotation {ann.get('id')}: {key} {why}; "
                         f"run python -m pipeline.check on the dataset")
    return m


def decoded_instances(view: DatasetView, split: str):
    """Yield (image entry, [(annotation, amodal, visible), ...]) with both masks decoded and checked.

    Raises:
        BadInput: naming the image and annotation of a mask that does not decode.
    """
    for im, rows in view.image_annotations(split):
        yield im, [(a, _decoded(im, a, "segmentation"), _decoded(im, a, "visible_mask")) for a in rows]


def _image_entry(im: dict, file_name: str) -> dict:
    return {"id": im["id"], "file_name": file_name, "width": im["width"], "height": im["height"]}


def _int_bbox(mask: np.ndarray) -> list[int]:
    return [int(v) for v in mask_bbox(mask)]


def _info(view: DatasetView, split: str, fmt: str) -> dict:
    info = dict((view.split_files.get(split) or {}).get("info") or {})
    info.update(split=split, format=fmt, converted_from=os.path.abspath(view.root))
    return info


def _categories(view: DatasetView, split: str) -> list[dict]:
    return (view.split_files.get(split) or {}).get("categories") or [
        {"id": 1, "name": "object", "supercategory": "object"}]


def to_cocoa_regions(view: DatasetView, split: str, file_name=os.path.basename) -> dict:
    """The split in the original COCOA regions format (module docstring).

    Args:
        file_name: maps our ``file_name`` (``images/<split>/<id>.png``) to the one written.
    """
    images, anns = [], []
    for im, rows in decoded_instances(view, split):
        images.append(_image_entry(im, file_name(im["file_name"])))
        regions = []
        for a, amodal, visible in sorted(rows, key=lambda r: r[0]["order"]):
            occluded = amodal & ~visible
            region = {"segmentation": mask_to_polygon(amodal), "area": int(amodal.sum()),
                      "occlude_rate": float(a["occlude_rate"]), "order": int(a["order"]),
                      "isStuff": 0, "name": a.get("family", "object"),
                      "invisible_mask": encode_rle(occluded)}
            if occluded.any():
                region["visible_mask"] = encode_rle(visible)
            regions.append(region)
        anns.append({"id": im["id"], "image_id": im["id"], "regions": regions, "size": len(regions),
                     "depth_constraint": im.get("depth_constraint", "")})
    return {"info": _info(view, split, "COCOA regions"), "licenses": [], "images": images, "annotations": anns}


def to_cocoa_cls(view: DatasetView, split: str, file_name=os.path.basename) -> dict:
    """The split as a flat COCOA-cls file (``COCO_amodal_*2014_with_classes.json``), one annotation per object.

    ``segmentation`` (amodal) and ``visible_mask`` are RLE dicts, which is what both ViTA-Seg's
    and C2F-Seg's COCOA loaders hand straight to ``pycocotools.mask.decode`` (a polygon
    ``segmentation`` would decode to an empty mask in ViTA-Seg's ``COCOADataset``);
    ``bbox`` is the amodal box (floats, as in COCO), ``invisible_mask`` the occluded part.
    """
    images, anns = [], []
    for im, rows in decoded_instances(view, split):
        images.append(_image_entry(im, file_name(im["file_name"])))
        for a, amodal, visible in rows:
            area = int(amodal.sum())
            anns.append({"id": a["id"], "image_id": im["id"], "category_id": a.get("category_id", 1),
                         "iscrowd": 0, "segmentation": encode_rle(amodal), "area": area,
                         "bbox": mask_bbox(amodal), "visible_mask": encode_rle(visible),
                         "visible_bbox": mask_bbox(visible), "invisible_mask": encode_rle(amodal & ~visible),
                         "occlude_rate": occlusion_rate(amodal, visible),
                         "order": int(a.get("order", 0))})
    return {"info": _info(view, split, "COCOA-cls"), "licenses": [], "categories": _categories(view, split),
            "images": images, "annotations": anns}


# KINS-style records: (format name, mask encoder, amodal keys, visible keys), each key triple
# naming the mask, its integer box and its pixel count.
KINS_STYLES = {
    "kins2020": ("KINS-2020", mask_to_polygons, ("a_segm", "a_bbox", "a_area"), ("i_segm", "i_bbox", "i_area")),
    "aisformer": ("KINS-COCO (AISFormer)", encode_rle, ("segmentation", "bbox", "area"),
                  ("inmodal_seg", "inmodal_bbox", "inmodal_area")),
}


def to_kins(view: DatasetView, split: str, file_name=os.path.basename, style: str = "kins2020") -> dict:
    """The split with KINS field names (module docstring); boxes and areas are integers, as in KINS.

    Args:
        style: a ``KINS_STYLES`` key: ``kins2020`` (``update_*_2020.json``: ``a_segm`` / ``i_segm``
            polygons) or ``aisformer`` (AISFormer's ``instances_*.json``: ``segmentation`` /
            ``inmodal_seg`` RLE, ``bbox`` / ``inmodal_bbox``).
    """
    fmt, encode, amodal_keys, visible_keys = KINS_STYLES[style]
    images, anns = [], []
    for im, rows in decoded_instances(view, split):
        images.append(_image_entry(im, file_name(im["file_name"])))
        for a, amodal, visible in rows:
            ann = {"id": a["id"], "image_id": im["id"], "category_id": a.get("category_id", 1), "iscrowd": 0}
            for keys, mask in ((amodal_keys, amodal), (visible_keys, visible)):
                ann.update(zip(keys, (encode(mask), _int_bbox(mask), int(mask.sum()))))
            anns.append(ann)
    return {"info": _info(view, split, fmt), "licenses": [], "categories": _categories(view, split),
            "images": images, "annotations": anns}
