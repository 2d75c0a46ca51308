"""The dataset browser's data: an exported dataset folder read with the pipeline's bpy-free reader.

Nothing here imports ``bpy``: the browser state (browser_state.py) and the panel call it, and
tests call it directly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ._pipeline import pipeline

__all__ = ["Instance", "Dataset", "open_dataset"]


@dataclass(frozen=True)
class Instance:
    """Facts about one annotated object, for the panel."""

    id: int
    category: str
    occlusion_rate: float
    occluders: tuple  # annotation ids of the objects in front of it
    area_px: int


class Dataset:
    """The images of every split of a dataset folder, in split then id order."""

    def __init__(self, root: str):
        checks = pipeline("core.checks.checks")
        self.root = os.path.abspath(root)
        if not os.path.isdir(os.path.join(self.root, "annotations")) and \
                not os.path.isdir(os.path.join(self.root, "records")):
            raise ValueError(f"{self.root} is not a dataset folder (no annotations/ or records/ in it)")
        self.view = checks.load_dataset(self.root)
        self.entries = []  # (split, image entry, [annotations])
        self.categories = {}
        for split in self.view.splits:
            data = self.view.split_files.get(split)
            if isinstance(data, dict):
                self.categories.update({c.get("id"): c.get("name", str(c.get("id")))
                                        for c in data.get("categories", []) if isinstance(c, dict)})
            for im, anns in self.view.image_annotations(split):
                self.entries.append((split, im, anns))
        if not self.entries:
            raise ValueError(f"{self.root} holds no images yet")

    def __len__(self) -> int:
        return len(self.entries)

    def title(self, index: int) -> str:
        split, im, anns = self.entries[index]
        return f"{split} image {im.get('id')}: {len(anns)} objects"

    def instances(self, index: int) -> list:
        _split, _im, anns = self.entries[index]
        out = []
        for a in sorted(anns, key=lambda a: a.get("id", 0)):
            rate = a.get("occlude_rate")
            out.append(Instance(id=a.get("id"), category=str(self.categories.get(a.get("category_id"),
                                                                                a.get("category_id"))),
                                occlusion_rate=float(rate) if isinstance(rate, (int, float)) else float("nan"),
                                occluders=tuple(a.get("occluded_by") or ()), area_px=int(a.get("area", 0))))
        return out

    def picture(self, index: int, layers=("visible", "occluded", "amodal"), min_width: int = 512) -> np.ndarray:
        """(H', W', 3) uint8: the image with the chosen overlay layers (the check's painter)."""
        from PIL import Image

        pictures, checks = pipeline("core.checks.pictures"), pipeline("core.checks.checks")
        split, im, anns = self.entries[index]
        with Image.open(os.path.join(self.root, im.get("file_name", ""))) as photo:
            rgb = np.asarray(photo.convert("RGB"))
        instances = []
        for a in sorted(anns, key=lambda a: a.get("id", 0)):
            amodal, _ = checks.decode_checked(a.get("segmentation"), rgb.shape[0], rgb.shape[1])
            visible, _ = checks.decode_checked(a.get("visible_mask"), rgb.shape[0], rgb.shape[1])
            if amodal is not None and visible is not None:
                instances.append((a.get("id"), amodal, visible))
        pic = pictures.overlay_image(rgb, instances, min_width=min_width, layers=tuple(layers))
        return np.asarray(pic.convert("RGB"))


def open_dataset(root: str) -> Dataset:
    return Dataset(root)
