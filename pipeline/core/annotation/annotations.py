"""COCOA / UOAIS / KINS-COCO annotation records built from masks and scene facts.

One record carries every name the common amodal tools read (REFERENCE.md section 4):
``segmentation`` (amodal), ``visible_mask``, ``occluded_mask``, ``occlude_rate`` for
COCOA-cls loaders; ``visible_bbox``, ``occluded_rate`` for UOAIS; ``inmodal_seg``,
``inmodal_bbox`` for AISFormer and KINS-COCO code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .masks import ObjectMasks, occluders
from .occlusion import mask_fields

__all__ = ["ObjectFacts", "CATEGORY", "ANNOTATION_KEYS", "annotation_id", "build_annotations", "build_image_record",
           "build_coco", "depth_order", "categories_of"]

CATEGORY = {"id": 1, "name": "object", "supercategory": "object"}
MAX_OBJECTS_PER_IMAGE = 1000  # annotation ids are image_id * 1000 + pass index
# Every key of an annotation ``build_annotations`` writes (``bop_obj_id`` only for a model from
# a BOP folder); the checker reports any other key, and a test holds the two to each other.
ANNOTATION_KEYS = ("id", "image_id", "category_id", "category", "iscrowd", "segmentation", "area", "bbox",
                   "visible_mask", "visible_bbox", "visible_area", "occluded_mask", "occluded_area", "occlude_rate",
                   "occluded_rate", "inmodal_seg", "inmodal_bbox", "order", "occluded_by", "occluded_by_bin_px",
                   "truncated", "pass_index", "asset", "family", "mesh_file", "material", "scale", "pose",
                   "bop_obj_id", "occludes")


@dataclass(frozen=True)
class ObjectFacts:
    """What the scene knows about one object, beyond its masks.

    Attributes:
        pass_index: the object's Object Index in the render (1-based).
        asset: model name; ``mesh_file`` is its mesh relative to the dataset root.
        family: procedural family or "user".
        material: material kind.
        R_cam: (3, 3) rotation, object to camera (OpenCV axes).
        t_cam: (3,) translation, object to camera, metres.
        truncated: the amodal silhouette reaches past the image border.
        category_id: COCO category id (``[objects] categories``; 1 = "object").
        category: its name.
        bop_obj_id: BOP object id of a model from a BOP folder, else None (not written).
        scale: the instance's scale against its model file (``scale_jitter``), 1 = as the file.
    """

    pass_index: int
    asset: str
    family: str
    mesh_file: str
    material: str
    R_cam: np.ndarray
    t_cam: np.ndarray
    truncated: bool
    category_id: int = CATEGORY["id"]
    category: str = CATEGORY["name"]
    bop_obj_id: int | None = None
    scale: float = 1.0


def annotation_id(image_id: int, pass_index: int) -> int:
    """Stable, globally unique id: the same object keeps its id across reruns and shards."""
    return image_id * MAX_OBJECTS_PER_IMAGE + pass_index


def depth_order(depths: dict, occluded_by: dict) -> dict:
    """1-based depth ranks (1 = front) that respect who hides whom.

    An object is ranked only after every object that hides part of it; among those ready,
    the one whose centre is nearest the camera goes first. Interlocking objects (each
    hiding part of the other) are ordered by centre depth.

    Args:
        depths: {pass index: camera-frame z of the object's centre, m}.
        occluded_by: {pass index: pass indices of the objects in front of it}.
    """
    remaining, rank = set(depths), {}
    while remaining:
        ready = [k for k in remaining if not (set(occluded_by.get(k, ())) & remaining)] or list(remaining)
        k = min(ready, key=lambda i: (depths[i], i))
        rank[k] = len(rank) + 1
        remaining.remove(k)
    return rank


def build_annotations(image_id: int, instance_ids: np.ndarray, masks: list[ObjectMasks],
                      facts: list[ObjectFacts], min_visible_px: int = 1) -> list[dict]:
    """COCO annotation dicts for one image; ``order`` ranks them front to back (see depth_order).

    Objects with fewer than ``min_visible_px`` visible pixels are left out, so are
    objects entirely outside the image (empty amodal mask).
    """
    keep = [(m, f) for m, f in zip(masks, facts)
            if m.amodal.any() and int(m.visible.sum()) >= max(min_visible_px, 0)]
    kept_ids = {f.pass_index for _, f in keep}
    fronts = {}
    for m, f in keep:
        front, bin_px = occluders(instance_ids, m, f.pass_index)
        fronts[f.pass_index] = ([i for i in front if i in kept_ids], bin_px)
    depth_rank = depth_order({f.pass_index: float(f.t_cam[2]) for _, f in keep},
                             {k: v[0] for k, v in fronts.items()})
    records = []
    for m, f in keep:
        front, bin_px = fronts[f.pass_index]
        records.append({
            "id": annotation_id(image_id, f.pass_index),
            "image_id": image_id,
            "category_id": int(f.category_id),
            "category": f.category,
            "iscrowd": 0,
            **mask_fields(m.amodal, m.visible, m.occluded),
            "order": depth_rank[f.pass_index],
            "occluded_by": [annotation_id(image_id, i) for i in front],
            "occluded_by_bin_px": bin_px,
            "truncated": bool(f.truncated),
            "pass_index": f.pass_index,
            "asset": f.asset,
            "family": f.family,
            "mesh_file": f.mesh_file,
            "material": f.material,
            "scale": float(f.scale),
            "pose": {"R_cam": np.asarray(f.R_cam, float).round(9).tolist(),
                     "t_cam": np.asarray(f.t_cam, float).round(9).tolist()},
        })
    for r, (_, f) in zip(records, keep):
        if f.bop_obj_id is not None:
            r["bop_obj_id"] = int(f.bop_obj_id)
    for r in records:
        r["occludes"] = sorted(o["id"] for o in records if r["id"] in o["occluded_by"])
    return records


def build_image_record(image_id: int, split: str, file_name: str, width: int, height: int,
                       K: np.ndarray, cam_R_world_from_cam: np.ndarray, cam_position: np.ndarray,
                       depth_file: str, depth_scale_mm: float, seed: int,
                       annotations: list[dict]) -> dict:
    """The COCO ``images`` entry, with camera, depth file, seed and COCOA's depth constraints."""
    pairs = sorted({(a["order"], b["order"]) for b in annotations for a in annotations
                    if a["id"] in b["occluded_by"]})
    return {
        "id": image_id,
        "file_name": file_name,
        "width": int(width),
        "height": int(height),
        "split": split,
        "K": np.asarray(K, float).round(9).tolist(),
        "cam_R_world_from_cam": np.asarray(cam_R_world_from_cam, float).round(9).tolist(),
        "cam_position": np.asarray(cam_position, float).round(9).tolist(),
        "depth_file": depth_file,
        "depth_scale_mm": depth_scale_mm,
        "seed": int(seed),
        "depth_constraint": ",".join(f"{a}-{b}" for a, b in pairs),
    }


def categories_of(annotations: list[dict]) -> list[dict]:
    """COCO ``categories`` from the annotations' ``category_id`` and ``category`` name, by id."""
    found = {}
    for a in annotations:
        cid = a.get("category_id", CATEGORY["id"])
        if isinstance(cid, bool) or not isinstance(cid, int):
            continue  # a damaged record: the checker names it
        name = a.get("category", CATEGORY["name"] if cid == CATEGORY["id"] else str(cid))
        found.setdefault(cid, name if isinstance(name, str) else str(name))
    if not found:
        return [CATEGORY]
    return [{"id": cid, "name": name, "supercategory": "object"} for cid, name in sorted(found.items())]


def build_coco(images: list[dict], annotations: list[dict], info: dict, categories: list | None = None) -> dict:
    """A whole split file that stock pycocotools loads (``info`` keeps ``loadRes`` working).

    ``categories`` defaults to those the annotations name (``categories_of``).
    """
    return {"info": info, "licenses": [], "categories": categories or categories_of(annotations),
            "images": sorted(images, key=lambda r: r["id"]),
            "annotations": sorted(annotations, key=lambda r: r["id"])}
