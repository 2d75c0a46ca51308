"""Crash-safe writes into a dataset folder (layout and reading in ``dataset.py``).

Every file is written under a temporary name and renamed into place, and an image's
record is written last, so a record's presence means the whole image is done. The
split files are derived from the records, so a killed run loses at most the images in
flight, and a rerun rebuilds identical split files.
"""

from __future__ import annotations

import json
import os
import secrets

# Layout and reading live in dataset.py; these names stay importable from here.
from .dataset import SPLITS, TMP_PREFIX, image_paths, read_records, record_path

__all__ = ["SPLITS", "atomic_write", "write_json", "image_paths", "record_path", "read_records",
           "write_split_files", "remove_stray_temporaries", "TMP_PREFIX"]


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    The temporary is created with mode 0o666 through the process umask, as ``open()``
    would (no umask change: that is process-wide and races other threads, inside Blender too).
    """
    folder = os.path.dirname(path) or "."
    os.makedirs(folder, exist_ok=True)
    while True:
        tmp = os.path.join(folder, f"{TMP_PREFIX}{secrets.token_hex(6)}-{os.path.basename(path)[:60]}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj) -> None:
    """``obj`` as compact JSON; NaN and infinities are refused (ValueError): they are not JSON."""
    atomic_write(path, (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode())


def write_split_files(root: str, info: dict, splits=SPLITS) -> dict:
    """Rebuild ``annotations/<split>.json`` from the records; returns {split: (images, instances)}."""
    from .annotations import build_coco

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

    Call it only while holding the folder (``dataset.hold_folder``): another run's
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
