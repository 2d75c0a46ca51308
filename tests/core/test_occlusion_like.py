"""``--occlusion-like``: the occlusion distribution of other people's amodal files.

The oracle for the mask-based formats is the dense rule of ``occlusion.occlusion_rate`` on
masks decoded by pycocotools (the real reader), not the merge-and-intersect path the module
takes; the converted folders are written by ``pipeline.convert`` itself.
"""

import json
import os

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from pipeline.core.annotation.occlusion import OCCLUSION_BINS, dataset_bin, mask_fields, occlusion_rate
from pipeline.core.config.strict_toml import ConfigError
from pipeline.core.targets.occlusion_like import distribution_from_file, shares_from_rates


def _write(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(data, fh)
    return str(path)


def _boxes(rng, n, h=60, w=80):
    """n random (amodal, visible) pairs: a rectangle, partly covered by another rectangle."""
    pairs = []
    for _ in range(n):
        a = np.zeros((h, w), bool)
        x0, y0 = rng.integers(0, w // 2), rng.integers(0, h // 2)
        a[y0:y0 + rng.integers(5, h // 2), x0:x0 + rng.integers(5, w // 2)] = True
        cover = np.zeros_like(a)
        cx, cy = rng.integers(0, w), rng.integers(0, h)
        cover[cy:cy + rng.integers(0, h), cx:cx + rng.integers(0, w)] = True
        pairs.append((a, a & ~cover))
    return pairs


def _expected(pairs, edges=(0.2, 0.5)):
    return shares_from_rates([occlusion_rate(a, v) for a, v in pairs], edges)


def _poly(mask):
    """Polygons of a rectangle mask (pycocotools fills [x0, y0, x1+1, ...] exactly over its pixels)."""
    ys, xs = np.nonzero(mask)
    if not ys.size:
        return []
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    return [[float(v) for v in (x0, y0, x1, y0, x1, y1, x0, y1)]]


def test_shares_follow_the_bins_and_edges():
    rates = [0.0, 0.1, 0.2, 0.3, 0.49, 0.5, 1.0]
    assert shares_from_rates(rates) == pytest.approx((200 / 7, 300 / 7, 200 / 7))
    assert [dataset_bin(r) for r in rates] == ["low"] * 2 + ["medium"] * 3 + ["high"] * 2
    assert shares_from_rates(rates, (0.1, 0.6)) == pytest.approx((100 / 7, 500 / 7, 100 / 7))
    assert [b for b, _, _ in OCCLUSION_BINS] == ["low", "medium", "high"]


def test_own_export_and_uoais_read_their_rate_fields(tmp_path):
    rng = np.random.default_rng(0)
    pairs = _boxes(rng, 40)
    anns = [{"id": i + 1, "image_id": 1, "iscrowd": 0, **mask_fields(a, v)} for i, (a, v) in enumerate(pairs)]
    data = {"images": [{"id": 1, "height": 60, "width": 80, "file_name": "x.png"}], "annotations": anns}
    own = distribution_from_file(_write(tmp_path / "ds" / "annotations" / "train.json", data))
    assert own.format == "amodal_studio" and own.instances == sum(a.any() for a, _ in pairs)
    assert own.shares == pytest.approx(_expected([p for p in pairs if p[0].any()]))
    # A dataset folder reads every split file.
    _write(tmp_path / "ds" / "annotations" / "val.json", {**data, "annotations": anns[:10]})
    folder = distribution_from_file(str(tmp_path / "ds"))
    assert folder.instances == own.instances + sum(a.any() for a, _ in pairs[:10])
    assert folder.shares == pytest.approx(_expected([p for p in pairs + pairs[:10] if p[0].any()]))
    uoais = {**data, "annotations": [{k: a[k] for k in ("id", "image_id", "segmentation", "visible_mask",
                                                        "occluded_mask", "occluded_rate", "area")} for a in anns]}
    got = distribution_from_file(_write(tmp_path / "uoais.json", uoais))
    assert got.format == "uoais" and got.shares == pytest.approx(own.shares)


def test_kins_polygons_and_kins_coco_masks_give_the_dense_rule(tmp_path):
    rng = np.random.default_rng(1)
    pairs = [p for p in _boxes(rng, 60) if p[0].any()]
    images = [{"id": 7, "height": 60, "width": 80, "file_name": "000007.png"}]
    kins = {"images": images, "annotations": [
        {"id": i, "image_id": 7, "category_id": 1, "a_segm": _poly(a), "i_segm": _poly(v),
         "a_area": int(a.sum()), "i_area": int(v.sum())} for i, (a, v) in enumerate(pairs)]}
    # Visible parts that are not rectangles cannot be written as one box polygon: check what
    # the polygons rasterise to with pycocotools, then the dense rule on those masks.
    decoded = []
    for ann in kins["annotations"]:
        a = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(ann["a_segm"], 60, 80))).astype(bool)
        v = (mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(ann["i_segm"], 60, 80))).astype(bool)
             if ann["i_segm"] else np.zeros_like(a))
        decoded.append((a, v))
    got = distribution_from_file(_write(tmp_path / "update_train_2020.json", kins))
    assert got.format == "kins" and got.instances == len(pairs)
    assert got.shares == pytest.approx(_expected(decoded))
    rles = {"images": images, "annotations": [
        {"id": i, "image_id": 7, "segmentation": mask_fields(a, v)["segmentation"],
         "inmodal_seg": mask_fields(a, v)["inmodal_seg"]} for i, (a, v) in enumerate(pairs)]}
    got = distribution_from_file(_write(tmp_path / "instances_train.json", rles))
    assert got.format == "kins_coco" and got.shares == pytest.approx(_expected(pairs))


def test_original_cocoa_regions(tmp_path):
    rates = [0.0, 0.05, 0.25, 0.7, 0.9, 0.3]
    data = {"images": [{"id": 1, "height": 10, "width": 10}],
            "annotations": [{"id": 1, "image_id": 1, "size": 3, "regions": [
                {"occlude_rate": r, "order": k + 1, "area": 5, "isStuff": 0} for k, r in enumerate(rates[:3])]},
                {"id": 2, "image_id": 1, "size": 3, "regions": [
                    {"occlude_rate": r, "order": k + 1, "area": 5, "isStuff": 0} for k, r in enumerate(rates[3:])]}]}
    got = distribution_from_file(_write(tmp_path / "COCO_amodal_val2014.json", data))
    assert got.format == "cocoa_regions" and got.instances == 6
    assert got.shares == pytest.approx(shares_from_rates(rates))


def test_bad_files_are_refused_naming_the_flag_and_file(tmp_path):
    with pytest.raises(ConfigError, match=r"--occlusion-like .*missing\.json: no such file"):
        distribution_from_file(str(tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"--occlusion-like .*bad\.json: cannot be read as JSON"):
        distribution_from_file(str(tmp_path / "bad.json"))
    p = _write(tmp_path / "det.json", {"images": [], "annotations": [{"id": 1, "bbox": [0, 0, 1, 1]}]})
    with pytest.raises(ConfigError, match="no occlusion to read"):
        distribution_from_file(p)
    p = _write(tmp_path / "cls.json", {"annotations": [{"id": 3, "occlude_rate": 1.7, "area": 4}]})
    with pytest.raises(ConfigError, match=r"annotation 3 has an occlusion rate 1.7"):
        distribution_from_file(p)
    p = _write(tmp_path / "nan.json", {"annotations": [{"id": 3, "occlude_rate": "0.2", "area": 4}]})
    with pytest.raises(ConfigError, match="expected a number in"):
        distribution_from_file(p)
    p = _write(tmp_path / "empty.json", {"annotations": [{"id": 3, "occlude_rate": 0.2, "area": 0}]})
    with pytest.raises(ConfigError, match="no instance with a non-empty amodal mask"):
        distribution_from_file(p)
    with pytest.raises(ConfigError, match="bin edges"):
        distribution_from_file(p, edges=(0.5, 0.2))
    (tmp_path / "yolo" / "labels").mkdir(parents=True)
    (tmp_path / "yolo" / "data.yaml").write_text("names: {0: object}\n")
    with pytest.raises(ConfigError, match="YOLO folder .* no occlusion"):
        distribution_from_file(str(tmp_path / "yolo"))
    (tmp_path / "nothing").mkdir()
    with pytest.raises(ConfigError, match="no amodal annotation file"):
        distribution_from_file(str(tmp_path / "nothing"))


@pytest.mark.parametrize("target", ["kins", "c2f-kins", "cocoa-cls", "c2f-cocoa", "cocoa-regions", "vitaseg", "bop"])
def test_converted_folders_give_the_source_distribution_once(quick_dataset, tmp_path, target):
    """A folder ``pipeline.convert`` wrote reads as its source dataset: every instance, once."""
    from pipeline.core.formats.convert_targets import convert_dataset

    source = distribution_from_file(str(quick_dataset))
    out = str(tmp_path / target)
    convert_dataset(str(quick_dataset), target, out)
    got = distribution_from_file(out)
    assert got.instances == source.instances, (got.format, got.files)
    assert got.shares == pytest.approx(source.shares, abs=1e-9), got.describe()


def _kins_file(tmp_path, name, change):
    """A three-instance KINS file (20x10 image) with one annotation changed by ``change``."""
    box = lambda x0, x1: [[x0, 0, x1, 0, x1, 10, x0, 10]]  # noqa: E731
    data = {"images": [{"id": 1, "height": 10, "width": 20, "file_name": "a.png"}], "annotations": [
        {"id": k + 1, "image_id": 1, "category_id": 1, "a_segm": box(*a), "i_segm": box(*v)}
        for k, (a, v) in enumerate((((0, 10), (0, 9)), ((10, 20), (10, 20)), ((0, 10), (0, 1))))]}
    change(data["annotations"][2])
    return _write(tmp_path / f"{name}.json", data)


@pytest.mark.parametrize("name,change,expected", [
    # pycocotools read these counts without bounds checks and never returned
    ("garbage_counts", lambda a: a.update(a_segm={"size": [10, 20], "counts": "zzzzzzzz"}),
     "annotation 3: a_segm or i_segm is not a mask (an RLE that does not decode (character 'z'"),
    # a 50x50 mask on a 20x10 image was counted as it came
    ("other_size", lambda a: a.update(i_segm=mask_fields(np.ones((50, 50), bool), np.ones((50, 50), bool))
                                       ["segmentation"]),
     "annotation 3: a_segm or i_segm is not a mask (an RLE that has size [50, 50], image is 10x20"),
    # a lost visible mask was counted as a fully visible instance (rate 0)
    ("no_visible", lambda a: a.pop("i_segm"), "annotation 3 has no 'i_segm'"),
], ids=["garbage_counts", "other_size", "no_visible"])
def test_a_kins_mask_that_cannot_be_counted_is_refused_naming_it(tmp_path, name, change, expected):
    import subprocess
    import sys

    path = _kins_file(tmp_path, name, change)
    code = ("import sys; from pipeline.core.targets.occlusion_like import distribution_from_file as d\n"
            "from pipeline.core.config.strict_toml import ConfigError\n"
            f"try: print('read', d({path!r}).shares)\n"
            "except ConfigError as e: print(e)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert proc.returncode == 0 and f"--occlusion-like {path}: {expected}" in proc.stdout, proc.stdout + proc.stderr


def test_a_folder_with_a_damaged_annotation_file_is_refused_naming_it(tmp_path):
    """A dataset folder whose val.json was cut: its distribution was read from train.json alone."""
    rate = lambda r: {"id": 1, "image_id": 1, "occlude_rate": r, "occluded_rate": r, "inmodal_seg": {}, "area": 4}  # noqa: E731
    _write(tmp_path / "set" / "annotations" / "train.json", {"annotations": [rate(0.1)]})
    val = _write(tmp_path / "set" / "annotations" / "val.json", {"annotations": [rate(0.9)]})
    assert distribution_from_file(str(tmp_path / "set")).shares == pytest.approx((50.0, 0.0, 50.0))
    with open(val, "r+") as fh:
        fh.truncate(30)
    with pytest.raises(ConfigError, match=rf"--occlusion-like {val}: cannot be read as JSON .*every \.json file"):
        distribution_from_file(str(tmp_path / "set"))


@pytest.mark.parametrize("gt_info,expected", [
    ({"0": [{"visib_fract": 1.7, "px_count_all": 10}]}, "image 0 gt 0 has an occlusion rate 1.7"),
    ({"0": [{"px_count_all": 10}]}, "image 0 gt 0 has no 'visib_fract'"),
    ({"0": [{"visib_fract": 0.5, "px_count_all": 10}], "1": "x"}, "image 1 has str 'x', not a list of gt entries"),
], ids=["visib_over_1", "no_visib", "not_a_list"])
def test_a_bad_bop_scene_gt_info_is_one_message_naming_the_flag_and_file_once(tmp_path, gt_info, expected):
    info = _write(tmp_path / "bop" / "train_pbr" / "000000" / "scene_gt_info.json", gt_info)
    with pytest.raises(ConfigError) as err:
        distribution_from_file(str(tmp_path / "bop"))
    assert str(err.value).startswith(f"--occlusion-like {info}: {expected}"), str(err.value)
