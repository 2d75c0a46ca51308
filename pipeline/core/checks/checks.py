"""Consistency checks over an exported dataset folder (read through ``dataset.load_dataset``).

Every ``check_*`` function takes a ``DatasetView`` and returns a list of violation strings,
each naming the split, image and annotation it is about and what is wrong; an empty list
means the check passed (a check that judges one image or annotation is written for that one
and made a check of the view by ``_per_image``, ``_per_annotation`` or ``_per_decoded``).
``check_dataset`` runs them all and adds the counts and the occlusion-rate distribution in
the paper's bins. The same functions back ``python -m pipeline.check`` and the pytest suite
in ``tests/dataset``.
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..annotation.annotations import ANNOTATION_KEYS
from ..annotation.occlusion import OCCLUSION_BINS, dataset_bin, rate
from ..annotation.rle import decode_checked, mask_bbox
from ..base.fileio import U16_MODES, read_image_checked, sha256_file
from ..camera.geometry import DIST_LENGTHS
from ..folder.dataset import DatasetView, load_dataset, read_dataset_config
from ..folder.writer import RECORD_DIGEST, record_digest
from ..targets.occlusion_calibration import calibration_problems
from .depth_sensor_checks import check_depth_sensor
from .geometry_checks import check_geometry, check_reprojection

__all__ = ["DatasetView", "Report", "load_dataset", "decode_checked", "CHECKS", "WARNINGS",
           "IMAGE_CHECKS", "check_dataset", "check_image", "check_depth_sensor"]

MASK_FIELDS = ("segmentation", "visible_mask", "occluded_mask", "inmodal_seg")
RATE_TOL = 1e-6
_KNOWN_KEYS = frozenset(ANNOTATION_KEYS)


@dataclass
class Report:
    """What ``check_dataset`` found.

    Attributes:
        root: the dataset folder.
        counts: {split: (images, instances)}.
        occlusion: {split: {bin name: instances}} over ``occlusion.OCCLUSION_BINS``.
        rates: {split: [occlusion rate of every instance]}, fractions in [0, 1].
        violations: {check name: [violation strings]} for every check, empty when it passed.
        warnings: {name: [strings]} for the ``WARNINGS`` checks, which do not fail a dataset.
        notes: {check name: how much it covered, e.g. "20 of 583 images"} for checks that sample.
    """

    root: str
    counts: dict
    occlusion: dict
    rates: dict
    violations: dict
    warnings: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not any(self.violations.values())

    @property
    def all_violations(self) -> list[str]:
        return [f"[{name}] {v}" for name, vs in self.violations.items() for v in vs]


def _where(split: str, im: dict, ann: dict | None = None) -> str:
    s = f"{split} image {im.get('id')}"
    return s if ann is None else f"{s} annotation {ann.get('id')}"


def _masks(im: dict, ann: dict) -> dict | None:
    """{field: mask} for an annotation's masks, or None if any fails to decode (reported elsewhere)."""
    out = {}
    for name in MASK_FIELDS:
        if name not in ann:
            return None
        m, _ = decode_checked(ann[name], im.get("height"), im.get("width"))
        if m is None:
            return None
        out[name] = m
    return out


def _decoded_annotations(view: DatasetView):
    """Yield (split, image, annotation, ``_masks`` dict) for every annotation whose masks all decode."""
    for split, im, anns in view.each_image():
        for ann in anns:
            m = _masks(im, ann)
            if m is not None:
                yield split, im, ann, m


def _per_image(check):
    """``check(split, image, annotations)``, which yields the violations of one image, as a
    ``check(view) -> list[str]`` over every image of the view, in the view's order."""
    @functools.wraps(check)
    def over_images(view: DatasetView) -> list[str]:
        return [v for split, im, anns in view.each_image() for v in check(split, im, anns)]
    return over_images


def _per_annotation(check):
    """``check(split, image, annotation)``, which yields the violations of one annotation, as a
    ``check(view) -> list[str]`` over every annotation of the view, in the view's order."""
    @functools.wraps(check)
    def over_annotations(view: DatasetView) -> list[str]:
        return [v for split, im, anns in view.each_image() for ann in anns for v in check(split, im, ann)]
    return over_annotations


def _per_decoded(check):
    """``check(split, image, annotation, masks)`` (masks: ``_masks``' dict), which yields the
    violations of one annotation, as a ``check(view) -> list[str]`` over every annotation whose
    masks all decode (``check_masks_decode`` names the others)."""
    @functools.wraps(check)
    def over_annotations(view: DatasetView) -> list[str]:
        return [v for split, im, ann, m in _decoded_annotations(view) for v in check(split, im, ann, m)]
    return over_annotations


def check_files(view: DatasetView) -> list[str]:
    """config.toml, split files, every image and depth file and every referenced mesh exist."""
    out = list(view.load_problems)
    root = view.root
    if not os.path.isfile(os.path.join(root, "config.toml")):
        out.append(f"{root}: config.toml is missing")
    else:
        from ..config.config import ConfigError
        try:
            read_dataset_config(root, paths_must_exist=False)
        except ConfigError as exc:
            out.append(f"config.toml: does not read back as the dataset's preset ({exc})")
    for split in view.splits:
        # An unreadable split file is already in load_problems.
        if not os.path.isfile(os.path.join(root, "annotations", f"{split}.json")):
            out.append(f"{split}: split file annotations/{split}.json is missing")
        meshes = set()
        for im, anns in view.image_annotations(split):
            for key in ("file_name", "depth_file"):
                rel = im.get(key)
                if not rel:
                    out.append(f"{_where(split, im)}: no {key!r} entry")
                elif not os.path.isfile(os.path.join(root, rel)):
                    out.append(f"{_where(split, im)}: {key} {rel} is missing")
            meshes |= {a.get("mesh_file") for a in anns}
        for rel in sorted(m for m in meshes if m):
            if not os.path.isfile(os.path.join(root, rel)):
                out.append(f"{split}: mesh {rel} is missing")
    return out


def check_split_files(view: DatasetView) -> list[str]:
    """Each split file loads with pycocotools' COCO and holds exactly the split's records."""
    from pycocotools.coco import COCO

    out = []
    for split in view.splits:
        data = view.split_files.get(split)
        if not isinstance(data, dict):
            continue  # missing, unreadable or not an object: files and shapes name it
        path = os.path.join(view.root, "annotations", f"{split}.json")
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                COCO(path)
        except Exception as exc:  # any failure here is what a user's loader would hit
            out.append(f"{split}: annotations/{split}.json does not load with pycocotools COCO "
                       f"({type(exc).__name__}: {exc})")
            continue
        recs = view.records.get(split, [])
        rec_images = {r["image"]["id"]: r["image"] for r in recs if isinstance(r.get("image"), dict)}
        rec_anns = {a.get("id"): a for r in recs for a in (r.get("annotations") or []) if isinstance(a, dict)}
        file_images = {im.get("id"): im for im in view.images(split)}
        file_anns = {a.get("id"): a for a in view.annotations(split)}
        for kind, mine, theirs in (("image", file_images, rec_images), ("annotation", file_anns, rec_anns)):
            for i in sorted(set(theirs) - set(mine), key=str):
                out.append(f"{split}: {kind} {i} is in records/{split} but not in annotations/{split}.json")
            for i in sorted(set(mine) - set(theirs), key=str):
                out.append(f"{split}: {kind} {i} is in annotations/{split}.json but has no record")
            for i in sorted(set(mine) & set(theirs), key=str):
                if mine[i] != theirs[i]:
                    keys = sorted(k for k in set(mine[i]) | set(theirs[i]) if mine[i].get(k) != theirs[i].get(k))
                    out.append(f"{split}: {kind} {i} differs between annotations/{split}.json and its record "
                               f"(fields {', '.join(keys)})")
    return out


@_per_annotation
def check_masks_decode(split: str, im: dict, ann: dict) -> Iterator[str]:
    """Every mask field of every annotation is a valid RLE of its image's size."""
    for name in MASK_FIELDS:
        if name not in ann:
            yield f"{_where(split, im, ann)}: no {name!r}"
            continue
        _, why = decode_checked(ann[name], im.get("height"), im.get("width"))
        if why:
            yield f"{_where(split, im, ann)}: {name} {why}"


@_per_decoded
def check_visible_inside_amodal(split: str, im: dict, ann: dict, m: dict) -> Iterator[str]:
    """No visible pixel lies outside the amodal mask."""
    n = int((m["visible_mask"] & ~m["segmentation"]).sum())
    if n:
        yield f"{_where(split, im, ann)}: visible mask has {n} px outside the amodal mask"
    if not np.array_equal(m["inmodal_seg"], m["visible_mask"]):
        yield f"{_where(split, im, ann)}: inmodal_seg differs from visible_mask"


@_per_decoded
def check_occluded_is_difference(split: str, im: dict, ann: dict, m: dict) -> Iterator[str]:
    """occluded_mask == amodal and not visible, pixel for pixel."""
    n = int((m["occluded_mask"] != (m["segmentation"] & ~m["visible_mask"])).sum())
    if n:
        yield f"{_where(split, im, ann)}: occluded mask differs from amodal - visible in {n} px"


@_per_decoded
def check_area_bbox(split: str, im: dict, ann: dict, m: dict) -> Iterator[str]:
    """area/bbox match the amodal mask; visible_area/visible_bbox/inmodal_bbox the visible one."""
    amodal, visible = m["segmentation"], m["visible_mask"]
    want = {"area": int(amodal.sum()), "bbox": mask_bbox(amodal),
            "visible_area": int(visible.sum()), "visible_bbox": mask_bbox(visible),
            "inmodal_bbox": mask_bbox(visible), "occluded_area": int(m["occluded_mask"].sum())}
    for key, value in want.items():
        got = ann.get(key)
        same = (isinstance(got, list) and len(got) == 4 and np.allclose(got, value)
                if isinstance(value, list) else got == value)
        if not same:
            yield f"{_where(split, im, ann)}: {key} is {got}, the mask gives {value}"


@_per_annotation
def check_occlusion_rate(split: str, im: dict, ann: dict) -> Iterator[str]:
    """occlude_rate == occluded_rate == occluded_area / area, within 1e-6."""
    area, occ = ann.get("area"), ann.get("occluded_area")
    if not isinstance(area, int) or not isinstance(occ, int) or area <= 0:
        yield f"{_where(split, im, ann)}: cannot compute the occlusion rate (area {area!r}, occluded_area {occ!r})"
        return
    want = rate(occ, area)
    for key in ("occlude_rate", "occluded_rate"):
        got = ann.get(key)
        if not isinstance(got, (int, float)) or abs(got - want) > RATE_TOL:
            yield f"{_where(split, im, ann)}: {key} is {got}, occluded_area / area is {want:.6f}"


def check_unique_ids(view: DatasetView) -> list[str]:
    """Image and annotation ids are unique across all splits; annotations point at their split's images."""
    out, seen_images, seen_anns = [], {}, {}
    for split in view.splits:
        image_ids = set()
        for im in view.images(split):
            i = im.get("id")
            if i in seen_images:
                out.append(f"{split}: image id {i} is used twice (also in {seen_images[i]})")
            seen_images.setdefault(i, split)
            image_ids.add(i)
        for a in view.annotations(split):
            i = a.get("id")
            if i in seen_anns:
                out.append(f"{split}: annotation id {i} is used twice (also in {seen_anns[i]})")
            seen_anns.setdefault(i, split)
            if a.get("image_id") not in image_ids:
                out.append(f"{split}: annotation {i} refers to image {a.get('image_id')}, not in this split")
    return out


def check_disjoint_models(view: DatasetView) -> list[str]:
    """No object model (by ``asset`` name or ``mesh_file``) appears in more than one split."""
    out, owner = [], {}
    for split in view.splits:
        for a in view.annotations(split):
            for key in ("asset", "mesh_file"):
                name = a.get(key)
                if name is None:
                    continue
                first = owner.setdefault((key, name), (split, a.get("id")))
                if first[0] != split:
                    out.append(f"{split}: annotation {a.get('id')} uses {key} {name}, "
                               f"also used in {first[0]} (annotation {first[1]})")
                    owner[(key, name)] = (split, a.get("id"))
    return out


def check_disjoint_geometry(view: DatasetView) -> list[str]:
    """No shape is in two splits under different model names: the exported meshes of each
    split's annotations are compared by ``user_meshes.geometry_signature`` (moved, rotated,
    scaled or re-saved copies of one shape match)."""
    import trimesh

    from ..scene.user_meshes import geometry_signature, same_geometry

    out, signatures = [], {}
    for split in view.splits:
        files = sorted({a.get("mesh_file") for a in view.annotations(split) if isinstance(a.get("mesh_file"), str)})
        for rel in files:
            path = os.path.join(view.root, rel)
            if not os.path.isfile(path):
                continue  # check_files names it
            try:
                mesh = trimesh.load(path, process=False, force="mesh")
                signatures.setdefault(split, []).append((rel, geometry_signature(mesh.vertices, mesh.faces)))
            except Exception as exc:  # a damaged mesh file: name it, keep checking
                out.append(f"{split}: mesh {rel} cannot be read ({type(exc).__name__}: {exc})")
    splits = list(signatures)
    for i, a in enumerate(splits):
        for b in splits[i + 1:]:
            for rel_a, sig_a in signatures[a]:
                for rel_b, sig_b in signatures[b]:
                    if rel_a != rel_b and same_geometry(sig_a, sig_b):
                        out.append(f"{a} mesh {rel_a} and {b} mesh {rel_b} have the same geometry")
    return out


@_per_image
def check_order(split: str, im: dict, anns: list) -> Iterator[str]:
    """Each image's ``order`` values are a permutation of 1..N (1 = nearest)."""
    orders = [a.get("order") for a in anns]
    ints = all(isinstance(o, int) and not isinstance(o, bool) for o in orders)
    if not ints or sorted(orders) != list(range(1, len(anns) + 1)):
        yield (f"{_where(split, im)}: order values {sorted(orders, key=str)} are not a "
               f"permutation of 1..{len(anns)}")


@_per_image
def check_occluded_by(split: str, im: dict, anns: list) -> Iterator[str]:
    """occluded_by names other annotations of the same image, and occludes is its inverse."""
    ids = {a.get("id") for a in anns}
    inverse = {i: set() for i in ids}
    for a in anns:
        for j in a.get("occluded_by", []):
            if j == a.get("id"):
                yield f"{_where(split, im, a)}: occluded_by names itself"
            elif j not in ids:
                yield f"{_where(split, im, a)}: occluded_by names annotation {j}, which is not in this image"
            else:
                inverse[j].add(a.get("id"))
    for a in anns:
        if "occludes" in a and set(a["occludes"]) != inverse[a.get("id")]:
            yield (f"{_where(split, im, a)}: occludes is {sorted(a['occludes'], key=str)}, "
                   f"occluded_by entries give {sorted(inverse[a.get('id')], key=str)}")


@_per_image
def check_order_vs_occlusion(split: str, im: dict, anns: list) -> Iterator[str]:
    """An occluder is nearer (smaller ``order``) than what it hides.

    A warning, not a violation: ``order`` ranks object centres by depth, and a long object
    can hide part of one whose centre is nearer the camera.
    """
    order = {a.get("id"): a.get("order") for a in anns}
    for a in anns:
        for j in a.get("occluded_by", []):
            if isinstance(order.get(j), int) and isinstance(a.get("order"), int) and order[j] > a["order"]:
                yield (f"{_where(split, im, a)}: order {a['order']} but occluded by annotation {j} "
                       f"of order {order[j]} (farther)")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _matrix(v, rows: int, cols: int) -> bool:
    if cols == 1:
        return isinstance(v, list) and len(v) == rows and all(_is_num(x) for x in v)
    return isinstance(v, list) and len(v) == rows and all(_matrix(r, cols, 1) for r in v)


def _split_file(split: str) -> str:
    return f"annotations/{split}.json"


def check_shapes(view: DatasetView) -> list[str]:
    """Each split file and record has the COCO shape: objects and lists where the format puts them.

    A split file must be an object with ``images``, ``annotations`` and ``categories`` lists
    of objects; a record an object with an ``image`` object and an ``annotations`` list of
    objects. Anything else (``null``, a dict for a list) is named with its file.
    """
    out = []
    for split in view.splits:
        path = os.path.join(view.root, _split_file(split))
        data = view.split_files.get(split)
        if data is not None or os.path.isfile(path):
            if not isinstance(data, dict):
                if data is None and any(path in p for p in view.load_problems):
                    continue
                out.append(f"{_split_file(split)}: is a JSON {type(data).__name__ if data is not None else 'null'}, "
                           f"not a COCO object with images, annotations and categories")
                continue
            from ..annotation.annotations import categories_of

            # What the writer lists: the categories the split's annotations name ([objects] categories).
            anns = data.get("annotations")
            want = categories_of([a for a in anns if isinstance(a, dict)]) if isinstance(anns, list) else None
            if want is not None and isinstance(data.get("categories"), list) and data["categories"] != want:
                out.append(f"{_split_file(split)}: categories is {data['categories']!r}, expected {want!r}")
            for key in ("images", "annotations", "categories"):
                items = data.get(key)
                if not isinstance(items, list):
                    out.append(f"{_split_file(split)}: {key} is {type(items).__name__ if items is not None else 'missing'}, "
                               f"not a list")
                elif not all(isinstance(x, dict) for x in items):
                    bad = next(i for i, x in enumerate(items) if not isinstance(x, dict))
                    out.append(f"{_split_file(split)}: {key}[{bad}] is a {type(items[bad]).__name__}, not an object")
        for rec in view.records.get(split, []):
            im = rec.get("image")
            name = f"records/{split}/{im.get('id')!s:0>6}.json" if isinstance(im, dict) else f"a record of {split}"
            if not isinstance(im, dict):
                out.append(f"{name}: image is {type(im).__name__}, not an object")
            anns = rec.get("annotations")
            if not isinstance(anns, list) or not all(isinstance(a, dict) for a in anns):
                out.append(f"{name}: annotations is not a list of objects")
    return out


def _check_image_numbers(split: str, im: dict) -> list[str]:
    out, where = [], f"{_split_file(split)} image {im.get('id')!r}"
    for key in ("id", "width", "height"):
        if not _is_int(im.get(key)) or im[key] < 1:
            out.append(f"{where}: {key} is {im.get(key)!r}, not a positive integer")
    if "K" in im and not (_matrix(im["K"], 3, 3) and im["K"][0][0] > 0 and im["K"][1][1] > 0):
        out.append(f"{where}: K is not a 3x3 matrix of finite numbers with positive focal lengths")
    if "cam_R_world_from_cam" in im and not _matrix(im["cam_R_world_from_cam"], 3, 3):
        out.append(f"{where}: cam_R_world_from_cam is not a 3x3 matrix of finite numbers")
    if "cam_position" in im and not _matrix(im["cam_position"], 3, 1):
        out.append(f"{where}: cam_position is not 3 finite numbers")
    if "dist_coeffs" in im and not (isinstance(im["dist_coeffs"], list) and len(im["dist_coeffs"]) in (0, *DIST_LENGTHS)
                                    and all(_is_num(c) for c in im["dist_coeffs"])):
        out.append(f"{where}: dist_coeffs is {im['dist_coeffs']!r}, not OpenCV's 4, 5, 8 or 12 finite coefficients")
    if "label_supersampling" in im and not (_is_int(im["label_supersampling"]) and 1 <= im["label_supersampling"] <= 4):
        out.append(f"{where}: label_supersampling is {im['label_supersampling']!r}, not an integer 1-4")
    if "distortion_applied" in im and not isinstance(im["distortion_applied"], bool):
        out.append(f"{where}: distortion_applied is {im['distortion_applied']!r}, not true or false")
    if "depth_scale_mm" in im and not (_is_num(im["depth_scale_mm"]) and im["depth_scale_mm"] > 0):
        out.append(f"{where}: depth_scale_mm is {im['depth_scale_mm']!r}, not a positive finite number")
    for key in ("seed", "settle_frames", "removed_outside_bin"):
        if key in im and not (_is_int(im[key]) and im[key] >= 0):
            out.append(f"{where}: {key} is {im[key]!r}, not a non-negative integer")
    if "settled" in im and not isinstance(im["settled"], bool):
        out.append(f"{where}: settled is {im['settled']!r}, not true or false")
    return out


def _check_annotation_numbers(split: str, im: dict, ann: dict, category_ids: set) -> list[str]:
    out, where = [], f"{_split_file(split)} image {im.get('id')!r} annotation {ann.get('id')!r}"
    w, h = im.get("width"), im.get("height")
    pixels = w * h if _is_int(w) and _is_int(h) else None
    for key in ("id", "image_id"):
        if not _is_int(ann.get(key)):
            out.append(f"{where}: {key} is {ann.get(key)!r}, not an integer")
    if category_ids and ann.get("category_id") not in category_ids:
        out.append(f"{where}: category_id {ann.get('category_id')!r} is not in the split's categories")
    if "iscrowd" in ann and not (_is_int(ann["iscrowd"]) and ann["iscrowd"] == 0):
        out.append(f"{where}: iscrowd is {ann['iscrowd']!r}, not 0 (every annotation is one object, "
                   f"not a crowd; pycocotools scores a crowd differently)")
    for key in ("area", "visible_area", "occluded_area", "occluded_by_bin_px"):
        if key in ann:
            v = ann[key]
            if not _is_int(v) or v < 0 or (pixels is not None and key != "occluded_by_bin_px" and v > pixels):
                out.append(f"{where}: {key} is {v!r}, not an integer in 0..{pixels if pixels is not None else 'W*H'}")
    for key in ("bbox", "visible_bbox", "inmodal_bbox"):
        if key in ann:
            b = ann[key]
            ok = isinstance(b, list) and len(b) == 4 and all(_is_num(x) for x in b)
            if ok and pixels is not None:
                ok = b[0] >= 0 and b[1] >= 0 and b[2] >= 0 and b[3] >= 0 and b[0] + b[2] <= w and b[1] + b[3] <= h
            if not ok:
                out.append(f"{where}: {key} is {b!r}, not [x, y, w, h] of finite numbers inside the {w}x{h} image")
    for key in ("occlude_rate", "occluded_rate"):
        if key in ann and not (_is_num(ann[key]) and 0.0 <= ann[key] <= 1.0):
            out.append(f"{where}: {key} is {ann[key]!r}, not a finite fraction in [0, 1]")
    if "order" in ann and not (_is_int(ann["order"]) and ann["order"] >= 1):
        out.append(f"{where}: order is {ann['order']!r}, not a positive integer")
    for key in ("occluded_by", "occludes"):
        if key in ann and not (isinstance(ann[key], list) and all(_is_int(x) for x in ann[key])):
            out.append(f"{where}: {key} is {ann[key]!r}, not a list of annotation ids")
    if "truncated" in ann and not isinstance(ann["truncated"], bool):
        out.append(f"{where}: truncated is {ann['truncated']!r}, not true or false")
    if "pose" in ann:
        pose = ann["pose"]
        if not (isinstance(pose, dict) and _matrix(pose.get("R_cam"), 3, 3) and _matrix(pose.get("t_cam"), 3, 1)):
            out.append(f"{where}: pose is not {{R_cam: 3x3, t_cam: 3}} of finite numbers")
    for key in ("asset", "family", "mesh_file", "material"):
        if key in ann and not isinstance(ann[key], str):
            out.append(f"{where}: {key} is {ann[key]!r}, not a string")
    return out


def _non_finite(value, path=""):
    """Yield the paths of numbers that are not finite (1e400 parses as infinity) anywhere in ``value``."""
    if isinstance(value, float) and not math.isfinite(value):
        yield path or "value"
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _non_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _non_finite(v, f"{path}[{i}]")


def check_numbers(view: DatasetView) -> list[str]:
    """Every number of every image entry and annotation is finite and in its range.

    Ids and sizes are positive integers, areas integers within the image, boxes inside it,
    occlusion rates fractions in [0, 1], camera matrices and poses finite, ``order`` >= 1.
    """
    out = []
    for split in view.splits:
        data = view.split_files.get(split)
        category_ids = ({c.get("id") for c in data["categories"] if isinstance(c, dict)}
                        if isinstance(data, dict) and isinstance(data.get("categories"), list) else set())
        for im, anns in view.image_annotations(split):
            out += _check_image_numbers(split, im)
            out += [f"{_split_file(split)} image {im.get('id')!r}: {p} is not a finite number"
                    for p in _non_finite(im)]
            for ann in anns:
                out += _check_annotation_numbers(split, im, ann, category_ids)
                out += [f"{_split_file(split)} image {im.get('id')!r} annotation {ann.get('id')!r}: {p} is not "
                        f"a finite number" for p in _non_finite(ann)]
    return out


def check_images_decode(view: DatasetView) -> list[str]:
    """Every RGB image and depth file decodes whole, at its entry's size (RGB 8-bit; depth 16-bit)."""
    out = []
    for split in view.splits:
        for im in view.images(split):
            for key, modes, what in (("file_name", ("RGB",), "an 8-bit RGB image"),
                                     ("depth_file", U16_MODES, "a 16-bit depth image")):
                rel = im.get(key)
                if not isinstance(rel, str) or not rel:
                    continue  # check_files names it
                path = os.path.join(view.root, rel)
                if not os.path.isfile(path):
                    continue  # check_files names it
                out += read_image_checked(path, rel, modes, what, (im.get("width"), im.get("height")))[0]
    return out


def check_file_hashes(view: DatasetView) -> list[str]:
    """Every file an image entry lists under ``sha256`` has those bytes (a damaged PNG or mesh fails)."""
    out, seen = [], {}
    for split in view.splits:
        for im in view.images(split):
            digests = im.get("sha256")
            if digests is None:
                continue  # made before files were hashed: the decode checks still apply
            if not isinstance(digests, dict) or not all(isinstance(v, str) for v in digests.values()):
                out.append(f"{_split_file(split)} image {im.get('id')!r}: sha256 is not {{file: hex digest}}")
                continue
            for rel in (im.get("file_name"), im.get("depth_file")):
                if isinstance(rel, str) and rel not in digests:
                    out.append(f"{_split_file(split)} image {im.get('id')!r}: sha256 has no entry for {rel}")
            for rel, want in sorted(digests.items()):
                path = os.path.join(view.root, rel)
                if not os.path.isfile(path):
                    continue  # check_files names missing files
                if path not in seen:
                    seen[path] = sha256_file(path)
                if seen[path] != want:
                    out.append(f"{rel}: its bytes differ from those written (sha256 {seen[path][:12]}..., "
                               f"{_split_file(split)} image {im.get('id')!r} lists {want[:12]}...)")
    return out


def check_record_hashes(view: DatasetView) -> list[str]:
    """Every record holds what the run wrote: the SHA-256 of its content is the one it was sealed with.

    Any edit of a record (a moved pose, swapped masks, a scaled ``K``) fails it, even one made
    consistently in the split file; records written before records were sealed have no digest.
    """
    out = []
    for split in view.splits:
        for rec in view.records.get(split, []):
            if RECORD_DIGEST not in rec:
                continue
            im = rec.get("image")
            name = f"records/{split}/{im.get('id')!s:0>6}.json" if isinstance(im, dict) else f"a record of {split}"
            want = rec[RECORD_DIGEST]
            try:
                got = record_digest(rec)
            except ValueError as exc:  # NaN or infinity: not what the run wrote, and the numbers check names it
                got = f"unhashable ({exc})"
            if want != got:
                out.append(f"{name}: edited since the run wrote it (its content no longer has the "
                           f"{RECORD_DIGEST} it was written with); rerun the render command to render it again")
    return out


def check_occlusion_calibration(view: DatasetView) -> list[str]:
    """A targeted dataset's ``occlusion.json`` (its calibration, written by the run) is there, unedited, and
    agrees with ``config.toml``'s ``[occlusion]`` (``occlusion_calibration.calibration_problems``): the
    target the checker judges the dataset by is the one the run rendered it for."""
    from ..config.config import ConfigError
    try:
        cfg, _ = read_dataset_config(view.root, paths_must_exist=False)
    except ConfigError:
        return []  # check_files names it
    return calibration_problems(view.root, cfg)


@_per_annotation
def check_annotation_keys(split: str, im: dict, ann: dict) -> Iterator[str]:
    """Every annotation holds only the keys the writer writes (``annotations.ANNOTATION_KEYS``)."""
    unknown = sorted(k for k in ann if k not in _KNOWN_KEYS)
    if unknown:
        yield (f"{_split_file(split)} image {im.get('id')!r} annotation {ann.get('id')!r}: unknown "
               f"key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} (not one "
               f"Amodal Studio writes)")


CHECKS = {
    "shapes": check_shapes,
    "file_hashes": check_file_hashes,
    "record_hashes": check_record_hashes,
    "occlusion_calibration": check_occlusion_calibration,
    "numbers": check_numbers,
    "images_decode": check_images_decode,
    "files": check_files,
    "split_files": check_split_files,
    "masks_decode": check_masks_decode,
    "visible_inside_amodal": check_visible_inside_amodal,
    "occluded_is_difference": check_occluded_is_difference,
    "area_bbox": check_area_bbox,
    "occlusion_rate": check_occlusion_rate,
    "unique_ids": check_unique_ids,
    "disjoint_models": check_disjoint_models,
    "disjoint_geometry": check_disjoint_geometry,
    "order": check_order,
    "occluded_by": check_occluded_by,
    "annotation_keys": check_annotation_keys,
    "geometry": check_geometry,
    "reprojection": check_reprojection,
    "depth_sensor": check_depth_sensor,
}

# The checks that judge one image on its own, from its record and the meshes it names (no
# split file, no other image): a render's resume runs them on every finished image
# (``check_image``), the reprojection included; it compares the record's digest itself.
IMAGE_CHECKS = ("numbers", "masks_decode", "visible_inside_amodal", "occluded_is_difference", "area_bbox",
                "occlusion_rate", "unique_ids", "order", "occluded_by", "annotation_keys", "geometry", "reprojection",
                "depth_sensor")


WARNINGS = {"order_vs_occlusion": check_order_vs_occlusion}


def _run(check, view: DatasetView) -> list[str]:
    """A check's violations; a check that trips over malformed data is a violation too, never a crash."""
    try:
        return check(view)
    except Exception as exc:  # data the shapes and numbers checks name; this check cannot judge it
        return [f"cannot run on this data ({type(exc).__name__}: {exc}); the shapes and numbers checks "
                f"name what is malformed"]


def check_image(root: str, split: str, record: dict) -> list[str]:
    """The ``IMAGE_CHECKS`` violations of one image record of dataset folder ``root``, "[check] ..." each."""
    view = DatasetView(root=root, splits=(split,), split_files={split: None}, records={split: [record]})
    return [f"[{name}] {v}" for name in IMAGE_CHECKS for v in _run(CHECKS[name], view)]


def check_dataset(root: str, reproject_images: int | None = None) -> Report:
    """Run every check in ``CHECKS`` on a dataset folder and gather counts and occlusion bins.

    Args:
        reproject_images: images the reprojection check draws (spread over the dataset); None
            draws every image, 0 none.

    Raises:
        FileNotFoundError: when ``root`` is not a folder.
    """
    view = load_dataset(root)
    counts, occlusion, rates = {}, {}, {}
    for split in view.splits:
        anns = view.annotations(split)
        counts[split] = (len(view.images(split)), len(anns))
        rates[split] = [float(a["occlude_rate"]) for a in anns if _is_num(a.get("occlude_rate"))]
        occlusion[split] = {name: 0 for name, _, _ in OCCLUSION_BINS}
        for r in rates[split]:
            occlusion[split][dataset_bin(r)] += 1
    runs = dict(CHECKS, reprojection=lambda v: check_reprojection(v, reproject_images))
    violations = {name: _run(fn, view) for name, fn in runs.items()}
    warnings = {name: _run(fn, view) for name, fn in WARNINGS.items()}
    total = sum(n for n, _ in counts.values())
    drawn = total if reproject_images is None else min(max(reproject_images, 0), total)
    notes = {"reprojection": f"{drawn} of {total} images, every instance" if reproject_images != 0
             else "not run (--reproject-images 0)"}
    return Report(root=root, counts=counts, occlusion=occlusion, rates=rates, violations=violations,
                  warnings=warnings, notes=notes)
