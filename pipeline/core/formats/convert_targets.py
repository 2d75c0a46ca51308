"""Folders that public amodal, pose and segmentation code reads as it is: ``convert_dataset``.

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
- BOP (``--to bop``, ``bop.py``): the BOP toolkit's ``docs/bop_datasets_format.md`` and
  ``bop_toolkit_lib/inout.py``; Ultralytics YOLO segmentation (``--to yolo-seg``, ``yolo.py``).

Before anything is written the source must pass the checks ``pipeline.check`` would flag
it with for the files a conversion reads (``checks.check_files``, ``check_images_decode``,
``check_file_hashes``): a truncated PNG or a missing mesh is bad input, not a converted copy.

The folder is built beside ``out`` under a hidden temporary name and renamed into place at
the end, so a failed or killed run never leaves a half-written ``out``. Where ``out`` is an
existing folder that cannot be renamed over (a mount point, or a folder in a parent that is
not writable) it is built inside ``out`` instead and moved into place entry by entry at the
end. A symbolic link ``out`` is written through (its target folder gets the files). Images
are copies by default, so that editing or augmenting them in place leaves the dataset alone;
``images="link"`` makes hard links (no space; the files are the dataset's own), ``"symlink"``
absolute symbolic links (``out`` may move, the dataset may not). Every conversion ends by
writing ``convert_manifest.MANIFEST_NAME``, the hashes of every file it wrote, which
``pipeline.check`` compares on a converted folder.
"""

from __future__ import annotations

import os
import pickle
import shutil
import tempfile
from dataclasses import dataclass, field, replace

from ..annotation.rle import polygons_to_rle
from ..base.fileio import atomic_write, write_json
from ..base.runner import check_output_folder
from ..checks.checks import check_file_hashes, check_files, check_images_decode
from ..folder.dataset import load_dataset
from ..folder.lock import folder_holder
from .bop import BOP_RGB_CHOICES, BopOptions, bop_split_names, write_bop
from .convert import BadInput, to_cocoa_cls, to_cocoa_regions, to_kins
from .convert_manifest import MANIFEST_NAME, hash_folder, manifest
from .yolo import write_yolo

__all__ = ["TARGETS", "RENAMED", "IMAGE_MODES", "MASK_CHOICES", "DEPTH_CHOICES", "BOP_RGB_CHOICES", "BadInput",
           "Target", "Converted", "convert_dataset"]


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
            ``kins_coco`` (an AISFormer-style ``instances_*.json``), ``cocoa_fusion`` (a
            ``fusion_*.pkl`` of ground-truth entries and the ``<dataset>,<image id>,<index>``
            list lines that C2F-Seg's COCOA loader resolves under its ``root_path``).
        readers: where the expectations come from (repository, file, class).
        image_name: (split, image entry) -> its file name in ``images[split]``; None keeps ours.
        aliases: {our split: a second name for the split's annotation file}.
        writer: for a whole-folder layout (BOP, YOLO): ``(view, splits, folder, options, log)``
            writes everything into ``folder`` (``place`` / ``write``); ``build`` and ``side`` are unused.
    """

    name: str
    summary: str
    build: object
    annotations: dict
    images: dict
    side: dict = field(default_factory=dict)
    readers: tuple = ()
    image_name: object = None
    aliases: dict = field(default_factory=dict)
    writer: object = None


_COCO_IMAGES = {"train": "train2014", "val": "val2014"}
_KINS_IMAGES = {"train": os.path.join("training", "image_2"), "val": os.path.join("testing", "image_2")}
_KINS_FILES = {"train": "update_train_2020.json", "val": "update_test_2020.json"}
_FUSION = {"train": ("fusion_train.pkl",), "val": ("fusion_test.pkl",)}
_COCOA_FILES = {"train": "COCO_amodal_train2014_with_classes.json", "val": "COCO_amodal_val2014_with_classes.json"}
C2F_COCOA_DATASET = "COCOA"  # the <dataset> field of C2F-Seg's three-field COCOA list lines


def _c2f_cocoa_image(split: str, im: dict) -> str:
    """The name C2F-Seg's COCOA loader builds for a three-field line: ``COCO_{train,val}2014_<12-digit id>.jpg``.

    The file keeps its PNG bytes: both readers involved (PIL ``Image.open``, OpenCV
    ``imread``) pick the decoder from the file's signature, not its name.
    """
    return f"COCO_{split}2014_{int(im['id']):012d}.jpg"


def _write_bop(view, splits, folder, options, log):
    write_bop(view, splits, folder, options["bop"], log, options["warnings"])


def _write_yolo(view, splits, folder, options, log):
    write_yolo(view, splits, folder, options["yolo_masks"], log, options["warnings"])

TARGETS = {t.name: t for t in (
    Target("vitaseg", "ViTA-Seg's synthetic set (ViTASim_amodal_*2014_with_classes.json, {train,val}2014/)",
           to_cocoa_cls,
           {"train": "ViTASim_amodal_train2014_with_classes.json", "val": "ViTASim_amodal_val2014_with_classes.json"},
           _COCO_IMAGES, {"fusion": _FUSION},
           ("D0d0-10/ViTA-Seg dataset.py ViTASimDataset", "D0d0-10/ViTA-Seg config_dual_head_hybrid_fused.yaml data.vitasim")),
    Target("cocoa-cls", "COCOA-cls (COCO_amodal_*2014_with_classes.json, {train,val}2014/), ViTA-Seg's COCOA loader",
           to_cocoa_cls, _COCOA_FILES, _COCO_IMAGES, {},
           ("D0d0-10/ViTA-Seg dataset.py COCOADataset", "D0d0-10/ViTA-Seg config_dual_head_hybrid_fused.yaml data.cocoa",
            "D0d0-10/ViTA-Seg training_dual_head_hybrid_fused.py create_dataset (COCOA_*_with_classes.json)"),
           aliases={"train": "COCOA_train_with_classes.json", "val": "COCOA_val_with_classes.json"}),
    Target("c2f-cocoa", "cocoa-cls plus the list and fusion files C2F-Seg's COCOA loaders open",
           to_cocoa_cls, _COCOA_FILES, _COCO_IMAGES,
           {"cocoa_fusion": {"train": ("fusion_train.pkl", "c2f_seg_train_list.txt"),
                             "val": ("fusion_test.pkl", "c2f_seg_test_list.txt")},
            "cocoa_list": {"train": ("vq_train_list.txt",), "val": ("vq_val_list.txt",)}},
           ("amazon-science/c2f-seg data/dataloader_COCOA.py COCOA_VQ_dataset, COCOA_Fusion_dataset",),
           image_name=_c2f_cocoa_image),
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
    Target("bop", "BOP for 6D pose (models/, models_eval/, camera.json, train_pbr/ and test/ scenes, test targets)",
           None, {"train": "train_pbr/", "val": "test/"}, {"train": "train_pbr", "val": "test"}, {},
           ("thodan/bop_toolkit docs/bop_datasets_format.md, bop_toolkit_lib/inout.py",), writer=_write_bop),
    Target("yolo-seg", "Ultralytics YOLO segmentation (images/, labels/ polygons, data.yaml); visible masks",
           None, {"train": "labels/train/", "val": "labels/val/"}, {"train": "images/train", "val": "images/val"}, {},
           ("ultralytics docs/datasets/segment (label format), ultralytics/data/utils.py check_det_dataset",),
           writer=_write_yolo),
)}
MASK_CHOICES = ("visible", "amodal")

RENAMED = {"cocoa": "cocoa-regions (the original COCOA regions format) or cocoa-cls (the flat "
                    "COCOA-cls file ViTA-Seg and C2F-Seg read)"}
IMAGE_MODES = ("copy", "link", "symlink")
DEPTH_CHOICES = ("ideal", "sensor")  # bop: depth/ from each record's depth_file or depth_sensor_file
# np.genfromtxt, which C2F-Seg reads its list files with, splits lines on whitespace and drops
# everything after '#'; the loaders split a line on ','.
_LIST_UNSAFE = set(" \t\n\r#,")


@dataclass
class Converted:
    """What ``convert_dataset`` wrote.

    Attributes:
        out: the folder.
        files: paths written under ``out`` (annotation, side, model and scene files), relative to it.
        images: {"copy" | "link" | "symlink" | "jpeg" (re-encoded): count}.
        warnings: things a reader of these files should know.
        per_image: how many per-image files (BOP masks, YOLO label files) were written besides.
    """

    out: str
    files: list
    images: dict
    warnings: list
    per_image: int = 0


class _Folder:
    """The hidden folder a conversion is built in: images placed, files written, both counted."""

    def __init__(self, path: str, images: str):
        self.path, self.mode = path, images
        self.files, self.per_image = [], 0
        self.counts = dict.fromkeys(IMAGE_MODES + ("jpeg",), 0)

    def place(self, src: str, rel: str) -> None:
        _place(src, os.path.join(self.path, rel), self.mode, self.counts)

    def write_image(self, rel: str, content: bytes) -> None:
        """An image re-encoded for the target (BOP's JPEG RGB): counted with the images, not listed."""
        path = os.path.join(self.path, rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "wb") as fh:
            fh.write(content)
        self.counts["jpeg"] += 1

    def write(self, rel: str, content, listed: bool = True) -> None:
        """``content``: a dict or list (JSON), str or bytes. Per-image files (``listed=False``) skip
        the fsync of each write: ``sync`` covers them once before the folder is renamed into place."""
        path = os.path.join(self.path, rel)
        if isinstance(content, (dict, list)):
            write_json(path, content)
        elif listed:
            atomic_write(path, content.encode() if isinstance(content, str) else content)
        else:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as fh:
                fh.write(content.encode() if isinstance(content, str) else content)
        if listed:
            self.files.append(rel)
        else:
            self.per_image += 1

    def sync(self) -> None:
        if (self.per_image or self.counts["jpeg"]) and hasattr(os, "sync"):
            os.sync()


def _inside(path: str, folder: str) -> bool:
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _refuse_if_being_written(root: str) -> None:
    """A render, farm or merge holds ``root``'s lock while it writes: convert a finished dataset."""
    who = folder_holder(root)
    if who is not None:
        raise BadInput(f"{root} is being written by another run ({who}); convert it once that run has finished")


def _check_out(root: str, out: str, force: bool) -> str:
    """Check ``out`` before any work; returns the folder to write (a symbolic link's target folder)."""
    if os.path.islink(out):
        real = os.path.realpath(out)
        if not os.path.isdir(real):
            raise BadInput(f"--out {out} is a symbolic link to {real}, which is not a folder; "
                           f"make that folder or name another --out")
        out = real  # written through: the link stays, its folder gets the files
    # A read-only or unwritable place is bad input, as for render. What --out may replace is this
    # function's own policy (below: never the dataset, nothing non-empty without --force).
    check_output_folder(out, "--out", force=True)
    if _inside(out, root) or _inside(root, out):
        raise BadInput(f"--out {out} and the dataset {root} must not contain each other; "
                       f"write the converted folder beside the dataset")
    if os.path.lexists(out) and not os.path.isdir(out):
        raise BadInput(f"--out {out} exists and is not a folder")
    if os.path.isdir(out) and os.listdir(out) and not force:
        raise BadInput(f"--out {out} exists and is not empty; pass --force to replace it")
    above = os.path.dirname(os.path.abspath(out))
    while not os.path.lexists(above):  # missing parents are made (and removed again on failure)
        above = os.path.dirname(above)
    if not os.path.isdir(above):
        raise BadInput(f"--out {out}: {above} is not a folder")
    return out


def _in_place(out: str) -> bool:
    """Whether ``out`` must be filled where it is: an existing folder that a rename cannot replace
    (a mount point, or one whose parent folder is not writable)."""
    if not os.path.isdir(out):
        return False
    return os.path.ismount(out) or not os.access(os.path.dirname(out), os.W_OK | os.X_OK)


def _check_source(view, splits: list) -> None:
    """Refuse a source that ``pipeline.check`` would flag in the files a conversion reads (module docstring)."""
    part = replace(view, splits=tuple(splits))
    found = check_files(part) + check_images_decode(part) + check_file_hashes(part)
    if found:
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise BadInput(f"{view.root}: {found[0]}{more}; run python -m pipeline.check on the dataset")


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
        if s not in chosen and ("fusion" in target.side or "cocoa_fusion" in target.side):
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
        elif kind == "cocoa_fusion":
            # C2F-Seg's COCOA_Fusion_dataset resolves '<dataset>,<image id>,<index>' lines under its
            # root_path: the image at {train,val}2014/COCO_{train,val}2014_<id>.jpg, the masks at
            # fusion[f"{dataset}_{image id}"][index]; the visible mask is ground truth here.
            per_image, lines = {}, []
            for a in data["annotations"]:
                rows = per_image.setdefault(f"{C2F_COCOA_DATASET}_{a['image_id']}", [])
                lines.append(f"{C2F_COCOA_DATASET},{a['image_id']},{len(rows)}")
                rows.append({"pred_visible_mask": a["visible_mask"], "gt_visible_mask": a["visible_mask"],
                             "gt_full_mask": a["segmentation"],
                             "pred_visible_mask_bbox": [int(v) for v in a["visible_bbox"]],
                             "occlude_rate": a["occlude_rate"]})
            pkl_name, list_name = file_names
            files[pkl_name] = pickle.dumps(per_image, protocol=4)
            files[list_name] = "".join(line + "\n" for line in lines).encode()
            if len(lines) < 2:
                warnings.append(f"{list_name}: {len(lines)} line(s); C2F-Seg's loaders need at least two "
                                f"(np.genfromtxt returns a 0-d array for one line)")
            continue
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


def convert_dataset(root: str, target: str, out: str, splits=None, images: str = "copy",
                    list_root: str | None = None, force: bool = False, gt_visible_eval: bool = False,
                    yolo_masks: str | None = None, depth: str = "ideal", bop_splits: dict | None = None,
                    bop_rgb: str = "auto", log=None) -> Converted:
    """Write ``root`` as the folder ``target``'s readers open (module docstring).

    Args:
        root: dataset folder written by pipeline/render.py.
        target: a ``TARGETS`` name.
        out: the folder to write; it must not exist, be empty, or ``force`` replaces it.
        splits: our split names (default: every split with images that the target has room for).
        images: one of ``IMAGE_MODES`` (default copies).
        list_root: the absolute folder that C2F-Seg's COCOA VQ list files name images under
            (default: ``out``'s absolute path); for a folder that will be moved.
        force: replace a non-empty ``out``.
        gt_visible_eval: c2f-kins only: also write the evaluation files C2F-Seg's KINS test
            loader (``KINS_Aisformer_VRSP_Intersection``) opens, ``kins_intersection.pkl`` and
            ``kins_intersection_list.txt`` (``<image id>_<index>`` lines), from the val split, with
            the ground-truth visible mask where C2F-Seg expects AISFormer's prediction.
        yolo_masks: yolo-seg only: ``visible`` (default, what an instance segmenter sees) or
            ``amodal`` masks as the label polygons.
        depth: bop only: ``ideal`` (each record's ``depth_file``, default) or ``sensor``
            (``depth_sensor_file``, the simulated depth camera's).
        bop_splits: bop only: {our split: BOP split folder} (default ``bop.DEFAULT_SPLITS``).
        bop_rgb: bop only: ``auto`` (JPEG in ``*_pbr`` folders, PNG elsewhere, as the toolkit's
            ``dataset_params`` expects), ``jpg`` or ``png``.
        log: called with a progress line per split (polygon tracing takes a few ms a mask).

    Raises:
        BadInput: for an unknown target, a missing or unreadable dataset, a source that
            ``pipeline.check`` would flag, an output folder that cannot be used, an unknown
            split, a missing image or a mask that does not decode.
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
    if yolo_masks is not None and t.writer is not _write_yolo:
        raise BadInput(f"--yolo-masks only applies to yolo-seg, not {target}")
    if yolo_masks is not None and yolo_masks not in MASK_CHOICES:
        raise BadInput(f"--yolo-masks {yolo_masks!r}: choose one of {', '.join(MASK_CHOICES)}")
    if depth not in DEPTH_CHOICES:
        raise BadInput(f"--depth {depth!r}: choose one of {', '.join(DEPTH_CHOICES)}")
    if depth != "ideal" and t.writer is not _write_bop:
        raise BadInput(f"--depth only applies to bop (the only target that writes depth images), not {target}")
    if (bop_splits is not None or bop_rgb != "auto") and t.writer is not _write_bop:
        raise BadInput(f"--bop-split and --bop-rgb only apply to bop, not {target}")
    if bop_rgb not in BOP_RGB_CHOICES:
        raise BadInput(f"--bop-rgb {bop_rgb!r}: choose one of {', '.join(BOP_RGB_CHOICES)}")
    if t.writer is _write_bop:
        names = bop_split_names(bop_splits)  # BadInput naming --bop-split
        t = replace(t, annotations={k: f"{v}/" for k, v in names.items()}, images=names)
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
    out = _check_out(root, os.path.abspath(out), force)
    lroot = _list_root(t, out, list_root)
    warnings = []
    chosen = _pick_splits(view, t, splits, warnings)
    if gt_visible_eval and "val" not in chosen:
        raise BadInput("--gt-visible-eval writes C2F-Seg's KINS test files from the val split, which is not converted")
    if depth == "sensor":
        lacking = [f"{s} image {im.get('id')}" for s in chosen for im in view.images(s)
                   if not isinstance(im.get("depth_sensor_file"), str)]
        if lacking:
            raise BadInput(f"--depth sensor: {root} has no sensor depth ({lacking[0]} has no depth_sensor_file; "
                           f"render with a [depth_sensor] kind other than ideal, or use --depth ideal)")
    _check_source(view, chosen)
    # Annotation-file targets are built and checked in memory first, so bad input fails before
    # anything is written; whole-folder targets (BOP, YOLO) write as they go into the hidden
    # folder, which is deleted when bad input turns up.
    plan, links = ({}, []) if t.writer else _plan(view, t, chosen, lroot, warnings, log)

    in_place = _in_place(out)
    parent, base = os.path.split(out)
    made = [] if in_place else _make_parents(parent)
    try:
        tmp = tempfile.mkdtemp(prefix=".partial-" if in_place else f".{base}.partial-", dir=out if in_place else parent)
    except BaseException:
        _remove_empty(made)
        raise
    folder = _Folder(tmp, images)
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        if t.writer:
            options = {"yolo_masks": yolo_masks or "visible", "warnings": warnings,
                       "bop": BopOptions(splits=t.images, rgb=bop_rgb, depth=depth, name=base)}
            try:
                t.writer(view, chosen, folder, options, log)
            except KeyError as exc:
                raise BadInput(f"{root}: an entry lacks the field {exc}; run python -m pipeline.check") from None
        for src, rel in links:
            folder.place(src, rel)
        for name, content in plan.items():
            folder.write(name, content)
        folder.sync()
        write_json(os.path.join(tmp, MANIFEST_NAME), manifest(target, root, images, hash_folder(tmp)))
        if in_place:
            _move_entries_into(tmp, out)
        else:
            _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(made)
        raise
    return Converted(out=out, files=sorted(folder.files + [MANIFEST_NAME]), images=folder.counts,
                     warnings=warnings, per_image=folder.per_image)


def _plan(view, t: Target, chosen: list, lroot, warnings: list, log):
    """({file name: dict or bytes}, [(source image, path in out)]) of an annotation-file target."""
    root, plan, links = view.root, {}, []
    for split in chosen:
        sources, written = {}, {}
        for im in view.images(split):
            name = t.image_name(split, im) if t.image_name else os.path.basename(im["file_name"])
            src = os.path.join(root, im["file_name"])
            if name in sources:
                raise BadInput(f"{split}: images {sources[name]} and {src} share the file name {name}")
            if not os.path.isfile(src):
                raise BadInput(f"{split} image {im.get('id')}: {src} is missing; run python -m pipeline.check")
            sources[name], written[im["file_name"]] = src, name
            links.append((src, os.path.join(t.images[split], name)))
        if log:
            log(f"{split}: {len(sources)} images, {len(view.annotations(split))} annotations -> "
                f"{t.annotations[split]}, {t.images[split]}/")
        file_name = written.__getitem__ if t.image_name else os.path.basename
        try:
            data = t.build(view, split, file_name)
            plan[t.annotations[split]] = data
            if split in t.aliases:
                plan[t.aliases[split]] = data
            plan.update(_side_files(t, split, data, lroot, view, warnings))
        except KeyError as exc:
            raise BadInput(f"{root} {split}: an entry lacks the field {exc}; run python -m pipeline.check") from None
        except (ValueError, TypeError) as exc:
            raise BadInput(f"{root} {split}: {exc}") from None
    return plan, links


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _make_parents(folder: str) -> list[str]:
    """Make ``folder`` and its missing parents; returns the folders made, outermost first."""
    made = []
    while not os.path.isdir(folder):
        made.insert(0, folder)
        folder = os.path.dirname(folder)
    for path in made:
        os.mkdir(path)
    return made


def _remove_empty(made: list[str]) -> None:
    """Remove the folders ``_make_parents`` made, innermost first, where they are still empty."""
    for path in reversed(made):
        try:
            os.rmdir(path)
        except OSError:
            return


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


def _move_entries_into(tmp: str, out: str) -> None:
    """Fill ``out`` (which cannot be renamed over) from the finished ``tmp`` inside it, replacing what it held."""
    old = [e for e in os.listdir(out) if os.path.join(out, e) != tmp]
    trash = tempfile.mkdtemp(prefix=".old-", dir=out) if old else None
    for e in old:
        os.rename(os.path.join(out, e), os.path.join(trash, e))
    for e in os.listdir(tmp):
        os.rename(os.path.join(tmp, e), os.path.join(out, e))
    os.rmdir(tmp)
    if trash:
        shutil.rmtree(trash, ignore_errors=True)
