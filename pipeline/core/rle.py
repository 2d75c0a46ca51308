"""COCO run-length encoding helpers over pycocotools, with JSON-ready types.

pycocotools wants Fortran-ordered uint8 masks and returns bytes counts, numpy uint32
areas and float boxes; these wrappers hide that so every record is plain JSON.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

__all__ = ["encode_rle", "decode_rle", "rle_area", "mask_bbox", "polygons_to_rle"]


def encode_rle(mask: np.ndarray) -> dict:
    """Compressed RLE with string counts, as UOAIS and pycocotools' loadRes expect.

    Args:
        mask: (H, W) bool or 0/1 array.
    """
    if mask.ndim != 2:
        raise ValueError(f"encode_rle needs an (H, W) mask, got shape {mask.shape}")
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def decode_rle(rle: dict) -> np.ndarray:
    """(H, W) bool mask from a compressed (str or bytes counts) or uncompressed (list counts) RLE."""
    if isinstance(rle.get("counts"), list):
        rle = mask_utils.frPyObjects(rle, *rle["size"])
    elif isinstance(rle.get("counts"), str):
        rle = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    return mask_utils.decode(rle).astype(bool)


def polygons_to_rle(polygons: list, height: int, width: int) -> dict:
    """Merge COCO polygons ``[[x0, y0, x1, y1, ...], ...]`` into one compressed RLE."""
    rles = mask_utils.frPyObjects(polygons, height, width)
    rle = mask_utils.merge(rles) if isinstance(rles, list) else rles
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def rle_area(rle: dict) -> int:
    return int(mask_utils.area({"size": rle["size"], "counts": rle["counts"].encode("ascii")}
                               if isinstance(rle["counts"], str) else rle))


def mask_bbox(mask: np.ndarray) -> list:
    """COCO ``[x, y, w, h]`` of a mask's pixels (w = xmax - xmin + 1); zeros when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    x0, y0 = int(xs.min()), int(ys.min())
    return [float(x0), float(y0), float(xs.max() - x0 + 1), float(ys.max() - y0 + 1)]
