"""Training losses: BCE (the paper) or BCE + Dice (the public code), per output."""

from __future__ import annotations

import torch
import torch.nn.functional as F

LOSS_KINDS = ("bce", "bce_dice")


def dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Soft Dice loss, averaged over the batch.

    Args:
        logits: (B, 1, S, S).
        target: (B, 1, S, S) in {0, 1}.
        eps: smoothing, so empty targets with empty predictions cost nothing.
    """
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    inter = (p * t).sum(1)
    return (1 - (2 * inter + eps) / (p.sum(1) + t.sum(1) + eps)).mean()


def mask_loss(logits: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """BCE on logits (the sigmoid is folded in, as it is numerically safer), plus Dice for ``bce_dice``."""
    loss = F.binary_cross_entropy_with_logits(logits.float(), target)
    if kind == "bce_dice":
        loss = loss + dice_loss(logits.float(), target)
    elif kind != "bce":
        raise ValueError(f"unknown loss kind {kind!r}; choose one of {LOSS_KINDS}")
    return loss


def vita_loss(
    outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], kind: str, amodal_weight: float, occluded_weight: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """``amodal_weight * L(amodal) + occluded_weight * L(occluded)``.

    A single head has no occluded output; as in the paper it is trained on the amodal term only.

    Returns:
        (total loss, {"loss", "loss_amodal", "loss_occluded"} as floats for logging).
    """
    la = mask_loss(outputs["amodal"], batch["amodal"], kind)
    total = amodal_weight * la
    parts = {"loss_amodal": float(la.detach())}
    if "occluded" in outputs:
        lo = mask_loss(outputs["occluded"], batch["occluded"], kind)
        total = total + occluded_weight * lo
        parts["loss_occluded"] = float(lo.detach())
    parts["loss"] = float(total.detach())
    return total, parts
