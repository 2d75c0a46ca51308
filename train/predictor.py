"""Inference: RGB image + visible masks from any detector -> full-resolution amodal masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .checkpoint import load_checkpoint, load_model_weights
from .config import config_from_dict
from .data.crop import CropSpec, crop_box, crop_resize, make_input, paste_back
from .data.rle import mask_bbox
from .models import VitaSeg, build_model


@dataclass
class Prediction:
    """Predictions for the K instances of one image.

    Attributes:
        amodal: (K, H, W) bool, amodal probability > 0.5.
        occluded: (K, H, W) bool; the dual head's occluded output > 0.5, or
            ``amodal & ~visible`` for a single head.
        scores: (K,) float, mean amodal probability inside the predicted mask.
        boxes: K clipped crop boxes ``(x0, y0, x1, y1)``.
        occluded_from_head: whether ``occluded`` is a dual head's own output.
    """

    amodal: np.ndarray
    occluded: np.ndarray
    scores: np.ndarray
    boxes: list[tuple[int, int, int, int]]
    occluded_from_head: bool = False


def resolve_device(name: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def autocast_for(device: torch.device, amp: str):
    """bf16 autocast on CUDA for ``amp`` auto/bf16, nothing otherwise."""
    enabled = device.type == "cuda" and amp in ("auto", "bf16")
    if amp == "bf16" and device.type == "cpu":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


class Predictor:
    """Batched amodal inference with the ViTA-Seg protocol (crop, predict, paste back, > 0.5).

    Args:
        model: a ``VitaSeg`` model (put in eval mode here).
        crop: crop convention; its ``size`` is the network input side.
        device: where to run.
        batch_size: crops per forward pass.
        amp: ``"auto"`` (bf16 on CUDA), ``"bf16"`` or ``"off"``.
    """

    def __init__(self, model: VitaSeg, crop: CropSpec, device: str | torch.device = "auto", batch_size: int = 16, amp: str = "auto"):
        self.device = resolve_device(device) if isinstance(device, str) else device
        self.model = model.to(self.device).eval()
        self.crop, self.batch_size, self.amp = crop, batch_size, amp

    @classmethod
    def from_checkpoint(cls, path, device: str = "auto", batch_size: int = 16, amp: str = "auto", crop: CropSpec | None = None) -> "Predictor":
        """Rebuild the model a trainer checkpoint was trained with and load its weights."""
        ckpt = load_checkpoint(path)
        cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
        model = build_model(cfg.model.name, cfg.data.crop_size, cfg.model.block)
        load_model_weights(model, ckpt["model"], path)
        crop = crop or CropSpec(cfg.data.crop_size, cfg.data.crop_pad, cfg.data.crop_enlarge)
        return cls(model, crop, device, batch_size, amp)

    @torch.no_grad()
    def forward_crops(self, inputs: torch.Tensor) -> dict[str, torch.Tensor]:
        """Probabilities for a stack of crops: (N, 4, S, S) -> {"amodal", ["occluded"]}: (N, S, S) float."""
        out = {}
        for i in range(0, len(inputs), self.batch_size):
            x = inputs[i : i + self.batch_size].to(self.device, non_blocking=True)
            with autocast_for(self.device, self.amp):
                logits = self.model(x)
            for k, v in logits.items():
                out.setdefault(k, []).append(torch.sigmoid(v.float())[:, 0])
        return {k: torch.cat(v) for k, v in out.items()}

    def predict(self, image: np.ndarray, visible_masks: np.ndarray, boxes=None) -> Prediction:
        """Predict amodal and occluded masks for every visible mask of one image.

        Args:
            image: (H, W, 3) uint8 RGB.
            visible_masks: (K, H, W) bool, one visible (modal) mask per instance.
            boxes: optional K ``(x, y, w, h)`` boxes to crop on instead of the visible boxes.

        Returns:
            ``Prediction`` at full image resolution.
        """
        image = np.asarray(image)
        visible_masks = np.asarray(visible_masks, dtype=bool)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
        h, w = image.shape[:2]
        if visible_masks.ndim != 3 or visible_masks.shape[1:] != (h, w):
            raise ValueError(f"visible_masks must be (K, {h}, {w}), got {visible_masks.shape}")
        k = len(visible_masks)
        if k == 0:
            empty = np.zeros((0, h, w), bool)
            return Prediction(empty, empty.copy(), np.zeros(0, np.float32), [], self.model.has_occluded_head)
        s = self.crop.size
        crop_boxes, inputs = [], []
        for i, vis in enumerate(visible_masks):
            bbox = boxes[i] if boxes is not None else mask_bbox(vis)
            box = crop_box(bbox, self.crop, h, w)
            crop_boxes.append(box)
            inputs.append(make_input(crop_resize(image, box, s, False), crop_resize(vis, box, s, True)))
        probs = self.forward_crops(torch.stack(inputs))
        amodal = np.zeros((k, h, w), bool)
        occluded = np.zeros((k, h, w), bool)
        scores = np.zeros(k, np.float32)
        for i, box in enumerate(crop_boxes):
            full = paste_back(probs["amodal"][i], box, h, w)
            amodal[i] = (full > 0.5).cpu().numpy()
            scores[i] = float(full[full > 0.5].mean()) if amodal[i].any() else 0.0
            if "occluded" in probs:
                occluded[i] = (paste_back(probs["occluded"][i], box, h, w) > 0.5).cpu().numpy()
            else:
                occluded[i] = amodal[i] & ~visible_masks[i]
        return Prediction(amodal, occluded, scores, crop_boxes, "occluded" in probs)
