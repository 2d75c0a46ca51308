"""Converters: exact polygons, and folders that the public ViTA-Seg and C2F-Seg loaders read as they are.

The expectations below are written down from the loaders' own code (not imported from the
converter), each with the file it comes from:

- ViTA-Seg: github.com/D0d0-10/ViTA-Seg at f92af45: ``dataset.py`` and
  ``config_dual_head_hybrid_fused.yaml``, with ``training_dual_head_hybrid_fused.py``
  (``create_datasets``) and ``test_cocoa_fullres_aligned.py`` (``create_val_dataset``).
- C2F-Seg: github.com/amazon-science/c2f-seg at 817d656: ``data/dataloader_COCOA.py`` and
  ``data/dataloader_KINS.py``, selected by ``data/dataloader_transformer.py`` and
  ``data/dataloader_vqgan.py``.
"""

import contextlib
import io
import json
import os
import pickle
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from PIL import Image

from pipeline.core.annotation.rle import decode_rle
from pipeline.core.formats.convert import mask_to_polygon, mask_to_polygons, trace_rings
from pipeline.core.formats.convert_manifest import MANIFEST_NAME, check_converted
from pipeline.core.formats.convert_targets import convert_dataset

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


def loader_polys_to_mask(polygons, h, w):
    """Polygons to a mask the way both repositories' KINS loaders do it: frPyObjects, merge, decode."""
    return mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygons, h, w))).astype(bool)


# What each target's loaders open under their data root. "masks" says how they read the
# annotations; side files map to what they must hold.
LAYOUTS = {
    # ViTA-Seg config_dual_head_hybrid_fused.yaml data.vitasim: train/val_annotations and
    # train/val_fusion; dataset.py ViTASimDataset.__getitem__ opens root_dir/{split}2014/file_name
    # (split 'train' or 'val', training_dual_head_hybrid_fused.py create_datasets), decodes
    # 'segmentation' and 'visible_mask' with pycocotools.mask.decode and crops on int('bbox').
    "vitaseg": dict(files={"train": "ViTASim_amodal_train2014_with_classes.json",
                           "val": "ViTASim_amodal_val2014_with_classes.json"},
                    images={"train": "train2014", "val": "val2014"}, masks="rle",
                    side={"fusion_train.pkl": ("empty_pickle", "train"), "fusion_test.pkl": ("empty_pickle", "val")}),
    # ViTA-Seg config data.cocoa: COCO_amodal_{train,val}2014_with_classes.json; dataset.py
    # COCOADataset opens root_dir/{split}2014/file_name and decodes a dict 'segmentation' (a list
    # gives an all-zero mask) and 'visible_mask'.
    # training_dual_head_hybrid_fused.py create_dataset('cocoa', root_dir, split) opens
    # COCOA_{train,val}_with_classes.json instead: the same file under a second name.
    "cocoa-cls": dict(files={"train": "COCO_amodal_train2014_with_classes.json",
                             "val": "COCO_amodal_val2014_with_classes.json"},
                      images={"train": "train2014", "val": "val2014"}, masks="rle",
                      side={"COCOA_train_with_classes.json": ("same_json", "train"),
                            "COCOA_val_with_classes.json": ("same_json", "val")}),
    # C2F-Seg data/dataloader_COCOA.py: COCOA_Fusion_dataset opens fusion_{mode}.pkl and
    # c2f_seg_{mode}_list.txt (mode 'train'/'test'); a three-field line '<dataset>,<image id>,<k>'
    # names root_path/{train,val}2014/COCO_{train,val}2014_<12-digit id>.jpg and
    # fusion[f"{dataset}_{image id}"][k]. COCOA_VQ_dataset opens vq_train_list.txt and
    # vq_val_list.txt: '<index into annotations>,<image path>', the path goes to cv2.imread as
    # it is; 'segmentation' and 'visible_mask' go to mask_utils.decode.
    "c2f-cocoa": dict(files={"train": "COCO_amodal_train2014_with_classes.json",
                             "val": "COCO_amodal_val2014_with_classes.json"},
                      images={"train": "train2014", "val": "val2014"}, masks="rle",
                      side={"fusion_train.pkl": ("cocoa_fusion", "train"), "fusion_test.pkl": ("cocoa_fusion", "val"),
                            "c2f_seg_train_list.txt": ("cocoa_c2f_list", "train"),
                            "c2f_seg_test_list.txt": ("cocoa_c2f_list", "val"),
                            "vq_train_list.txt": ("cocoa_list", "train"), "vq_val_list.txt": ("cocoa_list", "val")}),
    # ViTA-Seg config data.kins: update_train_2020.json / update_test_2020.json joined to
    # root_dir (create_datasets); dataset.py KINSDataset reads images from
    # root_dir/{split}ing/image_2 (split 'train'/'test'), polygons 'a_segm'/'i_segm' through
    # frPyObjects + merge, and drops annotations whose 'i_bbox' has w or h <= 0.
    "kins": dict(files={"train": "update_train_2020.json", "val": "update_test_2020.json"},
                 images={"train": "training/image_2", "val": "testing/image_2"}, masks="kins", side={}),
    # C2F-Seg data/dataloader_KINS.py: update_{mode}_2020.json, {mode}ing/image_2, vq_{mode}_list.txt
    # (KINS_VQ_dataset), c2f_seg_{mode}_list.txt + fusion_{mode}.pkl + instances_train.json /
    # instances_val_upate.json (Kins_Fusion_dataset); a ground-truth line is
    # '<image id>_<index among the image's annotations>_<category id>'; 'i_bbox' values become
    # slice bounds, so they must be integers.
    "c2f-kins": dict(files={"train": "update_train_2020.json", "val": "update_test_2020.json"},
                     images={"train": "training/image_2", "val": "testing/image_2"}, masks="kins",
                     side={"fusion_train.pkl": ("empty_pickle", "train"), "fusion_test.pkl": ("empty_pickle", "val"),
                           "c2f_seg_train_list.txt": ("kins_list", "train"),
                           "c2f_seg_test_list.txt": ("kins_list", "val"),
                           "vq_train_list.txt": ("kins_list", "train"), "vq_test_list.txt": ("kins_list", "val"),
                           "instances_train.json": ("kins_coco", "train"),
                           "instances_val_upate.json": ("kins_coco", "val")}),
    # The original COCOA release: COCO_amodal_{train,val}2014.json beside train2014/ and val2014/.
    "cocoa-regions": dict(files={"train": "COCO_amodal_train2014.json", "val": "COCO_amodal_val2014.json"},
                          images={"train": "train2014", "val": "val2014"}, masks="regions", side={}),
}


def export_masks(root, split):
    images, anns = source(root, split)
    return ({im["id"]: im for im in images},
            {a["id"]: (decode_rle(a["segmentation"]), decode_rle(a["visible_mask"]), a) for a in anns})


def check_rle_annotations(data, masks):
    assert sorted(a["id"] for a in data["annotations"]) == sorted(masks)
    for a in data["annotations"]:
        amodal, visible, mine = masks[a["id"]]
        for key in ("segmentation", "visible_mask"):
            rle = a[key]
            assert isinstance(rle, dict) and isinstance(rle["counts"], str), f"{key} of {a['id']} is RLE, str counts"
            assert rle["size"] == list(amodal.shape)
        assert np.array_equal(mask_utils.decode(a["segmentation"]).astype(bool), amodal)
        assert np.array_equal(mask_utils.decode(a["visible_mask"]).astype(bool), visible)
        assert a["bbox"] == mine["bbox"] and a["area"] == mine["area"] and a["category_id"] == mine["category_id"]
        assert abs(a["occlude_rate"] - mine["occlude_rate"]) < 1e-9


def check_kins_annotations(data, masks, sizes):
    assert sorted(a["id"] for a in data["annotations"]) == sorted(masks)
    for a in data["annotations"]:
        amodal, visible, mine = masks[a["id"]]
        h, w = sizes[a["image_id"]]
        assert np.array_equal(loader_polys_to_mask(a["a_segm"], h, w), amodal), f"a_segm of {a['id']}"
        assert np.array_equal(loader_polys_to_mask(a["i_segm"], h, w), visible), f"i_segm of {a['id']}"
        for key, want in (("a_bbox", mine["bbox"]), ("i_bbox", mine["visible_bbox"])):
            assert all(type(v) is int for v in a[key]), f"{key} of {a['id']} holds integers: {a[key]}"
            assert a[key] == [int(v) for v in want]
        assert a["i_bbox"][2] > 0 and a["i_bbox"][3] > 0, "ViTA-Seg's KINSDataset drops empty visible boxes"
        assert a["a_area"] == mine["area"] and a["i_area"] == mine["visible_area"]
        assert a["category_id"] == mine["category_id"] and type(a["category_id"]) is int


def check_regions(data, masks, images):
    mine_by_image = {}
    for amodal, visible, a in masks.values():
        mine_by_image.setdefault(a["image_id"], []).append((amodal, visible, a))
    assert sorted(e["image_id"] for e in data["annotations"]) == sorted(images)
    for entry in data["annotations"]:
        im = images[entry["image_id"]]
        mine = sorted(mine_by_image.get(entry["image_id"], []), key=lambda m: m[2]["order"])
        assert entry["size"] == len(entry["regions"]) == len(mine)
        assert entry["depth_constraint"] == im["depth_constraint"]
        for region, (amodal, visible, a) in zip(entry["regions"], mine):
            assert isinstance(region["segmentation"][0], float), "one flat polygon"
            got = rasterise([region["segmentation"]], im["height"], im["width"])
            assert iou(got, amodal) >= 0.95 and np.array_equal(got, amodal), f"annotation {a['id']}"
            assert np.array_equal(decode_rle(region["invisible_mask"]), amodal & ~visible)
            assert ("visible_mask" in region) == bool((amodal & ~visible).any())
            if "visible_mask" in region:
                assert np.array_equal(decode_rle(region["visible_mask"]), visible)
            assert region["order"] == a["order"] and region["area"] == a["area"]
            assert region["occlude_rate"] == a["occlude_rate"] and region["isStuff"] == 0
            assert region["name"] == a["family"]


def read_list(path):
    """A list file as C2F-Seg reads it (np.genfromtxt with its dtype np.str, which is str)."""
    lines = np.genfromtxt(path, dtype=str, encoding="utf-8")
    assert lines.ndim == 1, f"{path}: one entry per line, no whitespace inside a line"
    return [str(x) for x in lines]


def check_side_file(path, kind, data, image_dir):
    if kind == "same_json":
        with open(path) as fh:
            assert json.load(fh) == data
    elif kind == "cocoa_fusion":
        with open(path, "rb") as fh:
            fusion = pickle.load(fh)
        assert sum(len(v) for v in fusion.values()) == len(data["annotations"])
        for a in data["annotations"]:
            inst = next(i for i in fusion[f"COCOA_{a['image_id']}"] if i["gt_full_mask"] == a["segmentation"])
            assert inst["pred_visible_mask"] == inst["gt_visible_mask"] == a["visible_mask"]
            assert inst["pred_visible_mask_bbox"] == [int(v) for v in a["visible_bbox"]]
    elif kind == "cocoa_c2f_list":
        lines = read_list(path)
        assert len(lines) == len(data["annotations"])
        with open(os.path.join(os.path.dirname(path), "fusion_train.pkl" if "train" in str(path) else "fusion_test.pkl"),
                  "rb") as fh:
            fusion = pickle.load(fh)
        mode = "train" if "train" in os.path.basename(path) else "val"
        for line in lines:
            assert re.fullmatch(r"COCOA,\d+,\d+", line), line
            _, image_id, k = line.split(",")
            assert fusion[f"COCOA_{image_id}"][int(k)]
            assert os.path.isfile(os.path.join(image_dir, f"COCO_{mode}2014_{int(image_id):012d}.jpg"))
    elif kind == "empty_pickle":
        with open(path, "rb") as fh:
            assert pickle.load(fh) == {}
    elif kind == "cocoa_list":
        lines = read_list(path)
        assert len(lines) == len(data["annotations"])
        names = {im["id"]: im["file_name"] for im in data["images"]}
        seen = set()
        for line in lines:
            assert re.fullmatch(r"\d+,[^,\s#]+", line), line
            idx, img_path = line.split(",")
            ann = data["annotations"][int(idx)]  # the loader indexes the annotation list
            seen.add(int(idx))
            assert os.path.isabs(img_path) and os.path.isfile(img_path), line
            assert os.path.samefile(img_path, os.path.join(image_dir, names[ann["image_id"]]))
        assert seen == set(range(len(data["annotations"])))
    elif kind == "kins_list":
        lines = read_list(path)
        per_image = {}
        for a in data["annotations"]:  # the loaders' make_json_dict: file order per image
            per_image.setdefault(a["image_id"], []).append(a)
        seen = set()
        for line in lines:
            assert re.fullmatch(r"\d+_\d+_\d+", line), line
            img_id, k, cat = map(int, line.split("_"))
            ann = per_image[img_id][k]
            assert ann["category_id"] == cat
            seen.add(ann["id"])
        assert len(lines) == len(seen) == len(data["annotations"])
    elif kind == "kins_coco":
        with open(path) as fh:
            coco = json.load(fh)
        ids = {im["id"]: im["file_name"] for im in coco["images"]}
        assert ids == {im["id"]: im["file_name"] for im in data["images"]}
        assert all(os.path.isfile(os.path.join(image_dir, f)) for f in ids.values())
        by_id = {a["id"]: a for a in data["annotations"]}
        assert sorted(by_id) == sorted(a["id"] for a in coco["annotations"])
        for a in coco["annotations"]:
            k = by_id[a["id"]]
            assert a["image_id"] == k["image_id"] and a["inmodal_bbox"] == k["i_bbox"] and a["bbox"] == k["a_bbox"]
            h, w = a["segmentation"]["size"]
            assert np.array_equal(mask_utils.decode(a["segmentation"]).astype(bool), loader_polys_to_mask(k["a_segm"], h, w))
            assert np.array_equal(mask_utils.decode(a["inmodal_seg"]).astype(bool), loader_polys_to_mask(k["i_segm"], h, w))
    else:
        raise AssertionError(kind)


@pytest.mark.parametrize("target", sorted(LAYOUTS))
def test_folder_is_what_the_loaders_open(quick_dataset, tmp_path, target):
    """Names, layout, field types and every mask, for each target, against the loaders' expectations."""
    out = tmp_path / target
    convert_dataset(str(quick_dataset), target, str(out))
    want = LAYOUTS[target]
    top = {p.split("/")[0] for p in list(want["files"].values()) + list(want["images"].values()) + list(want["side"])}
    top.add(MANIFEST_NAME)  # the hashes pipeline.check compares on a converted folder
    assert set(os.listdir(out)) == top, "exactly the files the loaders open, nothing half-written beside them"
    for split in ("train", "val"):
        path = out / want["files"][split]
        with open(path) as fh:
            data = json.load(fh)
        load_coco(path)  # and pycocotools reads it
        images, masks = export_masks(quick_dataset, split)
        assert sorted(im["id"] for im in data["images"]) == sorted(images)
        image_dir = out / want["images"][split]
        for im in data["images"]:
            mine = images[im["id"]]
            img_path = image_dir / im["file_name"]  # resolved from the loader's data root
            with open(img_path, "rb") as a, open(quick_dataset / mine["file_name"], "rb") as b:
                assert a.read() == b.read(), f"{img_path} is the export's image"
            assert Image.open(img_path).size == (im["width"], im["height"]) == (mine["width"], mine["height"])
        if want["masks"] == "rle":
            check_rle_annotations(data, masks)
        elif want["masks"] == "kins":
            check_kins_annotations(data, masks, {i: (im["height"], im["width"]) for i, im in images.items()})
        else:
            check_regions(data, masks, images)
        for name, (kind, side_split) in want["side"].items():
            if side_split == split:
                check_side_file(out / name, kind, data, image_dir)


def test_kins_and_cocoa_cls_read_with_the_trainer(quick_dataset, tmp_path):
    formats = pytest.importorskip("train.data.formats")
    _, anns = source(quick_dataset, "val")
    by_id = {a["id"]: a for a in anns}
    for target, ann_file, image_dir, fmt in (("kins", "update_test_2020.json", "testing/image_2", "kins2020"),
                                             ("cocoa-cls", "COCO_amodal_val2014_with_classes.json", "val2014",
                                              "cocoa_cls")):
        out = tmp_path / target
        convert_dataset(str(quick_dataset), target, str(out), ["val"])
        data = formats.load_annotations(out / ann_file, out / image_dir)
        assert data.format == fmt
        assert sorted(inst.ann_id for inst in data.instances) == sorted(by_id)
        for i, inst in enumerate(data.instances):
            amodal, visible = data.masks(i)
            assert np.array_equal(amodal, decode_rle(by_id[inst.ann_id]["segmentation"]))
            assert np.array_equal(visible, decode_rle(by_id[inst.ann_id]["visible_mask"]))


def test_image_modes_and_moving_the_folder(quick_dataset, tmp_path):
    """Copies by default; hard links (asked for) survive moving the converted folder; symlinks are absolute."""
    src = quick_dataset / "images" / "val" / "000003.png"
    convert_dataset(str(quick_dataset), "kins", str(tmp_path / "linked"), ["val"], images="link")
    moved = tmp_path / "elsewhere" / "KINS"
    moved.parent.mkdir()
    os.rename(tmp_path / "linked", moved)
    img = moved / "testing" / "image_2" / "000003.png"
    assert not img.is_symlink() and os.path.samefile(img, src), "a hard link on the same file system"

    convert_dataset(str(quick_dataset), "kins", str(tmp_path / "copied"), ["val"])
    img = tmp_path / "copied" / "testing" / "image_2" / "000003.png"
    assert not os.path.samefile(img, src) and img.read_bytes() == src.read_bytes()

    convert_dataset(str(quick_dataset), "c2f-cocoa", str(tmp_path / "sym"), ["val"], images="symlink",
                    list_root="/data/COCOA")
    img = tmp_path / "sym" / "val2014" / "COCO_val2014_000000000003.jpg"
    assert img.is_symlink() and os.path.isabs(os.readlink(img)) and os.path.samefile(img, src)
    lines = read_list(tmp_path / "sym" / "vq_val_list.txt")
    assert all(line.split(",")[1] == "/data/COCOA/val2014/COCO_val2014_000000000003.jpg" for line in lines), \
        "--list-root names the paths"


def test_force_replaces_only_a_finished_folder(quick_dataset, tmp_path, monkeypatch):
    """A write that fails halfway leaves the old folder as it was and no temporary folder behind."""
    import pipeline.core.formats.convert_targets as ct

    out = tmp_path / "kins"
    convert_dataset(str(quick_dataset), "kins", str(out), ["val"])
    before = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    calls = []

    def failing_write_json(path, obj):
        calls.append(path)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ct, "write_json", failing_write_json)
    with pytest.raises(OSError):
        convert_dataset(str(quick_dataset), "kins", str(out), force=True)
    assert calls, "the failure happened after the images were placed"
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == before
    assert sorted(os.listdir(tmp_path)) == ["kins"], "no partial folder left beside it"
    monkeypatch.undo()
    convert_dataset(str(quick_dataset), "kins", str(out), force=True)
    assert (out / "update_train_2020.json").is_file() and sorted(os.listdir(tmp_path)) == ["kins"]


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_convert_cli(quick_dataset, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "pipeline.convert", *map(str, args)], capture_output=True,
                              text=True, cwd=ROOT, timeout=120)

    out = tmp_path / "KINS"
    proc = cli(quick_dataset, "--to", "c2f-kins", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out} for --to c2f-kins" in proc.stdout and "images 3 copied" in proc.stdout
    assert "update_test_2020.json" in proc.stdout and "instances_val_upate.json" in proc.stdout
    assert os.stat(out / "testing" / "image_2" / "000003.png").st_nlink == 1, "copies by default"
    proc = cli(quick_dataset, "--to", "kins", "--out", tmp_path / "linked", "--link")
    assert proc.returncode == 0 and "images 3 hard-linked" in proc.stdout, proc.stderr
    shutil.rmtree(tmp_path / "linked")

    broken = tmp_path / "broken"
    shutil.copytree(quick_dataset, broken)
    split_file = broken / "annotations" / "val.json"
    data = json.loads(split_file.read_text())
    data["annotations"][0]["visible_mask"]["counts"] = "not an rle"
    split_file.write_text(json.dumps(data))
    (tmp_path / "file.txt").write_text("x")
    cases = [
        ((quick_dataset, "--to", "cocoa", "--out", tmp_path / "a"), "--to cocoa is now --to cocoa-regions"),
        ((quick_dataset, "--to", "kins", "--split", "val", "--out", tmp_path / "val.json"), "name a folder"),
        ((quick_dataset, "--to", "detectron", "--out", tmp_path / "a"), "unknown target 'detectron'; choose one of"),
        ((tmp_path / "missing", "--to", "kins", "--out", tmp_path / "a"), "dataset folder not found"),
        ((quick_dataset, "--to", "kins", "--out", out), "exists and is not empty; pass --force"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "file.txt"), "is a file, not a folder"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "a", "--link", "--images", "symlink"), "contradict"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "a", "--depth", "sensor"), "--depth only applies to bop"),
        ((quick_dataset, "--to", "bop", "--out", tmp_path / "a", "--depth", "sensor"), "--depth sensor"),
        ((quick_dataset, "--to", "bop", "--out", tmp_path / "a", "--bop-split", "val=eval"), "--bop-split val=eval"),
        ((quick_dataset, "--to", "bop", "--out", tmp_path / "a", "--bop-split", "val=train_pbr"), "share the folder"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "a", "--bop-rgb", "png"), "only apply to bop"),
        ((quick_dataset, "--to", "kins", "--out", quick_dataset / "kins"), "must not contain each other"),
        ((quick_dataset, "--to", "kins", "--split", "test", "--out", tmp_path / "a"), "no split test"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "a", "--list-root", "/x"), "only applies to c2f-cocoa"),
        ((quick_dataset, "--to", "c2f-cocoa", "--out", tmp_path / "a b"), "cannot carry"),
        ((quick_dataset, "--to", "c2f-cocoa", "--out", tmp_path / "a", "--list-root", "rel"), "must be an absolute path"),
        ((broken, "--to", "kins", "--out", tmp_path / "a"), "visible_mask does not decode"),
        ((broken, "--to", "yolo-seg", "--out", tmp_path / "new" / "deeper" / "a"), "does not decode"),
        ((quick_dataset, "--to", "kins", "--out", tmp_path / "file.txt" / "a"), "file.txt is a file, not a folder"),
    ]
    for args, message in cases:
        proc = cli(*args)
        assert proc.returncode == 2 and message in proc.stderr, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert sorted(os.listdir(tmp_path)) == ["KINS", "broken", "file.txt"], "bad input writes nothing"
    assert not (quick_dataset / "kins").exists()
    deep = tmp_path / "exports" / "2026" / "KINS"  # missing parents are made, as render.py's --out
    proc = cli(quick_dataset, "--to", "c2f-kins", "--out", deep)
    assert proc.returncode == 0 and (deep / "update_test_2020.json").is_file(), proc.stderr


def test_kins_evaluation_files_from_ground_truth(quick_dataset, tmp_path):
    """--gt-visible-eval: what C2F-Seg's KINS test loader opens (data/dataloader_KINS.py
    KINS_Aisformer_VRSP_Intersection): kins_intersection.pkl, {image id: [instances]}, each with
    RLE 'pred_visible_mask' / 'gt_visible_mask', polygon 'gt_full_mask' and an integer
    'pred_visible_mask_bbox'; kins_intersection_list.txt, '<image id>_<index>' lines."""
    out = tmp_path / "KINS"
    convert_dataset(str(quick_dataset), "c2f-kins", str(out), gt_visible_eval=True)
    images, masks = export_masks(quick_dataset, "val")
    with open(out / "update_test_2020.json") as fh:
        per_image = {}
        for a in json.load(fh)["annotations"]:
            per_image.setdefault(a["image_id"], []).append(a)
    with open(out / "kins_intersection.pkl", "rb") as fh:
        info = pickle.load(fh)
    lines = read_list(out / "kins_intersection_list.txt")
    assert len(lines) == len(masks)
    for line in lines:
        assert re.fullmatch(r"\d+_\d+", line), line
        img_id, k = map(int, line.split("_"))
        inst, ann = info[img_id][k], per_image[img_id][k]
        amodal, visible, mine = masks[ann["id"]]
        h, w = inst["pred_visible_mask"]["size"]
        assert (h, w) == (images[img_id]["height"], images[img_id]["width"])
        assert np.array_equal(mask_utils.decode([inst["pred_visible_mask"]])[..., 0].astype(bool), visible)
        assert np.array_equal(mask_utils.decode([inst["gt_visible_mask"]])[..., 0].astype(bool), visible)
        assert np.array_equal(loader_polys_to_mask(inst["gt_full_mask"], h, w), amodal)
        assert inst["pred_visible_mask_bbox"] == ann["i_bbox"] and all(type(v) is int for v in ann["i_bbox"])


def test_a_dataset_being_written_is_refused(quick_dataset, tmp_path):
    from pipeline.core.formats.convert_targets import BadInput
    from pipeline.core.folder.lock import hold_folder

    busy = tmp_path / "busy"
    shutil.copytree(quick_dataset, busy)
    with hold_folder(str(busy)):  # what a render, farm or merge run holds while it writes
        with pytest.raises(BadInput, match="is being written by another run"):
            convert_dataset(str(busy), "kins", str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()
    convert_dataset(str(busy), "kins", str(tmp_path / "out"))
