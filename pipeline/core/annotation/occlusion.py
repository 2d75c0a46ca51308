"""The occlusion rule, once: an annotation's mask fields and occlusion rate from (amodal,
visible), and the occlusion-rate bins.

The occlusion rate is |occluded| / |amodal| with occluded = amodal and not visible (0.0 for an
empty amodal mask). Every writer of an annotation record (the renderer's
``annotations.build_annotations``, the predictor, the toy set) takes its mask fields from
:func:`mask_fields`, and every reader that bins a rate (the checker, the trainer's metrics, the
benchmarks) uses the edges below (REFERENCE.md sections 1 and 3):

============== ================ ======================================================
bin            rate             used by
============== ================ ======================================================
non_occluded   <= 0.1 %         the evaluation only (mIoU_O leaves these instances out)
low            < 20 %           the dataset's histogram: from 0; the evaluation: above 0.1 %
medium         20 % to < 50 %   both
high           >= 50 %          both (up to 100 %)
============== ================ ======================================================

So a rate has the same bin in both, except that the evaluation splits "non_occluded" out of
the dataset's "low" bin (:func:`dataset_bin`, :func:`evaluation_bin`).
"""

from __future__ import annotations

import numpy as np

from .rle import encode_rle, mask_bbox

__all__ = ["NON_OCCLUDED_MAX_RATE", "LOW_MAX_RATE", "MEDIUM_MAX_RATE", "OCCLUSION_BINS", "PAPER_BIN_SHARES",
           "EVALUATION_BINS", "rate", "occlusion_rate", "dataset_bin", "evaluation_bin", "dataset_bin_counts", "mask_fields"]

NON_OCCLUDED_MAX_RATE = 0.001  # rate <= 0.1 %: not occluded (the evaluation's bin)
LOW_MAX_RATE = 0.2             # low < 20 % <= medium
MEDIUM_MAX_RATE = 0.5          # medium < 50 % <= high
# The paper's dataset bins: (name, from, below; the last one includes 1.0).
OCCLUSION_BINS = (("low", 0.0, LOW_MAX_RATE), ("medium", LOW_MAX_RATE, MEDIUM_MAX_RATE), ("high", MEDIUM_MAX_RATE, 1.0))
# The percent of ViTA-SimData's instances in each (REFERENCE.md section 1).
PAPER_BIN_SHARES = {"low": 43.50, "medium": 33.69, "high": 22.81}
# The evaluation's bins of mIoU_O, in order.
EVALUATION_BINS = ("non_occluded", "low", "medium", "high")


def rate(occluded_px, amodal_px) -> float:
    """|occluded| / |amodal| from the two pixel counts; 0.0 when the amodal mask is empty."""
    occluded_px, amodal_px = int(occluded_px), int(amodal_px)
    return occluded_px / amodal_px if amodal_px else 0.0


def occlusion_rate(amodal: np.ndarray, visible: np.ndarray) -> float:
    """|amodal and not visible| / |amodal| of two (H, W) bool masks; 0.0 for an empty amodal mask."""
    return rate(np.logical_and(amodal, ~visible).sum(), amodal.sum())


def dataset_bin(value: float) -> str:
    """The ``OCCLUSION_BINS`` name of a rate (a fraction); 100 % (and anything above) is high."""
    for name, lo, hi in OCCLUSION_BINS:
        if lo <= value < hi:
            return name
    return OCCLUSION_BINS[-1][0]


def evaluation_bin(value: float) -> str:
    """The ``EVALUATION_BINS`` name of a rate (a fraction)."""
    if value <= NON_OCCLUDED_MAX_RATE:
        return "non_occluded"
    if value < LOW_MAX_RATE:
        return "low"
    if value < MEDIUM_MAX_RATE:
        return "medium"
    return "high"


def dataset_bin_counts(rates) -> dict:
    """{bin name: how many of ``rates`` it holds} over ``OCCLUSION_BINS``, as :func:`dataset_bin`
    bins each rate (vectorised for the benchmarks' millions of rates)."""
    r = np.asarray(rates, dtype=float)
    low, medium = r < LOW_MAX_RATE, (r >= LOW_MAX_RATE) & (r < MEDIUM_MAX_RATE)
    return {"low": int(low.sum()), "medium": int(medium.sum()), "high": int(r.size - low.sum() - medium.sum())}


def mask_fields(amodal: np.ndarray, visible: np.ndarray, occluded: np.ndarray | None = None) -> dict:
    """An annotation's mask fields, in the exporter's key order (docs/dataset.md).

    ``segmentation`` / ``area`` / ``bbox`` are amodal, then ``visible_mask`` / ``visible_bbox`` /
    ``visible_area``, ``occluded_mask`` / ``occluded_area``, ``occlude_rate`` = ``occluded_rate``
    (COCOA-cls and UOAIS names) and ``inmodal_seg`` / ``inmodal_bbox`` (KINS-COCO names); masks
    as compressed RLE with string counts.

    Args:
        amodal, visible: (H, W) bool masks.
        occluded: the occluded mask when it is not ``amodal & ~visible`` (a dual head's own
            output); the rate is then |occluded| / |amodal|.
    """
    if occluded is None:
        occluded = amodal & ~visible
    visible_rle, visible_bbox = encode_rle(visible), mask_bbox(visible)
    occlude_rate = rate(occluded.sum(), amodal.sum())
    return {
        "segmentation": encode_rle(amodal),
        "area": int(amodal.sum()),
        "bbox": mask_bbox(amodal),
        "visible_mask": visible_rle,
        "visible_bbox": visible_bbox,
        "visible_area": int(visible.sum()),
        "occluded_mask": encode_rle(occluded),
        "occluded_area": int(occluded.sum()),
        "occlude_rate": occlude_rate,
        "occluded_rate": occlude_rate,
        "inmodal_seg": visible_rle,
        "inmodal_bbox": visible_bbox,
    }
