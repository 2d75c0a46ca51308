"""COCO mask encodings over pycocotools: polygons, compressed and uncompressed RLE.

pycocotools wants Fortran-ordered uint8 arrays and returns bytes counts; these helpers
return plain JSON types where the result is written out.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils


def to_rle(segm, height: int, width: int) -> dict:
    """Any COCO segmentation as a compressed RLE with bytes counts (pycocotools' own form).

    Args:
        segm: polygons ``[[x0, y0, x1, y1, ...], ...]``, an uncompressed RLE (list counts) or a
            compressed RLE (str or bytes counts).
        height: image height in pixels (used for polygons and uncompressed RLE).
        width: image width in pixels.

    Raises:
        ValueError: for anything else.
    """
    if isinstance(segm, dict) and "counts" in segm:
        counts = segm["counts"]
        if isinstance(counts, list):
            return mask_utils.frPyObjects(segm, *segm["size"])
        if isinstance(counts, str):
            counts = counts.encode("ascii")
        return {"size": [int(s) for s in segm["size"]], "counts": counts}
    if isinstance(segm, list):
        polys = [p for p in segm if len(p) >= 6]
        if not polys:
            return encode_mask(np.zeros((height, width), bool), as_str=False)
        rles = mask_utils.frPyObjects(polys, height, width)
        return mask_utils.merge(rles)
    raise ValueError(f"unsupported segmentation of type {type(segm).__name__}")


def encode_mask(mask: np.ndarray, as_str: bool = True) -> dict:
    """Compressed RLE of an (H, W) bool mask; ``as_str`` gives JSON-ready string counts."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    counts = rle["counts"].decode("ascii") if as_str else rle["counts"]
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": counts}


def decode_mask(rle: dict) -> np.ndarray:
    """(H, W) bool mask from a compressed RLE (bytes or str counts)."""
    if isinstance(rle["counts"], str):
        rle = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    return mask_utils.decode(rle).astype(bool)


def rle_bbox(rle: dict) -> tuple[float, float, float, float]:
    """COCO ``(x, y, w, h)`` of a compressed RLE (w = xmax - xmin + 1)."""
    return tuple(float(v) for v in mask_utils.toBbox(rle))


def rle_area(rle: dict) -> int:
    """Pixel count of a compressed RLE."""
    return int(mask_utils.area(rle))


def mask_bbox(mask: np.ndarray) -> list[float]:
    """COCO ``[x, y, w, h]`` of an (H, W) bool mask; zeros when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    x0, y0 = int(xs.min()), int(ys.min())
    return [float(x0), float(y0), float(xs.max() - x0 + 1), float(ys.max() - y0 + 1)]
