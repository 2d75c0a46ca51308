"""Mask algebra: visible, amodal and occluded masks and the relations between objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .occlusion import rate

__all__ = ["ObjectMasks", "derive_masks", "occluders"]


@dataclass(frozen=True)
class ObjectMasks:
    """One object's masks in one image.

    Attributes:
        visible: (H, W) bool, pixels where the object is the first surface hit.
        amodal: (H, W) bool, the object's whole silhouette; a superset of ``visible``.
        occluded: (H, W) bool, ``amodal & ~visible``.
    """

    visible: np.ndarray
    amodal: np.ndarray
    occluded: np.ndarray

    @property
    def occlusion_rate(self) -> float:
        """|occluded| / |amodal|, 0 for an empty amodal mask (``occlusion.rate``)."""
        return rate(self.occluded.sum(), self.amodal.sum())


def derive_masks(instance_ids: np.ndarray, amodal_masks: np.ndarray, pass_indices) -> list[ObjectMasks]:
    """Per-object masks from one render's passes.

    Args:
        instance_ids: (H, W) int32 Object Index pass of the photoreal render, 0 = bin or background.
        amodal_masks: (K, H, W) bool, object k's silhouette with everything else removed.
        pass_indices: K ints, the Object Index each amodal mask belongs to.

    The amodal mask is united with the visible one: both are sampled at pixel centres, so
    they agree except where the first sample's filter jitter crosses an edge, and the
    union makes "visible is inside amodal" hold by construction.
    """
    out = []
    for k, idx in enumerate(pass_indices):
        visible = instance_ids == idx
        amodal = amodal_masks[k] | visible
        out.append(ObjectMasks(visible=visible, amodal=amodal, occluded=amodal & ~visible))
    return out


def occluders(instance_ids: np.ndarray, masks: ObjectMasks, own_index: int) -> tuple[list[int], int]:
    """Which Object Index values cover this object's hidden part.

    Returns:
        (sorted pass indices of the objects in front, pixel count hidden by the bin or
        anything that is not an object).
    """
    ids = instance_ids[masks.occluded]
    front = sorted(int(i) for i in np.unique(ids) if i != 0 and i != own_index)
    return front, int((ids == 0).sum())
