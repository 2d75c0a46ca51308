"""The add-on's overlays, painted by the pipeline's one overlay painter (pipeline/core/checks/pictures.py).

Render Preview and the dataset browser show the same picture ``pipeline.check`` writes:
visible tint, occluded hatching drawn over the occluder, amodal outline, in the same colours.
"""

from __future__ import annotations

import numpy as np

from ._pipeline import pipeline

__all__ = ["compose_overlay", "LAYERS"]

LAYERS = ("visible", "occluded", "amodal")


def compose_overlay(rgb: np.ndarray, masks: list, ids=None, layers=LAYERS, min_width: int = 512) -> np.ndarray:
    """(H * s, W * s, 3) uint8: ``masks`` (pipeline.core.annotation.masks.ObjectMasks) over ``rgb``, enlarged by
    the whole factor s that makes it at least ``min_width`` px wide, ids written on the objects."""
    pictures = pipeline("core.checks.pictures")
    ids = list(range(1, len(masks) + 1)) if ids is None else list(ids)
    instances = [(i, m.amodal, m.visible) for i, m in zip(ids, masks)]
    return np.asarray(pictures.overlay_image(rgb, instances, min_width=min_width, layers=layers).convert("RGB"))
