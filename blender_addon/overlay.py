"""The Render Preview overlay: visible, occluded and amodal outline of every object on the RGB.

Pure numpy, so it is tested without Blender.
"""

from __future__ import annotations

import colorsys

import numpy as np

__all__ = ["object_colors", "outline", "compose_overlay"]


def object_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct, saturated colours (golden-ratio hues)."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    return np.array([[round(255 * c) for c in colorsys.hsv_to_rgb(h, 0.85, 1.0)] for h in hues],
                    np.uint8).reshape(n, 3)


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels of ``mask`` with a 4-neighbour outside it (image borders count as outside)."""
    p = np.pad(mask, 1, constant_values=False)
    inner = p[1:-1, 1:-1] & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return mask & ~inner


def compose_overlay(rgb: np.ndarray, masks: list, stripe_px: int = 4) -> np.ndarray:
    """Draw each object's masks over a dimmed copy of the image.

    Visible pixels get the object's colour at half strength, occluded pixels (amodal but
    not visible) diagonal stripes of it, and the amodal mask a full-strength outline.

    Args:
        rgb: (H, W, 3) uint8.
        masks: pipeline.core.masks.ObjectMasks per object (visible, amodal, occluded: (H, W) bool).
    Returns:
        (H, W, 3) uint8.
    """
    out = rgb.astype(np.float32) * 0.5
    h, w = rgb.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    stripes = ((xx + yy) // max(stripe_px, 1)) % 2 == 0
    colors = object_colors(len(masks)).astype(np.float32)
    for m, c in zip(masks, colors):
        hatch = m.occluded & stripes
        out[hatch] = 0.35 * out[hatch] + 0.65 * c
        out[m.visible] = 0.5 * out[m.visible] + 0.5 * c
    for m, c in zip(masks, colors):
        out[outline(m.amodal)] = c
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
