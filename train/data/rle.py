"""The trainer's name for the one RLE module, ``pipeline/core/annotation/rle.py`` (kept so old imports work)."""

from pipeline.core.annotation.rle import (decode_checked, decode_mask, encode_mask, mask_bbox, rle_area, rle_bbox,  # noqa: F401
                               to_rle)

__all__ = ["to_rle", "encode_mask", "decode_mask", "decode_checked", "rle_bbox", "rle_area", "mask_bbox"]
