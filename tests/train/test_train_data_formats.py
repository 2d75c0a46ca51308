import json

import numpy as np
import pytest
from PIL import Image
from pycocotools import mask as mask_utils

from support import uncompressed_rle
from train.data import CropDataset, CropSpec, AugmentSpec, load_annotations

H, W = 40, 60
AMODAL = np.zeros((H, W), bool)
AMODAL[10:30, 10:40] = True  # 20 x 30 rectangle
VISIBLE = AMODAL.copy()
VISIBLE[:, 25:] = False  # right half hidden
POLY_A = [[10, 10, 40, 10, 40, 30, 10, 30]]
POLY_V = [[10, 10, 25, 10, 25, 30, 10, 30]]


def rle_str(m):
    r = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    return {"size": [H, W], "counts": r["counts"].decode("ascii")}


def write_set(tmp_path, name, anns, image_dir="images"):
    (tmp_path / image_dir).mkdir(exist_ok=True)
    Image.fromarray(np.full((H, W, 3), 120, np.uint8)).save(tmp_path / image_dir / "a.png")
    data = {"images": [{"id": 5, "file_name": "a.png", "height": H, "width": W}], "annotations": anns,
            "categories": [{"id": 1, "name": "thing"}]}
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path, tmp_path / image_dir


def check(aset, fmt, visible=VISIBLE):
    assert aset.format == fmt
    assert len(aset.instances) == 1
    amodal, vis = aset.masks(0)
    assert abs(int(amodal.sum()) - int(AMODAL.sum())) <= 60  # polygon rasterisation differs at edges
    assert (amodal & AMODAL).sum() / (amodal | AMODAL).sum() > 0.9
    assert (vis & visible).sum() / (vis | visible).sum() > 0.85
    assert not (vis & ~amodal).any()
    item = CropDataset(aset, CropSpec(32), AugmentSpec())[(0, 123)]
    assert item["input"].shape == (4, 32, 32) and item["amodal"].shape == (1, 32, 32)
    assert set(item["input"][3].unique().tolist()) <= {0.0, 1.0}
    assert (item["occluded"] <= item["amodal"]).all() and item["occluded"].sum() > 0


def test_cocoa_cls_polygon_amodal_and_uncompressed_visible(tmp_path):
    ann = {"id": 1, "image_id": 5, "category_id": 1, "segmentation": POLY_A, "visible_mask": uncompressed_rle(VISIBLE),
           "occlude_rate": 0.5, "bbox": [10, 10, 30, 20], "area": 600, "iscrowd": 0}
    clean = {"id": 2, "image_id": 5, "category_id": 1, "segmentation": rle_str(AMODAL), "occlude_rate": 0.0,
             "bbox": [10, 10, 30, 20], "area": 600, "iscrowd": 0}  # COCOA-cls omits visible_mask when unoccluded
    path, images = write_set(tmp_path, "COCO_amodal_val2014_with_classes.json", [ann, clean])
    aset = load_annotations(path, images)
    assert aset.format == "cocoa_cls"
    a, v = aset.masks(0)
    assert np.array_equal(v, VISIBLE)
    a2, v2 = aset.masks(1)
    assert np.array_equal(a2, AMODAL) and np.array_equal(v2, AMODAL)
    aset.instances.pop(1)
    check(aset, "cocoa_cls")


def test_kins_2020_polygons(tmp_path):
    ann = {"id": 1, "image_id": 5, "category_id": 1, "a_segm": POLY_A, "i_segm": POLY_V,
           "a_bbox": [10, 10, 30, 20], "i_bbox": [10, 10, 15, 20], "a_area": 600, "i_area": 300, "iscrowd": 0}
    path, images = write_set(tmp_path, "update_test_2020.json", [ann], "image_2")
    check(load_annotations(path, images), "kins2020")


def test_uoais_style(tmp_path):
    ann = {"id": 1, "image_id": 5, "category_id": 1, "segmentation": rle_str(AMODAL), "visible_mask": rle_str(VISIBLE),
           "occluded_mask": rle_str(AMODAL & ~VISIBLE), "occluded_rate": 0.5, "bbox": [10, 10, 30, 20],
           "visible_bbox": [10, 10, 15, 20], "area": 600, "iscrowd": 0}
    path, images = write_set(tmp_path, "coco_anns_uoais_sim_val.json", [ann])
    aset = load_annotations(path, images)
    assert np.array_equal(aset.masks(0)[0], AMODAL) and np.array_equal(aset.masks(0)[1], VISIBLE)
    check(aset, "uoais")


def test_amodal_studio_export_schema(tmp_path):
    v = rle_str(VISIBLE)
    ann = {"id": 5001, "image_id": 5, "category_id": 1, "iscrowd": 0, "segmentation": rle_str(AMODAL), "area": 600,
           "bbox": [10.0, 10.0, 30.0, 20.0], "visible_mask": v, "visible_bbox": [10.0, 10.0, 15.0, 20.0],
           "visible_area": 300, "occluded_mask": rle_str(AMODAL & ~VISIBLE), "occluded_area": 300,
           "occlude_rate": 0.5, "occluded_rate": 0.5, "inmodal_seg": v, "inmodal_bbox": [10.0, 10.0, 15.0, 20.0], "order": 2}
    (tmp_path / "annotations").mkdir()
    path, images = write_set(tmp_path, "annotations/train.json", [ann], ".")
    aset = load_annotations(path, images)
    assert aset.instances[0].visible_bbox == (10.0, 10.0, 15.0, 20.0)
    check(aset, "amodal_studio")
    assert load_annotations(path, images, fmt="uoais").format == "uoais"  # same schema, explicit override


def test_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.json"):
        load_annotations(tmp_path / "nothere.json", tmp_path)
    path, images = write_set(tmp_path, "odd.json", [{"id": 1, "image_id": 5, "mask": []}])
    with pytest.raises(ValueError, match="odd.json.*unknown annotation format"):
        load_annotations(path, images)
    with pytest.raises(ValueError, match="unknown data format 'lvis'"):
        load_annotations(path, images, fmt="lvis")
    path, images = write_set(tmp_path, "bad_image.json", [{"id": 9, "image_id": 77, "segmentation": POLY_A, "visible_mask": rle_str(VISIBLE)}])
    with pytest.raises(ValueError, match="annotation 9 refers to unknown image_id 77"):
        load_annotations(path, images)
