"""Converters: outputs load back through pycocotools and reproduce the dataset's masks."""

import contextlib
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from pipeline.core.convert import convert_dataset, mask_to_polygon, mask_to_polygons, trace_rings
from pipeline.core.rle import decode_rle

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rasterise(polygons, h, w):
    """pycocotools' own polygon fill, merged: the independent method the masks are compared with."""
    polygons = [p for p in polygons if len(p) >= 6]
    if not polygons:
        return np.zeros((h, w), bool)
    return mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygons, h, w))).astype(bool)


def iou(a, b):
    union = (a | b).sum()
    return 1.0 if union == 0 else (a & b).sum() / union


def load_coco(path):
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def source(root, split):
    with open(os.path.join(root, "annotations", f"{split}.json")) as fh:
        data = json.load(fh)
    return data["images"], data["annotations"]


def test_polygons_reproduce_random_masks_exactly():
    rng = np.random.default_rng(5)
    for _ in range(400):
        h, w = rng.integers(1, 24, 2)
        m = rng.random((h, w)) < rng.uniform(0.1, 0.9)  # many parts, holes and diagonal touches
        assert np.array_equal(rasterise(mask_to_polygons(m), h, w), m)
        assert np.array_equal(rasterise([mask_to_polygon(m)], h, w), m)


def test_ring_with_hole_and_single_pixel():
    m = np.zeros((6, 6), bool)
    m[1:5, 1:5] = True
    m[2:4, 2:4] = False
    rings = trace_rings(m)
    assert sorted(len(r) for r in rings) == [4, 4]
    assert len(mask_to_polygons(m)) == 1, "the hole is bridged into its outer ring"
    dot = np.zeros((3, 3), bool)
    dot[1, 1] = True
    assert mask_to_polygons(dot) == [[1.0, 1.0, 2.0, 1.0, 2.0, 2.0, 1.0, 2.0, 1.0, 1.0]]
    assert mask_to_polygons(np.zeros((3, 3), bool)) == [] and mask_to_polygon(np.zeros((3, 3), bool)) == []


def test_cocoa_regions_reproduce_masks(quick_dataset, tmp_path):
    paths = convert_dataset(str(quick_dataset), "cocoa", str(tmp_path))
    assert sorted(os.path.basename(p) for p in paths) == ["COCO_amodal_train.json", "COCO_amodal_val.json"]
    for split in ("train", "val"):
        coco = load_coco(tmp_path / f"COCO_amodal_{split}.json")
        images, anns = source(quick_dataset, split)
        assert sorted(coco.getImgIds()) == sorted(im["id"] for im in images)
        for im in images:
            (entry,) = coco.loadAnns(coco.getAnnIds(imgIds=[im["id"]]))
            mine = sorted((a for a in anns if a["image_id"] == im["id"]), key=lambda a: a["order"])
            assert entry["size"] == len(entry["regions"]) == len(mine)
            assert entry["depth_constraint"] == im["depth_constraint"]
            h, w = im["height"], im["width"]
            for region, a in zip(entry["regions"], mine):
                amodal, visible = decode_rle(a["segmentation"]), decode_rle(a["visible_mask"])
                assert isinstance(region["segmentation"][0], float), "one flat polygon"
                got = rasterise([region["segmentation"]], h, w)
                assert iou(got, amodal) >= 0.95 and np.array_equal(got, amodal), f"annotation {a['id']}"
                assert np.array_equal(decode_rle(region["invisible_mask"]), amodal & ~visible)
                assert ("visible_mask" in region) == bool((amodal & ~visible).any())
                if "visible_mask" in region:
                    assert np.array_equal(decode_rle(region["visible_mask"]), visible)
                assert region["order"] == a["order"] and region["area"] == a["area"]
                assert region["occlude_rate"] == a["occlude_rate"] and region["isStuff"] == 0
                assert region["name"] == a["family"]


def test_kins_annotations_reproduce_masks(quick_dataset, tmp_path):
    convert_dataset(str(quick_dataset), "kins", str(tmp_path))
    for split in ("train", "val"):
        coco = load_coco(tmp_path / f"update_{split}_2020.json")
        images, anns = source(quick_dataset, split)
        assert sorted(coco.getAnnIds()) == sorted(a["id"] for a in anns)
        sizes = {im["id"]: (im["height"], im["width"]) for im in images}
        for a in anns:
            k = coco.loadAnns([a["id"]])[0]
            h, w = sizes[a["image_id"]]
            amodal, visible = decode_rle(a["segmentation"]), decode_rle(a["visible_mask"])
            assert np.array_equal(rasterise(k["a_segm"], h, w), amodal), f"a_segm of {a['id']}"
            assert np.array_equal(rasterise(k["i_segm"], h, w), visible), f"i_segm of {a['id']}"
            assert k["a_bbox"] == a["bbox"] and k["i_bbox"] == a["visible_bbox"]
            assert k["a_area"] == a["area"] and k["i_area"] == a["visible_area"]
            assert k["category_id"] == a["category_id"]


def test_kins_output_reads_with_the_trainer(quick_dataset, tmp_path):
    formats = pytest.importorskip("train.data.formats")
    (path,) = convert_dataset(str(quick_dataset), "kins", str(tmp_path / "val.json"), ["val"])
    data = formats.load_annotations(path, quick_dataset)
    assert data.format == "kins2020"
    _, anns = source(quick_dataset, "val")
    by_id = {a["id"]: a for a in anns}
    for i, inst in enumerate(data.instances):
        amodal, visible = data.masks(i)
        assert np.array_equal(amodal, decode_rle(by_id[inst.ann_id]["segmentation"]))
        assert np.array_equal(visible, decode_rle(by_id[inst.ann_id]["visible_mask"]))


def test_convert_cli(quick_dataset, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "pipeline.convert", *map(str, args)], capture_output=True,
                              text=True, cwd=ROOT, timeout=120)

    out = tmp_path / "val_cocoa.json"
    proc = cli(quick_dataset, "--to", "cocoa", "--split", "val", "--out", out)
    assert proc.returncode == 0 and f"wrote {out}" in proc.stdout, proc.stderr
    assert len(load_coco(out).getImgIds()) == 1
    proc = cli(quick_dataset, "--to", "kins", "--out", tmp_path / "both.json")
    assert proc.returncode == 1 and "is one file but 2 splits" in proc.stderr
    proc = cli(quick_dataset, "--to", "kins", "--split", "test", "--out", tmp_path)
    assert proc.returncode == 1 and "no split test" in proc.stderr
    proc = cli(tmp_path / "missing", "--to", "kins", "--out", tmp_path)
    assert proc.returncode == 2 and "dataset folder not found" in proc.stderr
