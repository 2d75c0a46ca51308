"""Merge shard folders into one dataset: ``python -m pipeline.merge OUT SHARD_DIR...``.

Shards of one dataset (``--shard K/N`` runs of the same preset, seed and ``--num``) hold
disjoint images whose ids are already unique over the whole dataset, so merging is a
union: files are hard-linked where the filesystem allows (copied otherwise), records
last, and the split files are rebuilt from the records as a single run would. Merging
again after more shards finish is safe; it only adds what is new.

Exit codes: 0 merged, 1 planned images are missing (unless ``--allow-partial``) or the whole
merged dataset misses its ``occlusion.target`` by more than ``occlusion.tolerance`` (as one
unsharded run would exit; target, reached and difference per bin are printed),
2 bad input (not a dataset, configs or input fingerprints differ, conflicting ids, a damaged
shard record, an output folder another run holds). Every shard record is read and checked
before anything is written.
"""

from __future__ import annotations

import filecmp
import json
import os
import sys

from .core.base.fileio import TMP_PREFIX, atomic_write, read_json, sha256_file
from .core.base.runner import ArgumentParser, Failed, run
from .core.config.config import ConfigError, SceneConfig, config_to_dict
from .core.folder import writer
from .core.folder.dataset import prepare_output, read_dataset_config
from .core.folder.fingerprint import fingerprint_changes, read_fingerprint
from .core.folder.layout import SPLITS, record_ids, record_path
from .core.folder.lock import hold_folder
from .core.scene.plan import plan_images
from .core.targets.occlusion_report import report_reached
from .occlusion_run import dataset_counts

__all__ = ["MergeError", "IncompleteDataset", "merge_shards", "run_merge", "main"]


class MergeError(ConfigError):
    """Shards that cannot form one dataset; the message names the folders and the clash."""


class IncompleteDataset(Failed):
    """Planned images that no shard holds yet."""


def _differences(a: SceneConfig, b: SceneConfig) -> list[str]:
    da, db = config_to_dict(a), config_to_dict(b)
    return [f"{s}.{k} = {json.dumps(da[s][k])} vs {json.dumps(db[s].get(k))}"
            for s in da for k in da[s] if da[s][k] != db.get(s, {}).get(k)]


def _place(src: str, dst: str) -> None:
    """Put ``src`` at ``dst`` atomically: a hard link when possible, else a copy."""
    folder = os.path.dirname(dst)
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f"{TMP_PREFIX}merge-{os.getpid()}-{os.path.basename(dst)}")
    try:
        os.link(src, tmp)
    except OSError:  # another filesystem, or one without hard links
        with open(src, "rb") as fh:
            atomic_write(dst, fh.read())
        return
    os.replace(tmp, dst)


def _same_file(a: str, b: str) -> bool:
    return os.path.samefile(a, b) or filecmp.cmp(a, b, shallow=False)


def _collect(shards: list[str]) -> dict:
    """{(split, image id): (shard, record path)}; refuses an id held with different content."""
    found = {}
    for shard in shards:
        for split in SPLITS:
            folder = os.path.join(shard, "records", split)
            if not os.path.isdir(folder):
                continue
            for name in sorted(os.listdir(folder)):
                if not name.endswith(".json") or not name[0].isdigit():  # temporaries, strays: as record_ids
                    continue
                image_id = int(name.split(".")[0])
                path = os.path.join(folder, name)
                _check_record(shard, path, split, image_id)
                other_split = next((s for s in SPLITS if (s, image_id) in found), None)
                if other_split is not None:
                    other = found[(other_split, image_id)][1]
                    if other_split == split and _same_file(other, path):
                        continue  # the same image rendered twice (rendering is deterministic): keep one
                    raise MergeError(f"image id {image_id} is in more than one shard with different content "
                                     f"({other} vs {path}); were the shards made by different runs?")
                found[(split, image_id)] = (shard, path)
    return found


def _sensor_files(image: dict) -> list:
    """The depth sensor's files of an image record, where it has them (its depth, its IR pair)."""
    return ([image["depth_sensor_file"]] if "depth_sensor_file" in image else []) + list(image.get("ir_files", []))


def _check_record(shard: str, path: str, split: str, image_id: int) -> dict:
    """A shard's record, read and checked before anything is written; MergeError naming it."""
    try:
        record = read_json(path)
    except ValueError as exc:
        raise MergeError(f"{exc}; rerun that shard (delete the record first) to repair it") from None
    image = record.get("image") if isinstance(record, dict) else None
    anns = record.get("annotations") if isinstance(record, dict) else None
    ok = (isinstance(image, dict) and image.get("id") == image_id and image.get("split", split) == split
          and isinstance(image.get("file_name"), str) and isinstance(image.get("depth_file"), str)
          and isinstance(anns, list) and all(isinstance(a, dict) and isinstance(a.get("mesh_file"), str)
                                             for a in anns))
    if not ok:
        raise MergeError(f"{path}: not a record of {split} image {image_id:06d} (image with id, file_name, "
                         f"depth_file; annotations with mesh_file); rerun that shard (delete the record first) "
                         f"to repair it")
    digests = image.get("sha256") if isinstance(image.get("sha256"), dict) else {}
    if "depth_sensor_file" in image and not isinstance(image["depth_sensor_file"], str):
        raise MergeError(f"{path}: depth_sensor_file is not a path; rerun that shard (delete the record first) "
                         f"to repair it")
    ir = image.get("ir_files", [])
    if not (isinstance(ir, list) and all(isinstance(rel, str) for rel in ir)):
        raise MergeError(f"{path}: ir_files is not a list of paths; rerun that shard (delete the record first) "
                         f"to repair it")
    for rel in [image["file_name"], image["depth_file"], *_sensor_files(image), *(a["mesh_file"] for a in anns)]:
        if os.path.isabs(rel) or ".." in rel.replace("\\", "/").split("/"):
            raise MergeError(f"{path}: lists {rel!r}, outside the shard folder")
        src = os.path.join(shard, rel)
        if not os.path.isfile(src):
            raise MergeError(f"{shard}: {rel} is missing although record {os.path.relpath(path, shard)} "
                             f"lists it; rerun that shard to repair it")
        if rel in digests and sha256_file(src) != digests[rel]:
            raise MergeError(f"{src}: its bytes differ from those the shard wrote (sha256 in "
                             f"{os.path.relpath(path, shard)}); delete that record and rerun the shard")
    return record


def _shard_fingerprint(shards: list[str]) -> dict | None:
    """The shards' common input fingerprint; MergeError naming a shard made from other inputs."""
    first = None
    for s in shards:
        fp = read_fingerprint(s)
        if fp is None:
            continue
        if first is None:
            first = (s, fp)
            continue
        changes = fingerprint_changes(first[1], fp)
        if changes:
            raise MergeError(f"{s} was made from other inputs than {first[0]} ({'; '.join(changes)}); "
                             f"shards of one dataset need the same meshes and Blender")
    return first[1] if first else None


def merge_shards(out_dir: str, shards: list[str], allow_partial: bool = False, log=print) -> dict:
    """Merge dataset folders ``shards`` into ``out_dir``; returns {split: (images, instances)}.

    Raises:
        MergeError: a shard is not a dataset, the configs differ, or ids conflict.
    """
    if not shards:
        raise MergeError("no shard folders given")
    out_real = os.path.realpath(out_dir)
    for s in shards:
        if os.path.realpath(s) == out_real:
            raise MergeError(f"{s}: a shard cannot also be the output folder")
    configs = [read_dataset_config(s) for s in shards]
    cfg = configs[0][0]
    for s, (c, _) in zip(shards[1:], configs[1:]):
        diff = _differences(cfg, c)
        if diff:
            raise MergeError(f"{s} was made with other settings than {shards[0]} ({'; '.join(diff[:4])}); "
                             f"shards of one dataset need the same preset, seed and --num")
    records = _collect(shards)  # every record read and checked before anything is written
    fingerprint = _shard_fingerprint(shards)
    with hold_folder(out_dir):
        return _merge_into(out_dir, shards, cfg, configs, records, fingerprint, allow_partial, log)


def _merge_into(out_dir, shards, cfg, configs, records, fingerprint, allow_partial, log) -> dict:
    fresh = not os.path.exists(os.path.join(out_dir, "config.toml"))
    # Refuses an output folder of another dataset (or other inputs) before writing to it.
    info = prepare_output(cfg, out_dir, log=log, fingerprint=fingerprint)
    if fresh:  # a new dataset was created when its earliest shard was
        created = min(c for _, c in configs if c) if any(c for _, c in configs) else ""
        with open(os.path.join(shards[0], "config.toml"), "rb") as fh:
            text = b"\n".join(line for line in fh.read().split(b"\n") if not line.startswith(b"created = "))
        atomic_write(os.path.join(out_dir, "config.toml"), f'created = "{created}"\n'.encode() + text)
        info["date_created"] = created
    writer.remove_stray_temporaries(out_dir)
    for (split, image_id), (_, path) in records.items():
        existing = record_path(out_dir, split, image_id)
        if os.path.exists(existing) and not _same_file(existing, path):
            raise MergeError(f"{out_dir} already holds {split} image {image_id:06d} with other content than "
                             f"{path}; merge into a new folder")

    new = 0
    for (split, image_id), (shard, path) in sorted(records.items(), key=lambda kv: kv[0][1]):
        dst_record = record_path(out_dir, split, image_id)
        if os.path.exists(dst_record):
            continue
        record = read_json(path)
        image = record["image"]
        files = [image["file_name"], image["depth_file"], *_sensor_files(image),
                 *sorted({a["mesh_file"] for a in record["annotations"]})]
        for rel in files:
            src, dst = os.path.join(shard, rel), os.path.join(out_dir, rel)
            if not os.path.isfile(src):
                raise MergeError(f"{shard}: {rel} is missing although record {os.path.relpath(path, shard)} "
                                 f"lists it; rerun that shard to repair it")
            if os.path.exists(dst):
                if not _same_file(src, dst):
                    raise MergeError(f"{rel} differs between {shard} and {out_dir}")
                continue
            _place(src, dst)
        _place(path, dst_record)  # last: its presence marks the image merged
        new += 1

    # An occlusion target's calibration is the same in every shard (it depends on the preset alone).
    calibrations = [os.path.join(s, "occlusion.json") for s in shards if os.path.isfile(os.path.join(s, "occlusion.json"))]
    if calibrations and not os.path.exists(os.path.join(out_dir, "occlusion.json")):
        _place(calibrations[0], os.path.join(out_dir, "occlusion.json"))

    planned = {(j.split, j.image_id) for j in plan_images(cfg)}
    have = {(s, i) for s in SPLITS for i in record_ids(out_dir, s)}
    missing = sorted(planned - have, key=lambda k: k[1])
    counts = writer.write_split_files(out_dir, info)
    log(f"merged {len(shards)} shard folders into {out_dir}: {new} new images, "
        + ", ".join(f"{s} {ni} images / {na} instances" for s, (ni, na) in counts.items()))
    if missing:
        ids = ", ".join(f"{i:06d}" for _, i in missing[:10]) + (" ..." if len(missing) > 10 else "")
        msg = f"{len(missing)} of {len(planned)} planned images are missing ({ids}); rerun their shards and merge again"
        if not allow_partial:
            raise IncompleteDataset(msg)
        log(f"warning: {msg}")
    if cfg.occlusion.target:  # the shards only reported theirs: the merged dataset is judged as one run's
        e = cfg.occlusion.edges
        report_reached(cfg, dataset_counts(out_dir, (e.lo, e.hi)), whole=not missing, log=log)
    return counts


def run_merge(out_dir: str, shards: list[str], allow_partial: bool = False) -> int:
    """``merge_shards`` as a command: prints why it failed and returns the exit code (module docstring)."""
    return run(lambda _: merge_shards(out_dir, shards, allow_partial), what="merging")


def main(argv=None) -> int:
    """The merge command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_merge, argv, what="merging")


def _merge(argv) -> None:
    p = ArgumentParser(prog="python -m pipeline.merge", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="dataset folder to create or extend")
    p.add_argument("shards", nargs="+", help="shard folders (render.py --shard K/N --out ...)")
    p.add_argument("--allow-partial", action="store_true",
                   help="exit 0 even if some planned images are in no shard yet")
    args = p.parse_args(argv)
    merge_shards(args.out, args.shards, args.allow_partial)


if __name__ == "__main__":
    sys.exit(main())
