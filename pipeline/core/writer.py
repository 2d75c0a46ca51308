"""Dataset folder layout and crash-safe writes.

Layout of a dataset folder ``DIR``::

    config.toml                  resolved preset (with seed) that made the data
    meshes/<asset>.ply           every model used, object coordinates, metres
    images/<split>/<id>.png      photoreal RGB
    depth/<split>/<id>.png       uint16 depth, value * depth_scale_mm = mm, 0 = no surface
    records/<split>/<id>.json    one image's COCO image entry and annotations
    annotations/<split>.json     COCO file per split, rebuilt from the records

Every file is written under a temporary name and renamed into place, and an image's
record is written last, so a record's presence means the whole image is done. The
split files are derived from the records, so a killed run loses at most the images in
flight, and a rerun rebuilds identical split files.
"""

from __future__ import annotations

import glob
import json
import os
import tempfile

__all__ = ["SPLITS", "atomic_write", "write_json", "image_paths", "record_path", "read_records",
           "write_split_files", "remove_stray_temporaries", "TMP_PREFIX"]

SPLITS = ("train", "val")
TMP_PREFIX = ".tmp-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give: mkstemp's files are owner-only


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    folder = os.path.dirname(path) or "."
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=folder)
    try:
        os.fchmod(fd, _FILE_MODE)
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
    atomic_write(path, (json.dumps(obj, separators=(",", ":")) + "\n").encode())


def image_paths(split: str, image_id: int) -> dict:
    """Dataset-relative paths of one image's files."""
    stem = f"{image_id:06d}"
    return {"rgb": f"images/{split}/{stem}.png", "depth": f"depth/{split}/{stem}.png",
            "record": f"records/{split}/{stem}.json"}


def record_path(root: str, split: str, image_id: int) -> str:
    return os.path.join(root, image_paths(split, image_id)["record"])


def read_records(root: str, split: str) -> list[dict]:
    """All finished images' records of a split, sorted by image id."""
    out = []
    for path in sorted(glob.glob(os.path.join(root, "records", split, "*.json"))):
        with open(path) as fh:
            out.append(json.load(fh))
    return sorted(out, key=lambda r: r["image"]["id"])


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
    """Delete temporary files a killed run left behind; returns how many."""
    n = 0
    for dirpath, _, files in os.walk(root):
        for name in files:
            if name.startswith(TMP_PREFIX):
                os.unlink(os.path.join(dirpath, name))
                n += 1
    return n
