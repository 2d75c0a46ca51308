"""ViTA-Seg's evaluation metrics on full-resolution masks (REFERENCE.md section 3).

- mIoU_A: mean IoU(P, A) over all instances; IoU is 1 when the union is empty.
- mIoU_V: a coverage, |P and V and A| / |V| (1 when V is empty).
- mIoU_O: IoU(O_pred, A and not V) over instances whose occlusion rate is above 0.1 %;
  O_pred is the dual head's occluded output, or P and not V for a single head.
- Bins of the occlusion rate: non-occluded <= 0.1 %, low 0.1-20 %, medium 20-50 %, high >= 50 %.

C2F-Seg's variant (``protocol="c2f"``): O_pred is always P and not V, averaged over instances
with a non-empty occluded ground truth; no visible metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The occlusion rule and the bins are pipeline/core/annotation/occlusion.py's (one home for the checker, the
# metrics, the predictor, the toy set, the converters and the benchmarks).
from pipeline.core.annotation.occlusion import EVALUATION_BINS as BINS  # noqa: F401  (the trainer's name)
from pipeline.core.annotation.occlusion import NON_OCCLUDED_MAX_RATE, occlusion_rate
from pipeline.core.annotation.occlusion import evaluation_bin as occlusion_bin

PROTOCOLS = ("vita", "c2f")


def iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU of two (H, W) bool masks; 1.0 when both are empty."""
    union = np.logical_or(pred, gt).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(pred, gt).sum() / union)


def visible_coverage(pred: np.ndarray, visible: np.ndarray, amodal: np.ndarray) -> float:
    """|P and V and A| / |V| of (H, W) bool masks; 1.0 when V is empty."""
    n = visible.sum()
    if n == 0:
        return 1.0
    return float(np.logical_and.reduce([pred, visible, amodal]).sum() / n)


@dataclass(frozen=True)
class InstanceScore:
    """Per-instance scores, all fractions in [0, 1].

    Attributes:
        iou_amodal: IoU(P, A).
        coverage_visible: |P and V and A| / |V|.
        iou_occluded: IoU(O_pred, A and not V).
        rate: ground-truth occlusion rate.
        has_occluded_gt: A and not V is non-empty.
    """

    iou_amodal: float
    coverage_visible: float
    iou_occluded: float
    rate: float
    has_occluded_gt: bool


def score_instance(
    pred_amodal: np.ndarray,
    pred_occluded: np.ndarray | None,
    amodal: np.ndarray,
    visible: np.ndarray,
    protocol: str = "vita",
) -> InstanceScore:
    """Score one instance.

    Args:
        pred_amodal: (H, W) bool, thresholded full-resolution prediction.
        pred_occluded: (H, W) bool occluded prediction of a dual head, or None (single head).
        amodal: (H, W) bool ground truth.
        visible: (H, W) bool ground truth.
        protocol: ``"vita"`` or ``"c2f"``.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; choose one of {PROTOCOLS}")
    occ_gt = amodal & ~visible
    if protocol == "c2f" or pred_occluded is None:
        pred_occluded = pred_amodal & ~visible
    return InstanceScore(
        iou_amodal=iou(pred_amodal, amodal),
        coverage_visible=visible_coverage(pred_amodal, visible, amodal),
        iou_occluded=iou(pred_occluded, occ_gt),
        rate=occlusion_rate(amodal, visible),
        has_occluded_gt=bool(occ_gt.any()),
    )


def _mean_pct(values) -> float | None:
    return round(100.0 * float(np.mean(values)), 4) if len(values) else None


def summarise(scores: list[InstanceScore], protocol: str = "vita") -> dict:
    """Aggregate instance scores into the paper's table entries (percent).

    Returns:
        ``{"mIoU_A", "mIoU_V" (None for c2f), "mIoU_O", "n_instances", "n_occluded",
        "bins": {bin: {"mIoU_O", "mIoU_A", "count", "share"}}}``; a mean over nothing is None.
    """
    if protocol == "c2f":
        occluded = [s for s in scores if s.has_occluded_gt]
    else:
        occluded = [s for s in scores if s.rate > NON_OCCLUDED_MAX_RATE]
    bins = {}
    for name in BINS:
        members = [s for s in scores if occlusion_bin(s.rate) == name]
        bins[name] = {
            "mIoU_O": _mean_pct([s.iou_occluded for s in members]),
            "mIoU_A": _mean_pct([s.iou_amodal for s in members]),
            "count": len(members),
            "share": round(100.0 * len(members) / len(scores), 2) if scores else None,
        }
    return {
        "mIoU_A": _mean_pct([s.iou_amodal for s in scores]),
        "mIoU_V": None if protocol == "c2f" else _mean_pct([s.coverage_visible for s in scores]),
        "mIoU_O": _mean_pct([s.iou_occluded for s in occluded]),
        "n_instances": len(scores),
        "n_occluded": len(occluded),
        "bins": bins,
    }
