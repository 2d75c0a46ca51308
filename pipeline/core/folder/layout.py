"""Where each file of a dataset folder lives.

Layout of a dataset folder ``DIR``::

    config.toml                  resolved preset (with seed) that made the data
    fingerprint.json             content of every other input: user mesh bytes, the renderer
    meshes/<asset>.ply           every model used, object coordinates, metres
    images/<split>/<id>.png      photoreal RGB
    depth/<split>/<id>.png       uint16 depth, value * depth_scale_mm = mm, 0 = no surface
    depth_sensor/<split>/<id>.png  uint16 depth the [depth_sensor] measured, same units, 0 = invalid
                                 (only where the preset's depth_sensor.kind is not ideal)
    records/<split>/<id>.json    one image's COCO image entry and annotations
    annotations/<split>.json     COCO file per split, rebuilt from the records
    .amodal-lock                 while a run writes: who holds the folder (an flock, ``lock.py``)
"""

from __future__ import annotations

import os

__all__ = ["SPLITS", "FINGERPRINT_NAME", "LOCK_NAME", "image_paths", "record_path", "record_ids"]

SPLITS = ("train", "val")
FINGERPRINT_NAME = "fingerprint.json"
LOCK_NAME = ".amodal-lock"


def image_paths(split: str, image_id: int) -> dict:
    """Dataset-relative paths of one image's files."""
    stem = f"{image_id:06d}"
    return {"rgb": f"images/{split}/{stem}.png", "depth": f"depth/{split}/{stem}.png",
            "depth_sensor": f"depth_sensor/{split}/{stem}.png", "ir_left": f"ir/{split}/{stem}_left.png",
            "ir_right": f"ir/{split}/{stem}_right.png", "record": f"records/{split}/{stem}.json"}


def record_path(root: str, split: str, image_id: int) -> str:
    return os.path.join(root, image_paths(split, image_id)["record"])


def record_ids(root: str, split: str) -> list[int]:
    """Ids of the finished images of a split of dataset folder ``root`` (those with a record)."""
    folder = os.path.join(root, "records", split)
    if not os.path.isdir(folder):
        return []
    return [int(f.split(".")[0]) for f in os.listdir(folder)
            if f.endswith(".json") and f.split(".")[0].isdigit()]
