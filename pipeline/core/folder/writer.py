"""Crash-safe writes into a dataset folder: sealed records, split files rebuilt from them,
stray temporaries.

Every file is written under a temporary name and renamed into place (``fileio.atomic_write``),
and an image's record is written last, so a record's presence means the whole image is
done. The split files are derived from the records, so a killed run loses at most the
images in flight, and a rerun rebuilds identical split files. A record carries the SHA-256
of its own content (``RECORD_DIGEST``), so the checker and a resume tell an edited record
(a moved pose, swapped masks: edits its files' hashes cannot see) from the one the run wrote.
"""

from __future__ import annotations

import hashlib
import json
import os

from ..annotation.annotations import build_coco
from ..base.fileio import TMP_PREFIX, write_json
from .dataset import read_records
from .layout import SPLITS, record_path

__all__ = ["RECORD_DIGEST", "record_digest", "write_record", "write_split_files", "remove_stray_temporaries"]

# The record's key that holds the SHA-256 of the rest of the record (absent: written before records were sealed).
RECORD_DIGEST = "record_sha256"


def record_digest(record: dict) -> str:
    """Hex SHA-256 of an image record's content: its JSON with sorted keys, ``RECORD_DIGEST`` left out.

    Key order and whitespace do not count; any changed value, added or removed key does.
    """
    body = {k: v for k, v in record.items() if k != RECORD_DIGEST}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
                          ).hexdigest()


def write_record(root: str, record: dict) -> None:
    """Write an image's record (the last of its files), sealed with its :func:`record_digest`."""
    image = record["image"]
    write_json(record_path(root, image["split"], image["id"]), {**record, RECORD_DIGEST: record_digest(record)})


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
