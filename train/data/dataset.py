"""Instance-level crop dataset over an ``AmodalSet``, for training and validation."""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from .augment import AugmentSpec, augment_crop, jitter_box
from .crop import CropSpec, crop_box, crop_resize, make_input
from .formats import AmodalSet


def read_rgb(path) -> np.ndarray:
    """(H, W, 3) uint8 image from disk.

    Raises:
        FileNotFoundError: naming the missing image.
    """
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise FileNotFoundError(f"image not found: {path}") from None


class CropDataset(torch.utils.data.Dataset):
    """One item per instance: the crop on its visible box, and its targets.

    An index may be an ``int`` (no augmentation) or ``(int, seed)``: the seed drives that
    sample's augmentation, so a resumed run draws exactly the samples it would have drawn.

    Args:
        data: the split.
        crop: crop convention.
        augment: augmentation strengths, or None for none.
        crop_on: ``"visible"`` (the paper; what a detector gives) or ``"amodal"`` box.
    """

    def __init__(self, data: AmodalSet, crop: CropSpec, augment: AugmentSpec | None = None, crop_on: str = "visible"):
        if crop_on not in ("visible", "amodal"):
            raise ValueError(f"crop_on must be 'visible' or 'amodal', got {crop_on!r}")
        self.data, self.crop, self.augment, self.crop_on = data, crop, augment, crop_on

    def __len__(self) -> int:
        return len(self.data.instances)

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        """Returns a dict with ``input`` (4, S, S) float, ``amodal`` / ``visible`` /
        ``occluded`` (1, S, S) float {0,1} targets, ``box`` (4,) int64 crop box and ``index``."""
        index, seed = (key, None) if isinstance(key, int) else (int(key[0]), int(key[1]))
        inst = self.data.instances[index]
        info = self.data.images[inst.image_id]
        rgb = read_rgb(info.path)
        if rgb.shape[:2] != (info.height, info.width):
            raise ValueError(f"{info.path}: image is {rgb.shape[1]}x{rgb.shape[0]}, annotations say {info.width}x{info.height}")
        amodal, visible = self.data.masks(index)
        rng = np.random.default_rng(seed) if (seed is not None and self.augment) else None
        bbox = inst.visible_bbox if self.crop_on == "visible" else inst.amodal_bbox
        if rng is not None and self.augment.box_jitter > 0:
            bbox = jitter_box(bbox, self.augment.box_jitter, rng)
        box = crop_box(bbox, self.crop, info.height, info.width)
        s = self.crop.size
        rgb_c = crop_resize(rgb, box, s, nearest=False)
        vis_c, amo_c = crop_resize(visible, box, s, nearest=True), crop_resize(amodal, box, s, nearest=True)
        vis_in = vis_c
        if rng is not None:
            rgb_c, vis_in, vis_c, amo_c = augment_crop(rgb_c, vis_c, amo_c, self.augment, rng)
        occ_c = amo_c & ~vis_c
        as_t = lambda m: torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32))[None]  # noqa: E731
        return {
            "input": make_input(np.ascontiguousarray(rgb_c), np.ascontiguousarray(vis_in)),
            "amodal": as_t(amo_c),
            "visible": as_t(vis_c),
            "occluded": as_t(occ_c),
            "box": torch.tensor(box, dtype=torch.int64),
            "index": torch.tensor(index, dtype=torch.int64),
        }
