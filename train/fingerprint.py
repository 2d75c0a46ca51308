"""What a run is made of, recorded once and compared on every resume.

``train.fit`` (a run folder, ``train.out_dir``) and ``train.experiment`` (an experiment
folder) keep results made from inputs; rerunning into them must continue the same thing, or
say what differs. Each records a *fingerprint*, a flat table ``{name: value}`` of what
decides its results. A file's entry holds its content (a SHA-256), not only its path, so a
moved dataset with the same bytes resumes and another dataset under the old path does not.
A resume compares the stored table with today's (:func:`changes`) and refuses every changed
name (:func:`refusal`) unless the user allowed that name explicitly; a run records its start,
every resume and every allowed change in an append-only history (:class:`History`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from pipeline.core.base.fileio import atomic_write, read_json, sha256_file

from .config import Config, config_from_dict, config_to_dict
from .data import resolve_split
from .errors import InputError

# Settings that decide how fast a run goes, where it writes or what it prints, not what the
# model learns: they may change between a run and its resume.
RUNTIME_KEYS = frozenset({
    "data.num_workers", "data.cache_mb", "train.out_dir", "train.device", "train.threads", "train.amp",
    "train.log_every", "train.eval_every", "train.eval_max_images", "train.ckpt_every", "train.keep_checkpoints",
})
# Settings that name files: compared by the files' content (see ``file_entry``).
WEIGHT_FILE_KEYS = ("model.pretrained", "model.init_from")
DATA_KEYS = ("data.root", "data.train_ann", "data.train_images", "data.val_ann", "data.val_images")


def records_digest(ann_file: str | Path, image_root: str | Path) -> str:
    """SHA-256 of an annotation file's records and of the images they name.

    The records are every top-level entry but ``info`` and ``licenses`` (metadata such as a
    date that a rewrite changes), as canonical JSON; each image adds its file name and size
    (this project's exports also list every image's own SHA-256 in its record), so another
    dataset, an edited annotation or a replaced picture changes the digest.

    Raises:
        InputError: naming the file when it is not readable strict JSON.
    """
    try:
        data = read_json(str(ann_file))
    except OSError as exc:
        raise InputError(f"{ann_file}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:  # read_json names the file
        raise InputError(str(exc)) from None
    body = {k: v for k, v in data.items() if k not in ("info", "licenses")} if isinstance(data, dict) else data
    h = hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())
    images = body.get("images", []) if isinstance(body, dict) else []
    for im in images if isinstance(images, list) else []:
        name = im.get("file_name") if isinstance(im, dict) else None
        if isinstance(name, str):
            try:
                size = os.stat(os.path.join(image_root, name)).st_size
            except OSError:
                size = -1
            h.update(f"\0{name}\0{size}".encode())
    return h.hexdigest()


def file_entry(path: str) -> dict | str:
    """A weight file's entry: its path and content digest ("" when the setting is empty)."""
    if not path:
        return ""
    return {"path": path, "sha256": sha256_file(path) if os.path.isfile(path) else None}


def data_entries(cfg: Config) -> dict:
    """The fingerprint entries of the training and validation data, each with its content."""
    d = cfg.data
    out = {}
    if d.train_ann:
        images = d.train_images or str(Path(d.train_ann).parent)
        out["data.train_ann"] = {"path": d.train_ann, "images": images, "sha256": records_digest(d.train_ann, images)}
    else:
        ann, root = resolve_split(d.root, d.train_split)
        out["data.root"] = {"path": d.root, "train": records_digest(ann, d.train_images or root)}
    if d.val_ann:
        images = d.val_images or str(Path(d.val_ann).parent)
        out["data.val_ann"] = {"path": d.val_ann, "images": images, "sha256": records_digest(d.val_ann, images)}
    elif d.val_split and d.root:
        ann, root = resolve_split(d.root, d.val_split)
        out.setdefault("data.root", {"path": d.root})["val"] = records_digest(ann, d.val_images or root)
    return out


def run_fingerprint(cfg: Config, with_content: bool = True) -> dict:
    """What a training run is made of: every model, data, augmentation, optimiser, loss and
    schedule setting, and the content of the files they name.

    Args:
        cfg: the resolved config.
        with_content: also digest the data and weight files (False: paths only, as a
            checkpoint written before fingerprints existed can tell).
    """
    flat = {f"{s}.{k}": v for s, values in config_to_dict(cfg).items() for k, v in values.items()}
    fp = {k: v for k, v in flat.items() if k not in RUNTIME_KEYS and k not in DATA_KEYS and k not in WEIGHT_FILE_KEYS}
    if fp.get("data.depth") == "none":  # added later: left out at its default, so earlier runs resume
        del fp["data.depth"]
    for key in WEIGHT_FILE_KEYS:
        fp[key] = file_entry(flat[key]) if with_content else ({"path": flat[key], "sha256": None} if flat[key] else "")
    if with_content:
        fp.update(data_entries(cfg))
    else:
        d = cfg.data
        fp["data.train_ann" if d.train_ann else "data.root"] = {"path": d.train_ann or d.root}
        if d.val_ann:
            fp["data.val_ann"] = {"path": d.val_ann}
    return fp


def compared_names() -> set[str]:
    """The names a resume compares, and so the ones ``--allow-change`` may name."""
    flat = {f"{s}.{k}" for s, values in config_to_dict(Config()).items() for k in values}
    return flat - RUNTIME_KEYS - {"data.train_images", "data.val_images"}  # part of data.root / *_ann's content


def check_allowed(names) -> set[str]:
    """``--allow-change`` values (repeatable, or comma-separated), each a compared name.

    Raises:
        InputError: naming the flag and the name.
    """
    out, known = set(), compared_names()
    flat = {f"{s}.{k}" for s, values in config_to_dict(Config()).items() for k in values}
    for item in names:
        for name in filter(None, (n.strip() for n in item.split(","))):
            if name in known:
                out.add(name)
            elif name in flat:
                raise InputError(f"--allow-change {name}: not compared by a resume (it may change freely, "
                                 f"or is part of data.root / data.train_ann / data.val_ann's content)")
            else:
                raise InputError(f"--allow-change {name}: not a setting (SECTION.KEY, e.g. optim.lr)")
    return out


def resume_changes(ckpt: dict, fingerprint: dict, allowed, where, history: str | Path) -> dict:
    """Compare what a checkpoint was made of with what this resume is made of.

    Args:
        ckpt: the checkpoint (``load_checkpoint``); one written before fingerprints existed is
            compared by its stored config (paths, not contents).
        fingerprint: this resume's ``run_fingerprint``.
        allowed: names ``--allow-change`` gave.
        where: the checkpoint's path, for the message.
        history: the run's history file, for the message.

    Returns:
        ``{name: {"from": old, "to": new}}`` for the allowed changes (for the history).

    Raises:
        InputError: naming every change that was not allowed.
    """
    old = ckpt.get("fingerprint") or run_fingerprint(config_from_dict(ckpt["config"], f"{where} (stored config)"),
                                                     with_content=False)
    changed = changes(old, fingerprint)
    refused = [k for k in changed if k not in allowed]
    if refused:
        raise refusal(str(where), old, fingerprint, refused,
                      f"resume with the settings and data it was made from, pass --allow-change "
                      f"{','.join(refused)} to change {'it' if len(refused) == 1 else 'them'} deliberately "
                      f"(recorded in {history}), or start a new run in another train.out_dir")
    return {k: {"from": old.get(k), "to": fingerprint.get(k)} for k in changed}


def _same(old, new) -> bool:
    """Equal entries; a file entry compares its content, and its path only where a digest is unknown."""
    if isinstance(old, dict) and isinstance(new, dict) and "path" in old and "path" in new:
        content = [k for k in (set(old) | set(new)) if k not in ("path", "images")]
        known = [k for k in content if old.get(k) is not None and new.get(k) is not None]
        if any(old.get(k) != new.get(k) for k in known):
            return False
        return bool(known) or old["path"] == new["path"]
    return old == new


def changes(old: dict, new: dict, names=None) -> list[str]:
    """Names whose entries differ between two fingerprints (in ``names`` when given), in order."""
    keys = list(names) if names is not None else sorted(set(old) | set(new))
    return [k for k in keys if not _same(old.get(k), new.get(k))]


def _show(value) -> str:
    if isinstance(value, dict) and "path" in value:
        return repr(value["path"])
    return json.dumps(value) if not isinstance(value, str) else repr(value)


def describe(old: dict, new: dict, names: list[str]) -> str:
    """``optim.lr 0.001 -> 1e-05; data.root '/a' -> '/b' (other content)`` for the named changes."""
    parts = []
    for k in names:
        a, b = old.get(k), new.get(k)
        same_path = isinstance(a, dict) and isinstance(b, dict) and a.get("path") == b.get("path")
        parts.append(f"{k} {_show(a)}" + (" (its content changed)" if same_path else f" -> {_show(b)}"
                                            + (" (other content)" if isinstance(b, dict) else "")))
    return "; ".join(parts)


def refusal(where: str, old: dict, new: dict, names: list[str], remedy: str) -> InputError:
    """The one error both commands raise for a rerun made of other inputs."""
    return InputError(f"{where} was made from other inputs ({describe(old, new, names)}); {remedy}")


class History:
    """A folder's append-only history: one JSON object per line, rewritten atomically on append.

    Args:
        path: the ``history.jsonl`` file.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def entries(self) -> list[dict]:
        """Every entry so far ([] when there is no history yet).

        Raises:
            InputError: naming the file when a line is not a JSON object.
        """
        if not self.path.is_file():
            return []
        out = []
        for n, line in enumerate(self.path.read_text().splitlines(), 1):
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as exc:
                raise InputError(f"{self.path}: line {n} is not JSON ({exc.msg})") from None
            if not isinstance(entry, dict):
                raise InputError(f"{self.path}: line {n} is not a JSON object")
            out.append(entry)
        return out

    def append(self, entry: dict) -> dict:
        """Add ``entry`` (with the time) after the existing lines, atomically."""
        entry = {"time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **entry}
        old = self.path.read_bytes() if self.path.is_file() else b""
        if old and not old.endswith(b"\n"):
            old += b"\n"
        atomic_write(str(self.path), old + (json.dumps(entry, allow_nan=False) + "\n").encode())
        return entry
