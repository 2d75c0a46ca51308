"""Mask algebra, RLE and annotation records against hand-made masks."""

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from pipeline.core.annotation.annotations import ObjectFacts, build_annotations, build_coco, build_image_record
from pipeline.core.annotation.masks import derive_masks, occluders
from pipeline.core.annotation.rle import decode_rle, encode_rle, mask_bbox, polygons_to_rle, rle_area
from support import uncompressed_rle


def box(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_rle_round_trip_has_string_counts_and_matches_pycocotools():
    rng = np.random.default_rng(0)
    m = rng.random((37, 53)) > 0.6
    rle = encode_rle(m)
    assert isinstance(rle["counts"], str) and rle["size"] == [37, 53]
    assert np.array_equal(decode_rle(rle), m)
    assert rle_area(rle) == m.sum()
    ref = mask_utils.toBbox({"size": rle["size"], "counts": rle["counts"].encode()})
    assert mask_bbox(m) == [float(x) for x in ref]


def test_uncompressed_rle_and_polygons_decode():
    m = box(10, 12, 2, 5, 3, 9)
    assert np.array_equal(decode_rle(uncompressed_rle(m)), m)
    poly = polygons_to_rle([[3, 2, 9, 2, 9, 5, 3, 5]], 10, 12)
    assert 15 <= rle_area(poly) <= 30


def test_empty_mask_bbox_is_zero():
    assert mask_bbox(np.zeros((4, 4), bool)) == [0.0, 0.0, 0.0, 0.0]


def scene_two_boxes():
    """Object 1 in front, covering the left part of object 2; object 3 fully hidden."""
    h, w = 20, 30
    a1, a2, a3 = box(h, w, 5, 15, 2, 12), box(h, w, 6, 14, 8, 25), box(h, w, 7, 9, 3, 5)
    ids = np.zeros((h, w), np.int32)
    ids[a2] = 2
    ids[a1] = 1
    return ids, np.stack([a1, a2, a3]), [1, 2, 3]


def test_derive_masks_visible_inside_amodal_and_occluded_is_the_difference():
    ids, amodal, keys = scene_two_boxes()
    m1, m2, m3 = derive_masks(ids, amodal, keys)
    for m in (m1, m2, m3):
        assert not (m.visible & ~m.amodal).any()
        assert np.array_equal(m.occluded, m.amodal & ~m.visible)
    assert m1.occlusion_rate == 0.0
    assert m2.occlusion_rate == pytest.approx((8 * 4) / (8 * 17))
    assert m3.occlusion_rate == 1.0


def test_visible_pixels_outside_the_amodal_render_join_the_amodal_mask():
    ids = np.zeros((5, 5), np.int32)
    ids[2, 2] = 1
    (m,) = derive_masks(ids, np.zeros((1, 5, 5), bool), [1])
    assert m.amodal[2, 2] and m.amodal.sum() == 1 and m.occlusion_rate == 0


def facts(k, z):
    return ObjectFacts(pass_index=k, asset=f"can_train_0{k}", family="can", mesh_file=f"meshes/can_train_0{k}.ply",
                       material="metal", R_cam=np.eye(3), t_cam=np.array([0, 0, z]), truncated=False)


def test_annotations_order_occluders_and_filtering():
    ids, amodal, keys = scene_two_boxes()
    masks = derive_masks(ids, amodal, keys)
    anns = build_annotations(7, ids, masks, [facts(1, 0.8), facts(2, 0.9), facts(3, 0.95)], min_visible_px=1)
    assert [a["id"] for a in anns] == [7001, 7002]  # object 3 has no visible pixel
    a1, a2 = anns
    assert (a1["order"], a2["order"]) == (1, 2)
    assert a2["occluded_by"] == [7001] and a1["occludes"] == [7002]
    assert a2["occlude_rate"] == a2["occluded_rate"] > 0
    assert a2["inmodal_seg"] == a2["visible_mask"]
    assert a2["area"] == amodal[1].sum() and a2["bbox"] == [8.0, 6.0, 17.0, 8.0]
    img = build_image_record(7, "train", "images/train/000007.png", 30, 20, np.eye(3), np.eye(3), np.zeros(3),
                             "depth/train/000007.png", 0.1, 5, anns)
    assert img["depth_constraint"] == "1-2"
    coco = build_coco([img], anns, {"description": "t"})
    assert coco["categories"] == [{"id": 1, "name": "object", "supercategory": "object"}]


def test_bin_pixels_count_as_occlusion_by_the_bin():
    ids, amodal, keys = scene_two_boxes()
    ids[6:14, 20:25] = 0  # the bin rim hides the right end of object 2
    (_, m2, _) = derive_masks(ids, amodal, keys)
    front, bin_px = occluders(ids, m2, 2)
    assert front == [1] and bin_px == 8 * 5


def test_depth_order_puts_occluders_first_even_when_their_centre_is_deeper():
    from pipeline.core.annotation.annotations import depth_order

    # A long bottle (centre deep) lies over a small box whose centre is nearer the camera.
    assert depth_order({1: 0.95, 2: 0.90}, {2: [1]}) == {1: 1, 2: 2}
    # No occlusion: centre depth decides.
    assert depth_order({1: 0.95, 2: 0.90, 3: 0.99}, {}) == {2: 1, 1: 2, 3: 3}
    # Interlocking pair (each hides the other) behind a third object: still a permutation.
    ranks = depth_order({1: 0.9, 2: 0.8, 3: 0.7}, {1: [2, 3], 2: [1, 3]})
    assert ranks[3] == 1 and sorted(ranks.values()) == [1, 2, 3]


def test_the_writers_annotation_keys_are_exactly_the_checkers_known_set():
    from dataclasses import replace

    from pipeline.core.annotation.annotations import ANNOTATION_KEYS

    ids, amodal, keys = scene_two_boxes()
    masks = derive_masks(ids, amodal, keys)
    plain = build_annotations(7, ids, masks, [facts(1, 0.8), facts(2, 0.9), facts(3, 0.95)])
    bop = build_annotations(7, ids, masks, [replace(facts(k, z), bop_obj_id=k)
                                            for k, z in ((1, 0.8), (2, 0.9), (3, 0.95))])
    assert len(ANNOTATION_KEYS) == len(set(ANNOTATION_KEYS))
    assert all(set(a) == set(ANNOTATION_KEYS) - {"bop_obj_id"} for a in plain)
    assert all(set(a) == set(ANNOTATION_KEYS) for a in bop)
