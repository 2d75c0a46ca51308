"""COCO mask encodings over pycocotools: polygons, compressed and uncompressed RLE.

pycocotools wants Fortran-ordered uint8 arrays and returns bytes counts; these helpers
return plain JSON types where the result is written out.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

# The exporter's own helpers (pure numpy + pycocotools, no Blender): one implementation.
from pipeline.core.rle import decode_rle as decode_mask
from pipeline.core.rle import encode_rle, mask_bbox

__all__ = ["to_rle", "encode_mask", "decode_mask", "rle_bbox", "rle_area", "mask_bbox"]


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
    rle = encode_rle(mask)
    return rle if as_str else {"size": rle["size"], "counts": rle["counts"].encode("ascii")}


def rle_bbox(rle: dict) -> tuple[float, float, float, float]:
    """COCO ``(x, y, w, h)`` of a compressed RLE (w = xmax - xmin + 1)."""
    return tuple(float(v) for v in mask_utils.toBbox(rle))


def rle_area(rle: dict) -> int:
    """Pixel count of a compressed RLE."""
    return int(mask_utils.area(rle))
