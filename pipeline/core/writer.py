"""Crash-safe writes into a dataset folder: split files rebuilt from records, stray temporaries.

Every file is written under a temporary name and renamed into place (``fileio.atomic_write``),
and an image's record is written last, so a record's presence means the whole image is
done. The split files are derived from the records, so a killed run loses at most the
images in flight, and a rerun rebuilds identical split files.
"""

from __future__ import annotations

import os

from .annotations import build_coco
from .dataset import read_records
from .fileio import TMP_PREFIX, write_json
from .layout import SPLITS

__all__ = ["write_split_files", "remove_stray_temporaries"]


def write_split_files(root: str, info: dict, splits=SPLITS) -> dict:
    """Rebuild ``annotations/<split>.json`` from the records; returns {split: (images, instances)}."""
    counts = {}
    for split in splits:
        records = read_records(root, split)
        images = [r["image"] for r in records]
        anns = [a for r in records for a in r["annotations"]]
        write_json(os.path.join(root, "annotations", f"{split}.json"),
                   build_coco(images, anns, dict(info, split=split)))
        counts[split] = (len(images), len(anns))
    return counts


def remove_stray_temporaries(root: str) -> int:
    """Delete temporary files a killed run left behind; returns how many.

    Call it only while holding the folder (``lock.hold_folder``): another run's
    temporaries are files in flight. A farm's ``shards/`` folders are their own runs' and
    are left alone.
    """
    n = 0
    for dirpath, dirs, files in os.walk(root):
        if os.path.normpath(dirpath) == os.path.normpath(root) and "shards" in dirs:
            dirs.remove("shards")
        for name in files:
            if name.startswith(TMP_PREFIX):
                os.unlink(os.path.join(dirpath, name))
                n += 1
    return n
