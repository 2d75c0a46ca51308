"""A dataset folder: its layout, reading it back, and the rules for writing into one.

Layout of a dataset folder ``DIR``::

    config.toml                  resolved preset (with seed) that made the data
    fingerprint.json             content of every other input: user mesh bytes, the renderer
    meshes/<asset>.ply           every model used, object coordinates, metres
    images/<split>/<id>.png      photoreal RGB
    depth/<split>/<id>.png       uint16 depth, value * depth_scale_mm = mm, 0 = no surface
    records/<split>/<id>.json    one image's COCO image entry and annotations
    annotations/<split>.json     COCO file per split, rebuilt from the records
    .amodal-lock                 while a run writes: who holds the folder (an flock)

Folder policy (:func:`prepare_output`): a run writes into a new folder or one made from
the same preset, seed and input contents, never into anything else, and one process at a
time (:func:`hold_folder`). Reading (:func:`load_dataset`, :func:`read_json`) is strict:
NaN/Infinity are not JSON, and shapes are checked before anything indexes into them.
Writing primitives (atomic writes, split files) are in ``writer.py``; the checks over a
loaded dataset in ``checks.py``.
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import socket
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

from .config import ConfigError, SceneConfig, config_from_dict, config_to_dict, dump_toml

try:  # POSIX: flock, released by the kernel when the process ends
    import fcntl

    def _try_lock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
except ImportError:  # Windows: a byte-range lock, also released with the process
    import msvcrt

    def _try_lock(fd: int) -> None:
        os.lseek(fd, 0, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
from .strict_toml import toml_value

__all__ = ["SPLITS", "TMP_PREFIX", "LOCK_NAME", "FINGERPRINT_NAME", "image_paths", "record_path", "record_ids",
           "read_json", "read_records", "DatasetView", "load_dataset", "read_dataset_config", "FolderBusy",
           "hold_folder", "sha256_file", "input_fingerprint", "mesh_fingerprint", "prepare_output", "check_numbering"]

SPLITS = ("train", "val")
TMP_PREFIX = ".tmp-"
LOCK_NAME = ".amodal-lock"
FINGERPRINT_NAME = "fingerprint.json"
# Files a dataset in the making may hold before its config.toml exists.
_BOOKKEEPING = (LOCK_NAME, FINGERPRINT_NAME, "shards")


# ---------------------------------------------------------------- layout

def image_paths(split: str, image_id: int) -> dict:
    """Dataset-relative paths of one image's files."""
    stem = f"{image_id:06d}"
    return {"rgb": f"images/{split}/{stem}.png", "depth": f"depth/{split}/{stem}.png",
            "record": f"records/{split}/{stem}.json"}


def record_path(root: str, split: str, image_id: int) -> str:
    return os.path.join(root, image_paths(split, image_id)["record"])


def record_ids(root: str, split: str) -> list[int]:
    """Ids of the finished images of a split of dataset folder ``root`` (those with a record)."""
    folder = os.path.join(root, "records", split)
    if not os.path.isdir(folder):
        return []
    return [int(f.split(".")[0]) for f in os.listdir(folder)
            if f.endswith(".json") and f.split(".")[0].isdigit()]


# ---------------------------------------------------------------- reading

def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str):
    """Parse a JSON file strictly (no NaN or Infinity); ValueError naming the file and the reason."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: cannot be read as JSON ({exc})") from None


def read_records(root: str, split: str) -> list[dict]:
    """All finished images' records of a split, sorted by image id.

    Raises:
        ValueError: naming a record that is not valid JSON or not a record.
    """
    out = []
    for path in sorted(glob.glob(os.path.join(root, "records", split, "*.json"))):
        rec = read_json(path)
        if not (isinstance(rec, dict) and isinstance(rec.get("image"), dict)
                and isinstance(rec["image"].get("id"), int) and isinstance(rec.get("annotations"), list)):
            raise ValueError(f"{path}: not an image record ({{image: {{id, ...}}, annotations: [...]}})")
        out.append(rec)
    return sorted(out, key=lambda r: r["image"]["id"])


def _dicts(items) -> list:
    return [x for x in items if isinstance(x, dict)] if isinstance(items, list) else []


@dataclass
class DatasetView:
    """A dataset folder loaded once for all checks (and for the converters and pictures).

    Attributes:
        root: the dataset folder.
        splits: split names, the standard ones first, then any others found on disk.
        split_files: {split: parsed ``annotations/<split>.json``, or None if missing/unreadable}.
        records: {split: [per-image record dicts]} from ``records/<split>/*.json``.
        load_problems: files that exist but could not be parsed, with the reason.
    """

    root: str
    splits: tuple
    split_files: dict
    records: dict
    load_problems: list = field(default_factory=list)

    def _usable(self, split: str):
        data = self.split_files.get(split)
        return data if isinstance(data, dict) and isinstance(data.get("images"), list) else None

    def images(self, split: str) -> list[dict]:
        """The split's image entries (dicts only): from its split file, or its records if that is unusable."""
        data = self._usable(split)
        if data is not None:
            return _dicts(data["images"])
        return [r["image"] for r in self.records.get(split, []) if isinstance(r.get("image"), dict)]

    def annotations(self, split: str) -> list[dict]:
        """The split's annotations (dicts only), from the same source as ``images``."""
        data = self._usable(split)
        if data is not None:
            return _dicts(data.get("annotations"))
        return [a for r in self.records.get(split, []) for a in _dicts(r.get("annotations"))]

    def image_annotations(self, split: str):
        """Yield (image entry, [its annotations]) for every image of a split."""
        by_image = {}
        for a in self.annotations(split):
            key = a.get("image_id")
            by_image.setdefault(key if isinstance(key, (int, str)) else None, []).append(a)
        for im in self.images(split):
            key = im.get("id")
            yield im, by_image.get(key if isinstance(key, (int, str)) else None, [])


def _read_or_note(path: str, problems: list):
    try:
        return read_json(path)
    except ValueError as exc:
        problems.append(str(exc))
        return None


def load_dataset(root: str) -> DatasetView:
    """Read a dataset folder's split files and records; unreadable files become load problems.

    Raises:
        FileNotFoundError: when ``root`` is not a folder.
    """
    if not os.path.isdir(root):
        raise FileNotFoundError(f"dataset folder not found: {root}")
    found = {os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(root, "annotations", "*.json"))}
    found |= {os.path.basename(p) for p in glob.glob(os.path.join(root, "records", "*")) if os.path.isdir(p)}
    splits = tuple(SPLITS) + tuple(sorted(found - set(SPLITS)))
    problems, split_files, records = [], {}, {}
    for split in splits:
        path = os.path.join(root, "annotations", f"{split}.json")
        split_files[split] = _read_or_note(path, problems) if os.path.isfile(path) else None
        recs = []
        for p in sorted(glob.glob(os.path.join(root, "records", split, "*.json"))):
            r = _read_or_note(p, problems)
            if isinstance(r, dict):
                recs.append(r)
            elif r is not None:
                problems.append(f"{p}: not an image record (a JSON {type(r).__name__}, not an object)")
        records[split] = sorted(recs, key=lambda r: _sort_id(r))
    return DatasetView(root=root, splits=splits, split_files=split_files, records=records, load_problems=problems)


def _sort_id(record: dict):
    im = record.get("image")
    i = im.get("id") if isinstance(im, dict) else None
    return (0, i) if isinstance(i, int) and not isinstance(i, bool) else (1, 0)


def read_dataset_config(folder: str, paths_must_exist: bool = True) -> tuple[SceneConfig, str]:
    """(config, created time) of a dataset folder made by the renderer.

    Args:
        paths_must_exist: False to read the record of a run whose mesh_dir is elsewhere.

    Raises:
        ConfigError: naming ``config.toml`` when it is missing, damaged or invalid.
    """
    from .strict_toml import read_toml

    path = os.path.join(folder, "config.toml")
    if not os.path.isfile(path):
        raise ConfigError(f"{folder}: no config.toml, so not a dataset folder made by pipeline/render.py")
    data = read_toml(path, "dataset config")
    created = data.pop("created", "")
    if not isinstance(created, str):
        raise ConfigError(f"{path}: created: expected a string, got {created!r}")
    return config_from_dict(data, source=path, paths_must_exist=paths_must_exist), created


# ---------------------------------------------------------------- one process per folder

class FolderBusy(ConfigError):
    """Another process holds the output folder; the message says which (pid, host, start time)."""


_HELD: dict = {}  # realpath -> [fd, depth]: re-entrant within one process


def _holder(path: str) -> str:
    try:
        with open(path) as fh:
            h = json.loads(fh.read() or "{}")
        return f"pid {h.get('pid')} on {h.get('host')}, started {h.get('started')}: {h.get('command', '')}".rstrip(": ")
    except (OSError, ValueError, AttributeError):
        return "a process that has not written its name yet"


def _acquire(folder: str) -> int:
    path = os.path.join(folder, LOCK_NAME)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise ConfigError(f"{folder}: cannot write into the output folder ({exc.strerror or exc})") from None
        try:
            _try_lock(fd)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderBusy(f"{folder}: in use by another run ({_holder(path)}); wait for it to finish "
                                 f"or use another --out") from None
            raise ConfigError(f"{folder}: cannot lock the output folder ({exc.strerror or exc})") from None
        try:  # the holder before us may have removed the file we opened: lock the one on disk
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextmanager
def hold_folder(folder: str):
    """Hold ``folder`` for this process (an ``flock`` on ``folder/.amodal-lock``; it dies with the process).

    Creates the folder if needed and removes it again on the way out if it was created
    here and nothing but the lock went into it, so a refused run leaves nothing behind.

    Raises:
        FolderBusy: another process holds it (exit 2).
        ConfigError: ``folder`` is a file or cannot be created or written.
    """
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ConfigError(f"{folder}: is a file, not a dataset folder")
    real = os.path.realpath(folder)
    if real in _HELD:
        _HELD[real][1] += 1
        try:
            yield
        finally:
            _HELD[real][1] -= 1
        return
    created = not os.path.exists(folder)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{folder}: cannot create the output folder ({exc.strerror or exc})") from None
    try:
        fd = _acquire(folder)
    except ConfigError:
        if created:
            _remove_if_empty(folder)
        raise
    import sys

    info = {"pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "command": " ".join(sys.argv)[:300]}
    os.ftruncate(fd, 0)
    os.write(fd, (json.dumps(info) + "\n").encode())
    _HELD[real] = [fd, 1]
    try:
        yield
    finally:
        del _HELD[real]
        try:
            os.unlink(os.path.join(folder, LOCK_NAME))  # while still locked: the next run makes a fresh one
        except OSError:
            pass
        os.close(fd)
        if created:
            _remove_if_empty(folder)


def _remove_if_empty(folder: str) -> None:
    try:
        os.rmdir(folder)
    except OSError:
        pass


# ---------------------------------------------------------------- content fingerprint

def sha256_file(path: str) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def mesh_fingerprint(mesh_dir: str) -> dict:
    """{path relative to ``mesh_dir``: sha256 of its bytes} for every file under it.

    Every file counts, not only the mesh files a loader picks (materials, textures, a BOP
    models_info.json all shape the data); hidden files and folders (``.git``, ``.DS_Store``)
    are left out.
    """
    out = {}
    if not mesh_dir:
        return out
    for dirpath, dirs, files in os.walk(mesh_dir):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if name.startswith("."):
                continue
            path = os.path.join(dirpath, name)
            if os.path.isfile(path):
                out[os.path.relpath(path, mesh_dir).replace(os.sep, "/")] = sha256_file(path)
    return out


def input_fingerprint(cfg: SceneConfig, renderer: dict | None = None) -> dict:
    """What shapes the data besides the preset values (those are in config.toml).

    Args:
        renderer: the renderer's identity (``generate.renderer_fingerprint()``: Blender
            version, build, OIDN); None where no renderer runs (merge, the farm driver).
    """
    return {"meshes": mesh_fingerprint(cfg.objects.mesh_dir), "renderer": renderer}


def _fingerprint_changes(theirs: dict, mine: dict) -> list[str]:
    out = []
    a, b = theirs.get("meshes") or {}, mine.get("meshes") or {}
    changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
    added, removed = sorted(set(b) - set(a)), sorted(set(a) - set(b))
    for label, names in (("changed", changed), ("added", added), ("removed", removed)):
        if names:
            more = f" and {len(names) - 5} more" if len(names) > 5 else ""
            out.append(f"mesh_dir files {label} since: {', '.join(names[:5])}{more}")
    ra, rb = theirs.get("renderer"), mine.get("renderer")
    if ra and rb and ra != rb:
        keys = [k for k in sorted(set(ra) | set(rb)) if ra.get(k) != rb.get(k)]
        out.append("renderer " + ", ".join(f"{k} {ra.get(k)!r} there, {rb.get(k)!r} here" for k in keys))
    return out


def _read_fingerprint(out_dir: str):
    path = os.path.join(out_dir, FINGERPRINT_NAME)
    if not os.path.exists(path):
        return None
    try:
        data = read_json(path)
    except ValueError as exc:
        raise ConfigError(f"{exc}; it is damaged: use a new --out folder") from None
    if not (isinstance(data, dict) and isinstance(data.get("meshes"), dict)
            and (data.get("renderer") is None or isinstance(data.get("renderer"), dict))):
        raise ConfigError(f"{path}: not an Amodal Studio fingerprint (meshes, renderer); use a new --out folder")
    return data


# ---------------------------------------------------------------- folder policy

def prepare_output(cfg: SceneConfig, out_dir: str, renderer: dict | None = None, log=print,
                   fingerprint: dict | None = None) -> dict:
    """Create or reopen a dataset folder; refuse one made from other inputs.

    A folder is reopened only when its preset values (but the image counts and the
    ``mesh_dir`` path) are the same and every input's content is too: the user meshes'
    bytes and, where both runs rendered, the renderer. The image counts may differ as long
    as no image already there changes its id (:func:`check_numbering`). Call it while
    holding the folder (:func:`hold_folder`). Returns the dataset ``info`` dict.

    Args:
        renderer: this run's renderer identity (see :func:`input_fingerprint`).
        fingerprint: the inputs' fingerprint when it is known already (merge: the shards');
            default: taken now from ``cfg`` and ``renderer``.

    Raises:
        ConfigError: naming the folder and what differs; nothing is written then.
    """
    from . import writer

    path = os.path.join(out_dir, "config.toml")
    mine = config_to_dict(cfg)
    fingerprint = dict(fingerprint) if fingerprint else input_fingerprint(cfg, renderer)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ConfigError(f"{out_dir}: is a file, not a dataset folder")
    if os.path.isdir(out_dir) and not os.path.exists(path):
        # Temporaries of a killed first run and a farm's shards/ folder are a dataset in the making.
        others = [f for f in os.listdir(out_dir) if not f.startswith(TMP_PREFIX) and f not in _BOOKKEEPING]
        if others:
            raise ConfigError(f"{out_dir}: is not empty and holds no Amodal Studio dataset "
                              f"(no config.toml; found {', '.join(sorted(others)[:3])}); use a new --out folder")
    if os.path.exists(path):
        old_cfg, created = read_dataset_config(out_dir)
        theirs = config_to_dict(old_cfg)
        for d in (theirs, mine):
            d["output"] = {k: v for k, v in d["output"].items() if k not in ("num_train", "num_val")}
            d["objects"] = {k: v for k, v in d["objects"].items() if k != "mesh_dir"}  # content is compared below
        if theirs != mine:
            diff = [f"{s}.{k} = {toml_value(theirs[s][k])} there, {toml_value(mine[s][k])} here"
                    for s in mine for k in mine[s] if theirs.get(s, {}).get(k) != mine[s][k]]
            more = f"; and {len(diff) - 4} more" if len(diff) > 4 else ""
            raise ConfigError(f"{out_dir}: holds a dataset made with another preset or seed "
                              f"({'; '.join(diff[:4])}{more}); use a new --out folder")
        stored = _read_fingerprint(out_dir)
        if stored is None:
            log(f"warning: {out_dir} has no {FINGERPRINT_NAME} (made by an older Amodal Studio): "
                f"its inputs cannot be compared; recording the current ones")
        else:
            changes = _fingerprint_changes(stored, fingerprint)
            if changes:
                raise ConfigError(f"{out_dir}: holds a dataset made from other inputs ({'; '.join(changes)}); "
                                  f"restore them or use a new --out folder")
            fingerprint["renderer"] = fingerprint["renderer"] or stored.get("renderer")
        check_numbering(out_dir, old_cfg, cfg)
    else:
        created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        try:
            os.makedirs(out_dir, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{out_dir}: cannot create the output folder ({exc.strerror or exc})") from None
    try:
        writer.atomic_write(os.path.join(out_dir, FINGERPRINT_NAME),
                            (json.dumps(fingerprint, indent=1, sort_keys=True) + "\n").encode())
        text = dump_toml(cfg, header=f"Resolved preset written by Amodal Studio; seed {cfg.output.seed}.")
        writer.atomic_write(path, (f'created = "{created}"\n' + text).encode())
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write into the output folder ({exc.strerror or exc})") from None
    return {"description": "Amodal Studio synthetic bin-picking dataset (COCOA-style amodal masks)",
            "version": "1.0", "date_created": created, "seed": cfg.output.seed,
            "contributor": "Amodal Studio", "url": ""}


def check_numbering(out_dir: str, old_cfg: SceneConfig, cfg: SceneConfig) -> None:
    """Refuse image counts that would give images already rendered in ``out_dir`` other ids."""
    from .plan import plan_images

    o, n = old_cfg.output, cfg.output
    if (o.num_train, o.num_val) == (n.num_train, n.num_val):
        return
    old = {(j.split, j.image_id): j.seed for j in plan_images(old_cfg)}
    new = {(j.split, j.image_id): j.seed for j in plan_images(cfg)}
    for split in SPLITS:
        for image_id in sorted(record_ids(out_dir, split)):
            key = (split, image_id)
            if key not in new or old.get(key) != new[key]:
                raise ConfigError(
                    f"{out_dir}: holds images numbered for {o.num_train} train + {o.num_val} val; "
                    f"{n.num_train} train + {n.num_val} val would renumber its {split} image {image_id:06d} "
                    f"(val ids follow the train ids); rerun with --num {o.num_train + o.num_val} "
                    f"or use a new --out folder")
