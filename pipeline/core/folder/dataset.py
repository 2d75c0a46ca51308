"""A dataset folder read back, and the rules for writing into one.

Reading (:func:`load_dataset`, :func:`read_records`) is strict: NaN/Infinity are not JSON,
and shapes are checked before anything indexes into them. Folder policy
(:func:`prepare_output`): a run writes into a new folder or one made from the same preset,
seed and input contents (``fingerprint.py``), never into anything else, and one process at
a time (``lock.hold_folder``). Where each file lives is ``layout.py``; the file primitives
(strict JSON, atomic writes, hashes) are ``fileio.py``; split files and stray temporaries
``writer.py``; the checks over a loaded dataset ``checks.py``.
"""

from __future__ import annotations

import glob
import json
import os
import time
from dataclasses import dataclass, field

from ..base.fileio import TMP_PREFIX, atomic_write, read_json
from ..config.config import ConfigError, SceneConfig, config_from_dict, config_to_dict, dump_toml
from ..config.strict_toml import read_toml, toml_value
from .fingerprint import FINGERPRINT_NAME, fingerprint_changes, input_fingerprint, read_fingerprint
from .layout import LOCK_NAME, SPLITS, record_ids

__all__ = ["read_records", "DatasetView", "load_dataset", "read_dataset_config", "prepare_output",
           "check_numbering"]

# Files a dataset in the making may hold before its config.toml exists.
_BOOKKEEPING = (LOCK_NAME, FINGERPRINT_NAME, "shards")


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

    def each_image(self):
        """Yield (split, image entry, [its annotations]) for every image of every split."""
        for split in self.splits:
            for im, anns in self.image_annotations(split):
                yield split, im, anns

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
    path = os.path.join(folder, "config.toml")
    if not os.path.isfile(path):
        raise ConfigError(f"{folder}: no config.toml, so not a dataset folder made by pipeline/render.py")
    data = read_toml(path, "dataset config")
    created = data.pop("created", "")
    if not isinstance(created, str):
        raise ConfigError(f"{path}: created: expected a string, got {created!r}")
    return config_from_dict(data, source=path, paths_must_exist=paths_must_exist), created


def prepare_output(cfg: SceneConfig, out_dir: str, renderer: dict | None = None, log=print,
                   fingerprint: dict | None = None) -> dict:
    """Create or reopen a dataset folder; refuse one made from other inputs.

    A folder is reopened only when its preset values (but the image counts and the
    ``mesh_dir`` and ``camera.calibration`` paths) are the same and every input's content is
    too: the user meshes' and the calibration file's bytes and, where both runs rendered, the
    renderer. The image counts may differ as long
    as no image already there changes its id (:func:`check_numbering`). Call it while
    holding the folder (``lock.hold_folder``). Returns the dataset ``info`` dict.

    Args:
        renderer: this run's renderer identity (see ``fingerprint.input_fingerprint``).
        fingerprint: the inputs' fingerprint when it is known already (merge: the shards');
            default: taken now from ``cfg`` and ``renderer``.

    Raises:
        ConfigError: naming the folder and what differs; nothing is written then.
    """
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
            d["camera"] = {k: v for k, v in d["camera"].items() if k != "calibration"}  # so is this file's
        if theirs != mine:
            diff = [f"{s}.{k} = {toml_value(theirs[s][k])} there, {toml_value(mine[s][k])} here"
                    for s in mine for k in mine[s] if theirs.get(s, {}).get(k) != mine[s][k]]
            more = f"; and {len(diff) - 4} more" if len(diff) > 4 else ""
            raise ConfigError(f"{out_dir}: holds a dataset made with another preset or seed "
                              f"({'; '.join(diff[:4])}{more}); use a new --out folder")
        stored = read_fingerprint(out_dir)
        if stored is None:
            log(f"warning: {out_dir} has no {FINGERPRINT_NAME} (made by an older Amodal Studio): "
                f"its inputs cannot be compared; recording the current ones")
        else:
            changes = fingerprint_changes(stored, fingerprint)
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
        atomic_write(os.path.join(out_dir, FINGERPRINT_NAME),
                            (json.dumps(fingerprint, indent=1, sort_keys=True) + "\n").encode())
        text = dump_toml(cfg, header=f"Resolved preset written by Amodal Studio; seed {cfg.output.seed}.")
        atomic_write(path, (f'created = "{created}"\n' + text).encode())
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write into the output folder ({exc.strerror or exc})") from None
    return {"description": "Amodal Studio synthetic bin-picking dataset (COCOA-style amodal masks)",
            "version": "1.0", "date_created": created, "seed": cfg.output.seed,
            "contributor": "Amodal Studio", "url": ""}


def check_numbering(out_dir: str, old_cfg: SceneConfig, cfg: SceneConfig) -> None:
    """Refuse image counts that would give images already rendered in ``out_dir`` other ids."""
    from ..scene.plan import plan_images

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
