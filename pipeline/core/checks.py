"""Consistency checks over an exported dataset folder (layout in ``writer.py``).

Every ``check_*`` function takes a ``DatasetView`` and returns a list of violation strings,
each naming the split, image and annotation it is about and what is wrong; an empty list
means the check passed. ``check_dataset`` runs them all and adds the counts and the
occlusion-rate distribution in the paper's bins. The same functions back
``python -m pipeline.check`` and the pytest suite in ``tests/dataset``.
"""

from __future__ import annotations

import contextlib
import glob
import io
import json
import os
from dataclasses import dataclass, field

import numpy as np
from pycocotools import mask as mask_utils

from .rle import mask_bbox
from .writer import SPLITS

__all__ = ["DatasetView", "Report", "load_dataset", "decode_checked", "CHECKS", "WARNINGS", "OCCLUSION_BINS",
           "occlusion_bin", "check_dataset"]

MASK_FIELDS = ("segmentation", "visible_mask", "occluded_mask", "inmodal_seg")
# The paper's Table 1 bins; each is [lo, hi) except the last, which includes 1.0.
OCCLUSION_BINS = (("low", 0.0, 0.2), ("medium", 0.2, 0.5), ("high", 0.5, 1.0))
RATE_TOL = 1e-6


@dataclass
class DatasetView:
    """A dataset folder loaded once for all checks.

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

    def images(self, split: str) -> list[dict]:
        """The split's image entries: from its split file, or from its records if that is unusable."""
        data = self.split_files.get(split)
        if isinstance(data, dict) and isinstance(data.get("images"), list):
            return data["images"]
        return [r["image"] for r in self.records.get(split, []) if isinstance(r.get("image"), dict)]

    def annotations(self, split: str) -> list[dict]:
        """The split's annotations, from the same source as ``images``."""
        data = self.split_files.get(split)
        if isinstance(data, dict) and isinstance(data.get("images"), list):
            return data.get("annotations") or []
        return [a for r in self.records.get(split, []) for a in r.get("annotations", [])]

    def image_annotations(self, split: str):
        """Yield (image entry, [its annotations]) for every image of a split."""
        by_image = {}
        for a in self.annotations(split):
            by_image.setdefault(a.get("image_id"), []).append(a)
        for im in self.images(split):
            yield im, by_image.get(im.get("id"), [])


@dataclass
class Report:
    """What ``check_dataset`` found.

    Attributes:
        root: the dataset folder.
        counts: {split: (images, instances)}.
        occlusion: {split: {bin name: instances}} over ``OCCLUSION_BINS``.
        rates: {split: [occlusion rate of every instance]}, fractions in [0, 1].
        violations: {check name: [violation strings]} for every check, empty when it passed.
        warnings: {name: [strings]} for the ``WARNINGS`` checks, which do not fail a dataset.
    """

    root: str
    counts: dict
    occlusion: dict
    rates: dict
    violations: dict
    warnings: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not any(self.violations.values())

    @property
    def all_violations(self) -> list[str]:
        return [f"[{name}] {v}" for name, vs in self.violations.items() for v in vs]


def _read_json(path: str, problems: list):
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError) as exc:
        problems.append(f"{path}: cannot be read as JSON ({exc})")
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
        split_files[split] = _read_json(path, problems) if os.path.isfile(path) else None
        recs = []
        for p in sorted(glob.glob(os.path.join(root, "records", split, "*.json"))):
            r = _read_json(p, problems)
            if isinstance(r, dict):
                recs.append(r)
        records[split] = sorted(recs, key=lambda r: (r.get("image") or {}).get("id", -1))
    return DatasetView(root=root, splits=splits, split_files=split_files, records=records, load_problems=problems)


def _where(split: str, im: dict, ann: dict | None = None) -> str:
    s = f"{split} image {im.get('id')}"
    return s if ann is None else f"{s} annotation {ann.get('id')}"


def _string_counts(s: str) -> list[int]:
    """Run lengths of a compressed-RLE counts string (pycocotools' rleFrString), validated.

    pycocotools decodes without bounds checks, so counts that overrun the mask would write
    past its buffer; parsing them here first lets the checker reject them safely.

    Raises:
        ValueError: on a character outside the alphabet, a truncated number or a negative run.
    """
    counts, p = [], 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            if p >= len(s):
                raise ValueError("counts string ends inside a number")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise ValueError(f"character {s[p]!r} is not RLE alphabet")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p, k = p + 1, k + 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        if x < 0:
            raise ValueError(f"negative run length {x} at run {len(counts)}")
        counts.append(x)
    return counts


def decode_checked(rle, height: int, width: int) -> tuple[np.ndarray | None, str]:
    """Decode one RLE after checking it describes a ``height`` x ``width`` mask.

    Returns:
        ((H, W) bool mask, "") or (None, what is wrong).
    """
    if not isinstance(rle, dict) or "counts" not in rle or "size" not in rle:
        return None, f"is not an RLE dict with size and counts (got {type(rle).__name__})"
    size = rle["size"]
    if not (isinstance(size, list) and len(size) == 2) or [size[0], size[1]] != [height, width]:
        return None, f"has size {size}, image is {height}x{width} (h x w)"
    counts = rle["counts"]
    try:
        if isinstance(counts, list):
            runs = [int(c) for c in counts]
            if any(c < 0 for c in runs):
                raise ValueError("negative run length")
            rle = mask_utils.frPyObjects({"size": size, "counts": runs}, height, width)
        elif isinstance(counts, (str, bytes)):
            text = counts.decode("ascii") if isinstance(counts, bytes) else counts
            runs = _string_counts(text)
            rle = {"size": size, "counts": text.encode("ascii")}
        else:
            raise ValueError(f"counts of type {type(counts).__name__}")
    except (ValueError, UnicodeError, TypeError) as exc:
        return None, f"does not decode ({exc})"
    if sum(runs) != height * width:
        return None, f"run lengths sum to {sum(runs)} pixels, image has {height * width}"
    return mask_utils.decode(rle).astype(bool), ""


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
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            for ann in anns:
                m = _masks(im, ann)
                if m is not None:
                    yield split, im, ann, m


def check_files(view: DatasetView) -> list[str]:
    """config.toml, split files, every image and depth file and every referenced mesh exist."""
    out = list(view.load_problems)
    root = view.root
    if not os.path.isfile(os.path.join(root, "config.toml")):
        out.append(f"{root}: config.toml is missing")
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
        if data is None:
            continue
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
        rec_anns = {a.get("id"): a for r in recs for a in r.get("annotations", [])}
        file_images = {im.get("id"): im for im in data.get("images", [])}
        file_anns = {a.get("id"): a for a in data.get("annotations", [])}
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


def check_masks_decode(view: DatasetView) -> list[str]:
    """Every mask field of every annotation is a valid RLE of its image's size."""
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            for ann in anns:
                for name in MASK_FIELDS:
                    if name not in ann:
                        out.append(f"{_where(split, im, ann)}: no {name!r}")
                        continue
                    _, why = decode_checked(ann[name], im.get("height"), im.get("width"))
                    if why:
                        out.append(f"{_where(split, im, ann)}: {name} {why}")
    return out


def check_visible_inside_amodal(view: DatasetView) -> list[str]:
    """No visible pixel lies outside the amodal mask."""
    out = []
    for split, im, ann, m in _decoded_annotations(view):
        n = int((m["visible_mask"] & ~m["segmentation"]).sum())
        if n:
            out.append(f"{_where(split, im, ann)}: visible mask has {n} px outside the amodal mask")
        if not np.array_equal(m["inmodal_seg"], m["visible_mask"]):
            out.append(f"{_where(split, im, ann)}: inmodal_seg differs from visible_mask")
    return out


def check_occluded_is_difference(view: DatasetView) -> list[str]:
    """occluded_mask == amodal and not visible, pixel for pixel."""
    out = []
    for split, im, ann, m in _decoded_annotations(view):
        n = int((m["occluded_mask"] != (m["segmentation"] & ~m["visible_mask"])).sum())
        if n:
            out.append(f"{_where(split, im, ann)}: occluded mask differs from amodal - visible in {n} px")
    return out


def check_area_bbox(view: DatasetView) -> list[str]:
    """area/bbox match the amodal mask; visible_area/visible_bbox/inmodal_bbox the visible one."""
    out = []
    for split, im, ann, m in _decoded_annotations(view):
        amodal, visible = m["segmentation"], m["visible_mask"]
        want = {"area": int(amodal.sum()), "bbox": mask_bbox(amodal),
                "visible_area": int(visible.sum()), "visible_bbox": mask_bbox(visible),
                "inmodal_bbox": mask_bbox(visible), "occluded_area": int(m["occluded_mask"].sum())}
        for key, value in want.items():
            got = ann.get(key)
            same = (isinstance(got, list) and len(got) == 4 and np.allclose(got, value)
                    if isinstance(value, list) else got == value)
            if not same:
                out.append(f"{_where(split, im, ann)}: {key} is {got}, the mask gives {value}")
    return out


def check_occlusion_rate(view: DatasetView) -> list[str]:
    """occlude_rate == occluded_rate == occluded_area / area, within 1e-6."""
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            for ann in anns:
                area, occ = ann.get("area"), ann.get("occluded_area")
                if not isinstance(area, int) or not isinstance(occ, int) or area <= 0:
                    out.append(f"{_where(split, im, ann)}: cannot compute the occlusion rate "
                               f"(area {area!r}, occluded_area {occ!r})")
                    continue
                want = occ / area
                for key in ("occlude_rate", "occluded_rate"):
                    got = ann.get(key)
                    if not isinstance(got, (int, float)) or abs(got - want) > RATE_TOL:
                        out.append(f"{_where(split, im, ann)}: {key} is {got}, occluded_area / area is {want:.6f}")
    return out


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

    from .user_meshes import geometry_signature, same_geometry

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


def check_order(view: DatasetView) -> list[str]:
    """Each image's ``order`` values are a permutation of 1..N (1 = nearest)."""
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            orders = [a.get("order") for a in anns]
            ints = all(isinstance(o, int) and not isinstance(o, bool) for o in orders)
            if not ints or sorted(orders) != list(range(1, len(anns) + 1)):
                out.append(f"{_where(split, im)}: order values {sorted(orders, key=str)} are not a "
                           f"permutation of 1..{len(anns)}")
    return out


def check_occluded_by(view: DatasetView) -> list[str]:
    """occluded_by names other annotations of the same image, and occludes is its inverse."""
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            ids = {a.get("id") for a in anns}
            inverse = {i: set() for i in ids}
            for a in anns:
                for j in a.get("occluded_by", []):
                    if j == a.get("id"):
                        out.append(f"{_where(split, im, a)}: occluded_by names itself")
                    elif j not in ids:
                        out.append(f"{_where(split, im, a)}: occluded_by names annotation {j}, "
                                   f"which is not in this image")
                    else:
                        inverse[j].add(a.get("id"))
            for a in anns:
                if "occludes" in a and set(a["occludes"]) != inverse[a.get("id")]:
                    out.append(f"{_where(split, im, a)}: occludes is {sorted(a['occludes'], key=str)}, "
                               f"occluded_by entries give {sorted(inverse[a.get('id')], key=str)}")
    return out


def check_order_vs_occlusion(view: DatasetView) -> list[str]:
    """An occluder is nearer (smaller ``order``) than what it hides.

    A warning, not a violation: ``order`` ranks object centres by depth, and a long object
    can hide part of one whose centre is nearer the camera.
    """
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            order = {a.get("id"): a.get("order") for a in anns}
            for a in anns:
                for j in a.get("occluded_by", []):
                    if isinstance(order.get(j), int) and isinstance(a.get("order"), int) and order[j] > a["order"]:
                        out.append(f"{_where(split, im, a)}: order {a['order']} but occluded by annotation {j} "
                                   f"of order {order[j]} (farther)")
    return out


CHECKS = {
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
}


WARNINGS = {"order_vs_occlusion": check_order_vs_occlusion}


def occlusion_bin(rate: float) -> str:
    """Name of the ``OCCLUSION_BINS`` bin holding ``rate`` (a fraction in [0, 1])."""
    for name, lo, hi in OCCLUSION_BINS:
        if lo <= rate < hi:
            return name
    return OCCLUSION_BINS[-1][0]


def check_dataset(root: str) -> Report:
    """Run every check in ``CHECKS`` on a dataset folder and gather counts and occlusion bins.

    Raises:
        FileNotFoundError: when ``root`` is not a folder.
    """
    view = load_dataset(root)
    counts, occlusion, rates = {}, {}, {}
    for split in view.splits:
        anns = view.annotations(split)
        counts[split] = (len(view.images(split)), len(anns))
        rates[split] = [float(a["occlude_rate"]) for a in anns if isinstance(a.get("occlude_rate"), (int, float))]
        occlusion[split] = {name: 0 for name, _, _ in OCCLUSION_BINS}
        for r in rates[split]:
            occlusion[split][occlusion_bin(r)] += 1
    violations = {name: fn(view) for name, fn in CHECKS.items()}
    warnings = {name: fn(view) for name, fn in WARNINGS.items()}
    return Report(root=root, counts=counts, occlusion=occlusion, rates=rates, violations=violations,
                  warnings=warnings)
