"""An occlusion distribution to aim at, read from existing amodal annotations: ``distribution_from_file``.

A user who trains for a real cell, or who reports on KINS or COCOA, wants the synthetic set
occluded like that data (``--occlusion-like FILE``). This reads the share of instances per
occlusion bin from the files amodal data comes in, without their images: the rate comes from
the file's own rate field where the format has one (this project's export, UOAIS, COCOA-cls,
original COCOA regions, BOP's ``visib_fract``), else from the masks (KINS polygons), always as
|amodal and not visible| / |amodal| (``occlusion.rate``).

======================== ===================================================== =====================
format                   what is read                                          rate from
======================== ===================================================== =====================
``amodal_studio``        a dataset folder or ``annotations/<split>.json``       ``occlude_rate``
``uoais``                ``segmentation`` + ``visible_mask`` + ``occluded_rate`` ``occluded_rate``
``cocoa_cls``            ``COCO_amodal_*_with_classes.json``                   ``occlude_rate``
``cocoa_regions``        original ``COCO_amodal_*2014.json`` (``regions[]``)   ``occlude_rate``
``kins``                 ``update_*_2020.json`` / ``instances_*.json``          ``a_segm`` and ``i_segm``
                         (``a_segm`` / ``i_segm`` polygons)
``kins_coco``            AISFormer-style ``segmentation`` + ``inmodal_seg``     the two masks
``bop``                  a BOP folder's ``scene_gt_info.json`` files            1 - ``visib_fract``
======================== ===================================================== =====================

A folder made by ``pipeline.convert`` holds its annotations once per format it was written
for (C2F-Seg's KINS folder has ``update_*_2020.json`` and the same instances again in
``instances_*.json``; COCOA-cls's files carry a second name): a folder is read as the first
format of ``_FOLDER_ORDER`` it holds, all of that format's distinct files, so no instance counts
twice. A YOLO folder has no occlusion to read.
"""

from __future__ import annotations

import glob
import math
import os
from dataclasses import dataclass

import numpy as np
from pycocotools import mask as mask_utils

from ..annotation.rle import checked_rle
from ..base.fileio import read_json, sha256_file
from ..config.strict_toml import ConfigError

__all__ = ["OcclusionSource", "distribution_from_file", "rates_from_file", "shares_from_rates", "FORMATS"]

FORMATS = ("amodal_studio", "uoais", "cocoa_cls", "cocoa_regions", "kins", "kins_coco", "bop")
# Which format a folder is read as when it holds several (a converted folder's duplicates).
_FOLDER_ORDER = ("amodal_studio", "uoais", "cocoa_cls", "kins", "cocoa_regions", "kins_coco")


@dataclass(frozen=True)
class OcclusionSource:
    """The occlusion distribution of an annotation file or folder.

    Attributes:
        path: what was read (as given).
        format: one of ``FORMATS``.
        files: the annotation files read, relative to ``path`` when it is a folder.
        instances: instances counted (those with a non-empty amodal mask).
        skipped: instances left out: empty amodal mask (rate undefined) or ``iscrowd``.
        shares: percent of ``instances`` in low / medium / high, summing to 100.
        edges: the two bin edges (fractions) the shares were counted with.
    """

    path: str
    format: str
    files: tuple
    instances: int
    skipped: int
    shares: tuple
    edges: tuple

    def describe(self) -> str:
        """One line: ``43.50 / 33.69 / 22.81 % low / medium / high over 5364 instances (kins, FILE)``."""
        s = " / ".join(f"{v:.2f}" for v in self.shares)
        return f"{s} % low / medium / high over {self.instances} instances ({self.format}, {self.path})"


def shares_from_rates(rates, edges=(0.2, 0.5)) -> tuple:
    """Percent of ``rates`` (fractions) in [0, e0), [e0, e1) and [e1, 1] as a 3-tuple of floats."""
    r = np.asarray(rates, dtype=float)
    if r.size == 0:
        raise ValueError("no rates to count")
    lo, hi = edges
    low = int((r < lo).sum())
    medium = int(((r >= lo) & (r < hi)).sum())
    return tuple(100.0 * n / r.size for n in (low, medium, r.size - low - medium))


def distribution_from_file(path: str, edges=(0.2, 0.5), what: str = "--occlusion-like") -> OcclusionSource:
    """The occlusion distribution of an amodal annotation file or folder (see the module's table).

    Args:
        path: a JSON annotation file, this project's dataset folder, a folder made by
            ``pipeline.convert`` or a BOP folder.
        edges: the bin edges low | medium | high, fractions, increasing, inside (0, 1).
        what: the flag or key the path came from, named in every error.

    Raises:
        ConfigError: naming ``what`` and the file: missing, unreadable, of no known format, a
            rate that is not a number in [0, 1], or no instance to count.
    """
    lo, hi = (float(e) for e in edges)
    if not 0.0 < lo < hi < 1.0:
        raise ConfigError(f"{what}: bin edges must satisfy 0 < low < high < 1, got {list(edges)}")
    fmt, files, rates, skipped = rates_from_file(path, what)
    if rates.size == 0:
        raise ConfigError(f"{what} {path}: no instance with a non-empty amodal mask to count "
                          f"({skipped} left out)")
    return OcclusionSource(path=path, format=fmt, files=tuple(files), instances=int(rates.size), skipped=skipped,
                           shares=shares_from_rates(rates, (lo, hi)), edges=(lo, hi))


def rates_from_file(path: str, what: str = "--occlusion-like") -> tuple:
    """(format, files read, (N,) float rates, instances skipped) of a file or folder."""
    if os.path.isdir(path):
        return _rates_from_folder(path, what)
    if not os.path.exists(path):
        raise ConfigError(f"{what} {path}: no such file or folder")
    data = _load(path, what)
    fmt = _detect(data, path, what)
    rates, skipped = _READERS[fmt](data, path, what)
    return fmt, [os.path.basename(path)], rates, skipped


def _load(path: str, what: str):
    try:
        data = read_json(path)
    except ValueError as exc:
        raise ConfigError(f"{what} {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("annotations"), list):
        raise ConfigError(f"{what} {path}: not an amodal annotation file (expected a JSON object with an "
                          f"'annotations' list)")
    return data


def _detect(data: dict, path: str, what: str) -> str:
    anns = [a for a in data["annotations"] if isinstance(a, dict)]
    if not anns:
        raise ConfigError(f"{what} {path}: no annotations to read an occlusion distribution from")
    keys = set(anns[0])
    if "regions" in keys:
        return "cocoa_regions"
    if {"a_segm", "i_segm"} <= keys:
        return "kins"
    if "occlude_rate" in keys and "inmodal_seg" in keys:
        return "amodal_studio"
    if "occluded_rate" in keys:
        return "uoais"
    if "occlude_rate" in keys:
        return "cocoa_cls"
    if "segmentation" in keys and "inmodal_seg" in keys:
        return "kins_coco"
    raise ConfigError(f"{what} {path}: no occlusion to read (the first annotation has keys {sorted(keys)}); "
                      f"expected one of {', '.join(FORMATS)} (docs/objects.md)")


def _checked_rate(value, path: str, what: str, where) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 <= value <= 1.0:
        raise ConfigError(f"{what} {path}: {where} has an occlusion rate {value!r}; expected a number in [0, 1]")
    return float(value)


def _rate_field(field: str):
    def read(data: dict, path: str, what: str):
        rates, skipped = [], 0
        for n, ann in enumerate(data["annotations"]):
            where = f"annotation {ann.get('id', n) if isinstance(ann, dict) else n}"
            if not isinstance(ann, dict) or field not in ann:
                raise ConfigError(f"{what} {path}: {where} has no {field!r}")
            if ann.get("iscrowd") or ann.get("area", 1) == 0:
                skipped += 1
                continue
            rates.append(_checked_rate(ann[field], path, what, where))
        return np.asarray(rates, float), skipped
    return read


def _regions(data: dict, path: str, what: str):
    rates, skipped = [], 0
    for n, ann in enumerate(data["annotations"]):
        regions = ann.get("regions") if isinstance(ann, dict) else None
        if not isinstance(regions, list):
            raise ConfigError(f"{what} {path}: annotation {n} has no 'regions' list")
        for k, reg in enumerate(regions):
            where = f"annotation {ann.get('id', n)} region {k}"
            if not isinstance(reg, dict) or "occlude_rate" not in reg:
                raise ConfigError(f"{what} {path}: {where} has no 'occlude_rate'")
            if reg.get("area", 1) == 0:
                skipped += 1
                continue
            rates.append(_checked_rate(reg["occlude_rate"], path, what, where))
    return np.asarray(rates, float), skipped


def _image_sizes(data: dict, path: str, what: str) -> dict:
    sizes = {}
    for im in data.get("images") or []:
        try:
            sizes[int(im["id"])] = (int(im["height"]), int(im["width"]))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{what} {path}: an image entry lacks a numeric id, height or width ({im!r:.80})") from None
    return sizes


def _rle(segm, h: int, w: int):
    """pycocotools RLE of polygons or an RLE; None for an empty polygon list.

    An RLE goes through ``rle.checked_rle`` first: pycocotools reads counts without bounds
    checks (a garbage string hung it) and takes a mask of another size without a word."""
    if isinstance(segm, dict):
        rle, problem = checked_rle(segm, h, w)
        if rle is None:
            raise ValueError(f"an RLE that {problem}")
        return rle
    if isinstance(segm, list):
        polys = [p for p in segm if isinstance(p, list) and len(p) >= 6]
        if not polys:
            return None
        return mask_utils.merge(mask_utils.frPyObjects(polys, h, w))
    raise ValueError(f"a segmentation of type {type(segm).__name__}")


def _two_masks(amodal_key: str, visible_key: str):
    def read(data: dict, path: str, what: str):
        sizes = _image_sizes(data, path, what)
        rates, skipped = [], 0
        for n, ann in enumerate(data["annotations"]):
            where = f"annotation {ann.get('id', n) if isinstance(ann, dict) else n}"
            if not isinstance(ann, dict) or amodal_key not in ann:
                raise ConfigError(f"{what} {path}: {where} has no {amodal_key!r}")
            if ann.get("iscrowd"):
                skipped += 1
                continue
            if visible_key not in ann:  # not a fully visible instance: a file that lost a field
                raise ConfigError(f"{what} {path}: {where} has no {visible_key!r}")
            size = sizes.get(ann.get("image_id"))
            if size is None:
                raise ConfigError(f"{what} {path}: {where} refers to image_id {ann.get('image_id')!r}, which has "
                                  f"no image entry with a size")
            try:
                amodal = _rle(ann[amodal_key], *size)
                visible = _rle(ann[visible_key], *size)
            except (ValueError, TypeError, KeyError, AttributeError) as exc:
                raise ConfigError(f"{what} {path}: {where}: {amodal_key} or {visible_key} is not a mask "
                                  f"({exc})") from None
            area = int(mask_utils.area(amodal)) if amodal is not None else 0
            if area == 0:
                skipped += 1
                continue
            seen = int(mask_utils.area(mask_utils.merge([amodal, visible], intersect=True))) if visible else 0
            rates.append((area - seen) / area)
        return np.asarray(rates, float), skipped
    return read


_READERS = {"amodal_studio": _rate_field("occlude_rate"), "uoais": _rate_field("occluded_rate"),
            "cocoa_cls": _rate_field("occlude_rate"), "cocoa_regions": _regions,
            "kins": _two_masks("a_segm", "i_segm"), "kins_coco": _two_masks("segmentation", "inmodal_seg")}


def _bop(folder: str, what: str, infos: list):
    rates, skipped = [], 0
    for info in infos:
        data = read_json(info) if os.path.isfile(info) else None
        if not isinstance(data, dict):
            raise ConfigError(f"{what} {info}: not a BOP scene_gt_info.json (a JSON object per image)")
        for im, gts in sorted(data.items()):
            if not isinstance(gts, list):
                raise ConfigError(f"{what} {info}: image {im} has {type(gts).__name__} {gts!r:.40}, not a list of "
                                  f"gt entries")
            for k, gt in enumerate(gts):
                where = f"image {im} gt {k}"
                if not isinstance(gt, dict) or "visib_fract" not in gt:
                    raise ConfigError(f"{what} {info}: {where} has no 'visib_fract'")
                if gt.get("px_count_all", 1) == 0:
                    skipped += 1
                    continue
                rates.append(1.0 - _checked_rate(gt["visib_fract"], info, what, where))
    return np.asarray(rates, float), skipped


def _rates_from_folder(folder: str, what: str):
    infos = sorted(glob.glob(os.path.join(folder, "*", "[0-9]" * 6, "scene_gt_info.json")))
    if infos:
        try:
            rates, skipped = _bop(folder, what, infos)
        except ConfigError:
            raise  # names the flag and the file already
        except ValueError as exc:  # read_json's message names the file
            raise ConfigError(f"{what} {exc}") from None
        return "bop", [os.path.relpath(p, folder) for p in infos], rates, skipped
    if os.path.exists(os.path.join(folder, "data.yaml")) and os.path.isdir(os.path.join(folder, "labels")):
        raise ConfigError(f"{what} {folder}: a YOLO folder holds one mask per instance and no occlusion; "
                          f"point at the dataset it was converted from")
    found, seen = {}, set()
    for p in sorted(glob.glob(os.path.join(folder, "*.json")) + glob.glob(os.path.join(folder, "annotations", "*.json"))):
        digest = sha256_file(p)
        if digest in seen:
            continue  # the same file under a second name (COCOA-cls's alias names)
        seen.add(digest)
        try:
            data = read_json(p)
        except ValueError as exc:  # a cut split file left out would change the distribution unseen
            raise ConfigError(f"{what} {exc}; every .json file of the folder must read") from None
        if not isinstance(data, dict) or not isinstance(data.get("annotations"), list) or not data["annotations"]:
            continue
        try:
            fmt = _detect(data, p, what)
        except ConfigError:
            continue  # e.g. a scene_gt_coco.json without occlusion: not what this folder is read as
        found.setdefault(fmt, []).append((p, data))
    for fmt in _FOLDER_ORDER:
        if fmt in found:
            parts = [_READERS[fmt](data, p, what) for p, data in found[fmt]]
            rates = np.concatenate([r for r, _ in parts]) if parts else np.zeros(0)
            return fmt, [os.path.relpath(p, folder) for p, _ in found[fmt]], rates, sum(s for _, s in parts)
    raise ConfigError(f"{what} {folder}: no amodal annotation file in the folder or its annotations/ "
                      f"(looked for {', '.join(FORMATS)}; docs/objects.md)")
