"""Folders that the public ViTA-Seg and C2F-Seg loaders read as they are: ``convert_dataset``.

Each target is the layout one family of loaders expects under its data root: annotation file
names, the image folder each split's ``file_name`` entries are relative to, and the side files
the loaders open even when they do not use them. Every expectation names the file it comes
from, in the public repositories as read on 2026-12-14:

- ViTA-Seg: github.com/D0d0-10/ViTA-Seg at f92af45, ``dataset.py`` (``ViTASimDataset``,
  ``COCOADataset``, ``KINSDataset``), ``config_dual_head_hybrid_fused.yaml`` (``data:``) and
  ``training_dual_head_hybrid_fused.py`` (``create_datasets``).
- C2F-Seg: github.com/amazon-science/c2f-seg at 817d656, ``data/dataloader_COCOA.py``
  (``COCOA_VQ_dataset``, ``COCOA_Fusion_dataset``), ``data/dataloader_KINS.py``
  (``KINS_VQ_dataset``, ``Kins_Fusion_dataset``, ``KINS_Aisformer_VRSP_Intersection``),
  ``configs/*.yml`` (``root_path``).

The folder is built beside ``out`` under a hidden temporary name and renamed into place at
the end, so a failed or killed run never leaves a half-written ``out``. Images are hard
links to the dataset's files where the file system allows it (they survive moving either
folder and cost no space), else copies; ``images="symlink"`` writes absolute symbolic links
instead (``out`` may move, the dataset may not) and ``"copy"`` copies.
"""

from __future__ import annotations

import os
import pickle
import shutil
import tempfile
from dataclasses import dataclass, field, replace

from .dataset import load_dataset
from .convert import to_cocoa_cls, to_cocoa_regions, to_kins
from .rle import polygons_to_rle
from .fileio import atomic_write, write_json
from .lock import folder_holder

__all__ = ["TARGETS", "RENAMED", "IMAGE_MODES", "BadInput", "Target", "Converted", "convert_dataset"]


class BadInput(ValueError):
    """The dataset, the target or the output folder cannot be used as given (exit status 2)."""


@dataclass(frozen=True)
class Target:
    """One layout.

    Attributes:
        name: the ``--to`` value.
        summary: one line for ``--help``.
        build: (view, split, file_name) -> the split's annotation dict.
        annotations: {our split: annotation file name in ``out``}.
        images: {our split: folder in ``out`` that ``file_name`` entries are relative to}.
        side: {kind: {our split: (file names)}}; kinds: ``fusion`` (an empty pickled dict),
            ``cocoa_list`` (``<annotation index>,<absolute image path>`` lines), ``kins_list``
            (``<image id>_<index among the image's annotations>_<category id>`` lines),
            ``kins_coco`` (an AISFormer-style ``instances_*.json``).
        readers: where the expectations come from (repository, file, class).
    """

    name: str
    summary: str
    build: object
    annotations: dict
    images: dict
    side: dict = field(default_factory=dict)
    readers: tuple = ()


_COCO_IMAGES = {"train": "train2014", "val": "val2014"}
_KINS_IMAGES = {"train": os.path.join("training", "image_2"), "val": os.path.join("testing", "image_2")}
_KINS_FILES = {"train": "update_train_2020.json", "val": "update_test_2020.json"}
_FUSION = {"train": ("fusion_train.pkl",), "val": ("fusion_test.pkl",)}

TARGETS = {t.name: t for t in (
    Target("vitaseg", "ViTA-Seg's synthetic set (ViTASim_amodal_*2014_with_classes.json, {train,val}2014/)",
           to_cocoa_cls,
           {"train": "ViTASim_amodal_train2014_with_classes.json", "val": "ViTASim_amodal_val2014_with_classes.json"},
           _COCO_IMAGES, {"fusion": _FUSION},
           ("D0d0-10/ViTA-Seg dataset.py ViTASimDataset", "D0d0-10/ViTA-Seg config_dual_head_hybrid_fused.yaml data.vitasim")),
    Target("cocoa-cls", "COCOA-cls (COCO_amodal_*2014_with_classes.json, {train,val}2014/), ViTA-Seg's COCOA loader",
           to_cocoa_cls,
           {"train": "COCO_amodal_train2014_with_classes.json", "val": "COCO_amodal_val2014_with_classes.json"},
           _COCO_IMAGES, {},
           ("D0d0-10/ViTA-Seg dataset.py COCOADataset", "D0d0-10/ViTA-Seg config_dual_head_hybrid_fused.yaml data.cocoa")),
    Target("c2f-cocoa", "cocoa-cls plus the list and fusion files C2F-Seg's COCOA loaders open",
           to_cocoa_cls,
           {"train": "COCO_amodal_train2014_with_classes.json", "val": "COCO_amodal_val2014_with_classes.json"},
           _COCO_IMAGES,
           {"fusion": _FUSION,
            "cocoa_list": {"train": ("c2f_seg_train_list.txt", "vq_train_list.txt"),
                           "val": ("c2f_seg_test_list.txt", "vq_val_list.txt")}},
           ("amazon-science/c2f-seg data/dataloader_COCOA.py COCOA_VQ_dataset, COCOA_Fusion_dataset",)),
    Target("kins", "KINS-2020 (update_{train,test}_2020.json, {training,testing}/image_2/), integer boxes",
           to_kins, _KINS_FILES, _KINS_IMAGES, {},
           ("D0d0-10/ViTA-Seg dataset.py KINSDataset", "D0d0-10/ViTA-Seg config_dual_head_hybrid_fused.yaml data.kins")),
    Target("c2f-kins", "kins plus the list, fusion and instances_*.json files C2F-Seg's KINS loaders open",
           to_kins, _KINS_FILES, _KINS_IMAGES,
           {"fusion": _FUSION,
            "kins_list": {"train": ("c2f_seg_train_list.txt", "vq_train_list.txt"),
                          "val": ("c2f_seg_test_list.txt", "vq_test_list.txt")},
            "kins_coco": {"train": ("instances_train.json",), "val": ("instances_val_upate.json",)}},
           ("amazon-science/c2f-seg data/dataloader_KINS.py KINS_VQ_dataset, Kins_Fusion_dataset",)),
    Target("cocoa-regions", "the original COCOA regions format (COCO_amodal_{train,val}2014.json, {train,val}2014/)",
           to_cocoa_regions, {"train": "COCO_amodal_train2014.json", "val": "COCO_amodal_val2014.json"},
           _COCO_IMAGES, {}, ("COCOA (Zhu et al. 2017) release format",)),
)}

RENAMED = {"cocoa": "cocoa-regions (the original COCOA regions format) or cocoa-cls (the flat "
                    "COCOA-cls file ViTA-Seg and C2F-Seg read)"}
IMAGE_MODES = ("link", "copy", "symlink")
# np.genfromtxt, which C2F-Seg reads its list files with, splits lines on whitespace and drops
# everything after '#'; the loaders split a line on ','.
_LIST_UNSAFE = set(" \t\n\r#,")


@dataclass
class Converted:
    """What ``convert_dataset`` wrote.

    Attributes:
        out: the folder.
        files: paths written under ``out`` (annotation and side files), relative to it.
        images: {"link" | "copy" | "symlink": count}.
        warnings: things a reader of these files should know.
    """

    out: str
    files: list
    images: dict
    warnings: list


def _inside(path: str, folder: str) -> bool:
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _refuse_if_being_written(root: str) -> None:
    """A render, farm or merge holds ``root``'s lock while it writes: convert a finished dataset."""
    who = folder_holder(root)
    if who is not None:
        raise BadInput(f"{root} is being written by another run ({who}); convert it once that run has finished")


def _check_out(root: str, out: str, force: bool) -> None:
    if _inside(out, root) or _inside(root, out):
        raise BadInput(f"--out {out} and the dataset {root} must not contain each other; "
                       f"write the converted folder beside the dataset")
    if os.path.lexists(out) and not os.path.isdir(out):
        raise BadInput(f"--out {out} exists and is not a folder")
    if os.path.isdir(out) and os.listdir(out) and not force:
        raise BadInput(f"--out {out} exists and is not empty; pass --force to replace it")
    if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
        raise BadInput(f"--out {out}: its parent folder does not exist")


def _list_root(target: Target, out: str, list_root: str | None) -> str | None:
    if "cocoa_list" not in target.side:
        if list_root is not None:
            raise BadInput(f"--list-root only applies to c2f-cocoa (its list files hold image paths), not {target.name}")
        return None
    root = list_root if list_root is not None else os.path.abspath(out)
    if not os.path.isabs(root):
        raise BadInput(f"--list-root {root} must be an absolute path (C2F-Seg opens the listed paths as they are)")
    bad = sorted(_LIST_UNSAFE & set(root))
    if bad:
        raise BadInput(f"image root {root!r} holds {' '.join(repr(c) for c in bad)}, which C2F-Seg's list files "
                       f"cannot carry (np.genfromtxt splits on whitespace and '#', the loader on ','); "
                       f"choose another --out or pass --list-root")
    return root


def _pick_splits(view, target: Target, splits, warnings: list) -> list[str]:
    if splits is None:
        chosen = [s for s in view.splits if view.images(s)]
        for s in chosen:
            if s not in target.annotations:
                warnings.append(f"split {s} left out: {target.name} has room for "
                                f"{' and '.join(target.annotations)} only")
        chosen = [s for s in chosen if s in target.annotations]
    else:
        chosen = list(dict.fromkeys(splits))
        unknown = [s for s in chosen if s not in view.splits]
        if unknown:
            raise BadInput(f"{view.root}: no split {', '.join(unknown)} (has {', '.join(view.splits)})")
        no_slot = [s for s in chosen if s not in target.annotations]
        if no_slot:
            raise BadInput(f"{target.name} has room for splits {' and '.join(target.annotations)}, "
                           f"not {', '.join(no_slot)}")
    if not any(view.images(s) for s in chosen):
        raise BadInput(f"{view.root}: no images in split {', '.join(chosen) or '(none)'}; nothing to convert")
    for s in target.annotations:
        if s not in chosen and "fusion" in target.side:
            warnings.append(f"no {s} split written: the {target.name} loaders also open "
                            f"{target.annotations[s]} when they train")
    return chosen


def _place(src: str, dst: str, mode: str, counts: dict) -> None:
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    if mode == "symlink":
        os.symlink(os.path.abspath(src), dst)
        counts["symlink"] += 1
        return
    if mode == "link":
        try:
            os.link(src, dst)
            counts["link"] += 1
            return
        except OSError:
            pass  # another file system, or links not allowed: copy instead
    shutil.copyfile(src, dst)
    counts["copy"] += 1


def _side_files(target: Target, split: str, data: dict, list_root: str | None, view, warnings: list) -> dict:
    """{file name: bytes or dict (JSON)} of a split's side files."""
    files = {}
    sizes = {im["id"]: (im["height"], im["width"]) for im in data["images"]}
    for kind, per_split in target.side.items():
        file_names = per_split.get(split, ())
        if not file_names:
            continue
        if kind == "fusion":
            content = pickle.dumps({}, protocol=4)
        elif kind == "cocoa_list":
            folder = os.path.join(list_root, target.images[split])
            names = {im["id"]: im["file_name"] for im in data["images"]}
            lines = [f"{i},{os.path.join(folder, names[a['image_id']])}" for i, a in enumerate(data["annotations"])]
            content = "".join(line + "\n" for line in lines).encode()
        elif kind == "kins_list":
            seen, lines = {}, []
            for a in data["annotations"]:
                k = seen.get(a["image_id"], 0)
                seen[a["image_id"]] = k + 1
                lines.append(f"{a['image_id']}_{k}_{a['category_id']}")
            content = "".join(line + "\n" for line in lines).encode()
        elif kind == "kins_coco":
            content = to_kins(view, split, style="aisformer")
        elif kind == "kins_eval":
            per_image, lines = {}, []
            for a in data["annotations"]:
                rows = per_image.setdefault(a["image_id"], [])
                lines.append(f"{a['image_id']}_{len(rows)}")
                visible = polygons_to_rle(a["i_segm"], *sizes[a["image_id"]])
                rows.append({"pred_visible_mask": visible, "gt_visible_mask": visible,
                             "gt_full_mask": a["a_segm"], "pred_visible_mask_bbox": a["i_bbox"]})
            pkl_name, list_name = file_names
            files[pkl_name] = pickle.dumps(per_image, protocol=4)
            files[list_name] = "".join(line + "\n" for line in lines).encode()
            continue
        else:
            raise AssertionError(kind)
        if kind.endswith("_list") and len(data["annotations"]) < 2:
            warnings.append(f"{', '.join(file_names)}: {len(data['annotations'])} line(s); C2F-Seg's loaders need at "
                            f"least two (np.genfromtxt returns a 0-d array for one line)")
        for name in file_names:
            files[name] = content
    return files


def convert_dataset(root: str, target: str, out: str, splits=None, images: str = "link",
                    list_root: str | None = None, force: bool = False, gt_visible_eval: bool = False,
                    log=None) -> Converted:
    """Write ``root`` as the folder ``target``'s loaders read (module docstring).

    Args:
        root: dataset folder written by pipeline/render.py.
        target: a ``TARGETS`` name.
        out: the folder to write; it must not exist, be empty, or ``force`` replaces it.
        splits: our split names (default: every split with images that the target has room for).
        images: one of ``IMAGE_MODES``.
        list_root: the absolute folder that C2F-Seg's COCOA list files name images under
            (default: ``out``'s absolute path); for a folder that will be moved.
        force: replace a non-empty ``out``.
        gt_visible_eval: c2f-kins only: also write the evaluation files C2F-Seg's KINS test
            loader (``KINS_Aisformer_VRSP_Intersection``) opens, ``kins_intersection.pkl`` and
            ``kins_intersection_list.txt`` (``<image id>_<index>`` lines), from the val split, with
            the ground-truth visible mask where C2F-Seg expects AISFormer's prediction.
        log: called with a progress line per split (polygon tracing takes a few ms a mask).

    Raises:
        BadInput: for an unknown target, a missing or unreadable dataset, an output folder
            that cannot be used, an unknown split, a missing image or a mask that does not decode.
        OSError: when writing fails (nothing is left at ``out`` then).
    """
    if target not in TARGETS:
        if target in RENAMED:
            raise BadInput(f"--to {target} is now --to {RENAMED[target]}")
        raise BadInput(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    if images not in IMAGE_MODES:
        raise BadInput(f"unknown images mode {images!r}; choose one of {', '.join(IMAGE_MODES)}")
    t = TARGETS[target]
    if gt_visible_eval:
        if "kins_list" not in t.side:
            raise BadInput(f"--gt-visible-eval only applies to c2f-kins, not {target}")
        t = replace(t, side={**t.side, "kins_eval": {"val": ("kins_intersection.pkl", "kins_intersection_list.txt")}})
    _refuse_if_being_written(root)
    try:
        view = load_dataset(root)
    except FileNotFoundError as exc:
        raise BadInput(str(exc)) from None
    if view.load_problems:
        raise BadInput(f"{root}: {view.load_problems[0]}; run python -m pipeline.check on the dataset")
    if out.endswith(".json"):
        raise BadInput(f"--out {out}: the targets write a folder (annotation files, images, side files); "
                       f"name a folder, e.g. --out {out[:-5]}")
    out = os.path.abspath(out)
    _check_out(root, out, force)
    lroot = _list_root(t, out, list_root)
    warnings = []
    chosen = _pick_splits(view, t, splits, warnings)
    if gt_visible_eval and "val" not in chosen:
        raise BadInput("--gt-visible-eval writes C2F-Seg's KINS test files from the val split, which is not converted")

    # Everything is built and checked in memory first: bad input fails before anything is written.
    plan, links = {}, []
    for split in chosen:
        sources = {}
        for im in view.images(split):
            name = os.path.basename(im["file_name"])
            src = os.path.join(root, im["file_name"])
            if name in sources:
                raise BadInput(f"{split}: images {sources[name]} and {src} share the file name {name}")
            if not os.path.isfile(src):
                raise BadInput(f"{split} image {im.get('id')}: {src} is missing; run python -m pipeline.check")
            sources[name] = src
            links.append((src, os.path.join(t.images[split], name)))
        if log:
            log(f"{split}: {len(sources)} images, {len(view.annotations(split))} annotations -> "
                f"{t.annotations[split]}, {t.images[split]}/")
        try:
            data = t.build(view, split)
            plan[t.annotations[split]] = data
            plan.update(_side_files(t, split, data, lroot, view, warnings))
        except KeyError as exc:
            raise BadInput(f"{root} {split}: an entry lacks the field {exc}; run python -m pipeline.check") from None
        except (ValueError, TypeError) as exc:
            raise BadInput(f"{root} {split}: {exc}") from None

    parent, base = os.path.split(out)
    tmp = tempfile.mkdtemp(prefix=f".{base}.partial-", dir=parent)
    counts = dict.fromkeys(IMAGE_MODES, 0)
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for src, rel in links:
            _place(src, os.path.join(tmp, rel), images, counts)
        for name, content in plan.items():
            path = os.path.join(tmp, name)
            write_json(path, content) if isinstance(content, dict) else atomic_write(path, content)
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Converted(out=out, files=sorted(plan), images=counts, warnings=warnings)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _swap_into_place(tmp: str, out: str) -> None:
    """Rename the finished ``tmp`` to ``out``, replacing what ``out`` held only once ``tmp`` is complete."""
    if not os.path.isdir(out):
        os.rename(tmp, out)
        return
    old = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.old-", dir=os.path.dirname(out))
    os.rmdir(old)
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
