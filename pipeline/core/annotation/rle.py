"""COCO mask encodings over pycocotools, for the renderer, the checker and the trainer alike.

pycocotools wants Fortran-ordered uint8 masks and returns bytes counts, numpy uint32
areas and float boxes; these wrappers hide that so every record is plain JSON. Every
function that reads an RLE takes any of its forms: compressed with str or bytes counts,
or uncompressed (list counts). :func:`decode_checked` validates an RLE before pycocotools
touches it (pycocotools decodes without bounds checks) and is what readers of untrusted
files use.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

__all__ = ["encode_rle", "decode_rle", "rle_area", "rle_bbox", "mask_bbox", "polygons_to_rle", "to_rle",
           "encode_mask", "decode_mask", "decode_checked", "checked_rle", "string_counts"]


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


def _compressed(rle: dict) -> dict:
    """pycocotools' own form (bytes counts) of any RLE form."""
    counts = rle["counts"]
    if isinstance(counts, list):
        return mask_utils.frPyObjects(rle, *rle["size"])
    if isinstance(counts, str):
        counts = counts.encode("ascii")
    return {"size": [int(s) for s in rle["size"]], "counts": counts}


def rle_area(rle: dict) -> int:
    """Pixel count of an RLE in any form."""
    return int(mask_utils.area(_compressed(rle)))


def rle_bbox(rle: dict) -> tuple[float, float, float, float]:
    """COCO ``(x, y, w, h)`` of an RLE in any form (w = xmax - xmin + 1)."""
    return tuple(float(v) for v in mask_utils.toBbox(_compressed(rle)))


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
        return _compressed(segm)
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


decode_mask = decode_rle  # the trainer's name for it


def string_counts(s: str) -> list[int]:
    """Run lengths of a compressed-RLE counts string (pycocotools' rleFrString), validated.

    pycocotools decodes without bounds checks, so counts that overrun the mask would write
    past its buffer; parsing them here first lets a reader reject them safely.

    Raises:
        ValueError: on a character outside the alphabet, a truncated number or a negative run.
    """
    counts, p = [], 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            if p >= len(s):
                raise ValueError("counts string ends inside a number")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise ValueError(f"character {s[p]!r} is not RLE alphabet")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p, k = p + 1, k + 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        if x < 0:
            raise ValueError(f"negative run length {x} at run {len(counts)}")
        counts.append(x)
    return counts


def decode_checked(rle, height: int, width: int) -> tuple[np.ndarray | None, str]:
    """Decode one RLE after checking it describes a ``height`` x ``width`` mask.

    Returns:
        ((H, W) bool mask, "") or (None, what is wrong).
    """
    rle, problem = checked_rle(rle, height, width)
    return (mask_utils.decode(rle).astype(bool), "") if rle is not None else (None, problem)


def checked_rle(rle, height: int, width: int) -> tuple[dict | None, str]:
    """One RLE read from disk, checked as :func:`decode_checked` checks it, in the form
    pycocotools' area and merge take, for readers that count pixels without decoding.

    Returns:
        (RLE dict, "") or (None, what is wrong).
    """
    if not isinstance(rle, dict) or "counts" not in rle or "size" not in rle:
        return None, f"is not an RLE dict with size and counts (got {type(rle).__name__})"
    size = rle["size"]
    if not (isinstance(size, list) and len(size) == 2) or [size[0], size[1]] != [height, width]:
        return None, f"has size {size}, image is {height}x{width} (h x w)"
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in size):
        return None, f"has size {size}, not two non-negative integers"
    counts = rle["counts"]
    try:
        if isinstance(counts, list):
            if not all(isinstance(c, int) and not isinstance(c, bool) for c in counts):
                raise ValueError("run lengths that are not integers")
            runs = list(counts)
            if any(c < 0 for c in runs):
                raise ValueError("negative run length")
            if sum(runs) == height * width:
                rle = mask_utils.frPyObjects({"size": size, "counts": runs}, height, width)
        elif isinstance(counts, (str, bytes)):
            text = counts.decode("ascii") if isinstance(counts, bytes) else counts
            runs = string_counts(text)
            rle = {"size": size, "counts": text.encode("ascii")}
        else:
            raise ValueError(f"counts of type {type(counts).__name__}")
    except (ValueError, UnicodeError, TypeError, OverflowError) as exc:
        return None, f"does not decode ({exc})"
    if sum(runs) != height * width:
        return None, f"run lengths sum to {sum(runs)} pixels, image has {height * width}"
    return rle, ""


def mask_bbox(mask: np.ndarray) -> list:
    """COCO ``[x, y, w, h]`` of a mask's pixels (w = xmax - xmin + 1); zeros when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    x0, y0 = int(xs.min()), int(ys.min())
    return [float(x0), float(y0), float(xs.max() - x0 + 1), float(ys.max() - y0 + 1)]
