"""The dataset checker: clean on a real render, and naming each kind of planted corruption.

Each corruption is planted in a copy of the session's quick_dataset, in the split file and
in the image's record alike, and the record is sealed again with the digest of its new
content (as a hostile user who knows the format would), so the targeted check is what fails;
``reseal=False`` leaves the seal as the run wrote it.
"""

import glob
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from support import error_lines

from pipeline.core.annotation.occlusion import dataset_bin
from pipeline.core.annotation.rle import decode_rle, encode_rle
from pipeline.core.checks import checks
from pipeline.core.checks.pictures import contact_sheet, instance_colour, occlusion_histogram, overlay_image
from pipeline.core.folder.writer import RECORD_DIGEST, record_digest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_check(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.check", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


@pytest.fixture
def copy(quick_dataset, tmp_path):
    dst = tmp_path / "dataset"
    shutil.copytree(quick_dataset, dst, ignore=shutil.ignore_patterns("check"))
    return dst


def _json_files(root):
    return glob.glob(os.path.join(root, "annotations", "*.json")) + glob.glob(os.path.join(root, "records", "*", "*.json"))


def edit(root, fn, reseal=True):
    """Apply ``fn(images, annotations)`` (lists, edited in place) to every split file and record."""
    for path in _json_files(root):
        with open(path) as fh:
            data = json.load(fh)
        images = data["images"] if "images" in data else [data["image"]]
        before = json.dumps(data)
        fn(images, data["annotations"])
        if json.dumps(data) == before:
            continue  # untouched files keep the bytes the run wrote
        if reseal and RECORD_DIGEST in data:
            data[RECORD_DIGEST] = record_digest(data)
        with open(path, "w") as fh:
            json.dump(data, fh)


def first_ann(root, split="train", where=lambda a: True):
    with open(os.path.join(root, "annotations", f"{split}.json")) as fh:
        return next(a for a in json.load(fh)["annotations"] if where(a))


def edit_ann(root, ann_id, fn, reseal=True):
    def apply(images, anns):
        for a in anns:
            if a["id"] == ann_id:
                fn(a)
    edit(root, apply, reseal)


def failing(report):
    return {name for name, vs in report.violations.items() if vs}


def test_clean_dataset_passes_cli_and_writes_pictures(copy, tmp_path):
    pics = tmp_path / "pics"
    proc = run_check(copy, "--pictures", pics)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "no violations" in proc.stdout and "medium 20-50 %" in proc.stdout
    report = checks.check_dataset(str(copy))
    n_images = sum(n for n, _ in report.counts.values())
    assert report.counts["train"][0] == 2 and report.counts["val"][0] == 1
    assert sum(report.occlusion["train"].values()) == report.counts["train"][1]
    overlays = sorted(os.listdir(pics / "overlays"))
    assert len(overlays) == n_images
    for name in ("contact_sheet.png", "occlusion_histogram.png", f"overlays/{overlays[0]}"):
        with Image.open(pics / name) as im:
            assert im.size[0] >= 384 and im.getextrema() != ((0, 0), (0, 0), (0, 0))


def test_missing_image_file(copy):
    os.remove(copy / "images" / "train" / "000001.png")
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert "[files] train image 1: file_name images/train/000001.png is missing" in proc.stderr


def test_missing_mesh_and_config(copy):
    ann = first_ann(copy)
    os.remove(copy / ann["mesh_file"])
    os.remove(copy / "config.toml")
    report = checks.check_dataset(str(copy))
    assert failing(report) == {"files"}
    text = "\n".join(report.violations["files"])
    assert f"mesh {ann['mesh_file']} is missing" in text and "config.toml is missing" in text


@pytest.mark.parametrize("how", ["garbage_counts", "overrunning_counts", "wrong_size"])
def test_undecodable_or_wrong_size_rle(copy, how):
    ann = first_ann(copy)

    def corrupt(a):
        if how == "garbage_counts":
            a["segmentation"]["counts"] = "\x7f\x7f not RLE"
        elif how == "overrunning_counts":  # a valid RLE of a mask 4x larger, under this image's size
            h, w = a["segmentation"]["size"]
            a["segmentation"]["counts"] = encode_rle(np.ones((2 * h, 2 * w), bool))["counts"]
        else:
            a["segmentation"] = encode_rle(np.zeros((a["segmentation"]["size"][0] + 1, a["segmentation"]["size"][1]), bool))
    edit_ann(copy, ann["id"], corrupt)
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert f"[masks_decode] train image {ann['image_id']} annotation {ann['id']}: segmentation" in proc.stderr
    expected = {"garbage_counts": "does not decode", "overrunning_counts": "run lengths sum to",
                "wrong_size": "has size"}[how]
    assert expected in proc.stderr


def test_visible_outside_amodal(copy):
    ann = first_ann(copy)

    def corrupt(a):
        visible = decode_rle(a["visible_mask"])
        ys, xs = np.nonzero(~decode_rle(a["segmentation"]))
        visible[ys[0], xs[0]] = True
        a["visible_mask"] = a["inmodal_seg"] = encode_rle(visible)
    edit_ann(copy, ann["id"], corrupt)
    report = checks.check_dataset(str(copy))
    assert f"train image {ann['image_id']} annotation {ann['id']}: visible mask has 1 px outside the amodal mask" \
        in report.violations["visible_inside_amodal"]


def test_visible_outside_amodal_fails_the_pytest_suite(copy):
    ann = first_ann(copy)

    def corrupt(a):
        visible = decode_rle(a["visible_mask"])
        visible[~decode_rle(a["segmentation"])] = True
        a["visible_mask"] = a["inmodal_seg"] = encode_rle(visible)
    edit_ann(copy, ann["id"], corrupt)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/dataset",
                           "--dataset", str(copy)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 1, proc.stdout
    assert "FAILED tests/dataset/test_dataset.py::test_visible_inside_amodal" in proc.stdout
    assert f"annotation {ann['id']}: visible mask has" in proc.stdout
    assert "test_files_present" not in proc.stdout.split("short test summary")[-1]


def test_occluded_not_amodal_minus_visible(copy):
    ann = first_ann(copy)

    def corrupt(a):
        occluded = decode_rle(a["occluded_mask"])
        occluded[decode_rle(a["visible_mask"])] = True  # visible pixels marked occluded too
        a["occluded_mask"] = encode_rle(occluded)
    edit_ann(copy, ann["id"], corrupt)
    report = checks.check_dataset(str(copy))
    assert "occluded_is_difference" in failing(report)
    assert any(v.startswith(f"train image {ann['image_id']} annotation {ann['id']}: occluded mask differs")
               for v in report.violations["occluded_is_difference"])


@pytest.mark.parametrize("key", ["bbox", "area", "visible_bbox", "visible_area"])
def test_wrong_bbox_or_area(copy, key):
    ann = first_ann(copy)

    def corrupt(a):
        if key.endswith("bbox"):
            a[key] = [a[key][0], a[key][1], a[key][2] + 3, a[key][3]]
        else:
            a[key] += 5
    edit_ann(copy, ann["id"], corrupt)
    report = checks.check_dataset(str(copy))
    assert any(v.startswith(f"train image {ann['image_id']} annotation {ann['id']}: {key} is")
               for v in report.violations["area_bbox"]), report.all_violations


def test_inconsistent_occlusion_rate(copy):
    ann = first_ann(copy)
    edit_ann(copy, ann["id"], lambda a: a.update(occlude_rate=a["occlude_rate"] + 0.25))
    report = checks.check_dataset(str(copy))
    assert failing(report) == {"occlusion_rate"}
    assert f"annotation {ann['id']}: occlude_rate is" in report.violations["occlusion_rate"][0]


def test_duplicate_annotation_and_image_id(copy):
    train_id = first_ann(copy)["id"]
    val = first_ann(copy, "val")

    def corrupt(images, anns):
        for a in anns:
            if a["id"] == val["id"]:
                a["id"] = train_id
    edit(copy, corrupt)
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert f"[unique_ids] val: annotation id {train_id} is used twice (also in train)" in proc.stderr

    def same_image_id(images, anns):
        for im in images:
            if im["split"] == "val":
                im["id"] = 1
    edit(copy, same_image_id)
    proc = run_check(copy, "--no-pictures")
    assert "[unique_ids] val: image id 1 is used twice (also in train)" in proc.stderr


def test_model_in_both_splits(copy):
    train = first_ann(copy)
    val = first_ann(copy, "val")
    edit_ann(copy, val["id"], lambda a: a.update(asset=train["asset"], mesh_file=train["mesh_file"]))
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert f"[disjoint_models] val: annotation {val['id']} uses asset {train['asset']}, also used in train" in proc.stderr
    assert f"uses mesh_file {train['mesh_file']}" in proc.stderr


def test_bad_order(copy):
    ann = first_ann(copy)
    other = first_ann(copy, where=lambda a: a["image_id"] == ann["image_id"] and a["id"] != ann["id"])
    edit_ann(copy, ann["id"], lambda a: a.update(order=other["order"]))
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert f"[order] train image {ann['image_id']}: order values" in proc.stderr
    assert "are not a permutation of 1.." in proc.stderr


def test_dangling_occluded_by(copy):
    ann = first_ann(copy)
    edit_ann(copy, ann["id"], lambda a: a["occluded_by"].append(999999))
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1
    assert (f"[occluded_by] train image {ann['image_id']} annotation {ann['id']}: occluded_by names annotation "
            f"999999, which is not in this image") in proc.stderr


def test_split_file_out_of_step_with_records(copy):
    path = copy / "annotations" / "train.json"
    data = json.loads(path.read_text())
    dropped = data["annotations"].pop()
    path.write_text(json.dumps(data))
    report = checks.check_dataset(str(copy))
    assert (f"train: annotation {dropped['id']} is in records/train but not in annotations/train.json"
            in report.violations["split_files"])


def test_unreadable_split_file_and_missing_folder(copy, tmp_path):
    (copy / "annotations" / "val.json").write_text("{not json")
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 1 and "val.json: cannot be read as JSON" in proc.stderr
    proc = run_check(tmp_path / "nowhere")
    assert proc.returncode == 2 and "dataset folder not found" in proc.stderr


def test_decode_checked_rejects_bad_rles_without_decoding():
    good = encode_rle(np.eye(5, 7, dtype=bool))
    m, why = checks.decode_checked(good, 5, 7)
    assert why == "" and np.array_equal(m, np.eye(5, 7, dtype=bool))
    assert "run lengths sum to 140" in checks.decode_checked({"size": [5, 7], "counts": encode_rle(np.ones((10, 14), bool))["counts"]}, 5, 7)[1]
    assert "has size [5, 8]" in checks.decode_checked(encode_rle(np.ones((5, 8), bool)), 5, 7)[1]
    assert "negative" in checks.decode_checked({"size": [5, 7], "counts": [10, -3, 28]}, 5, 7)[1]
    assert checks.decode_checked({"size": [5, 7], "counts": [10, 5, 20]}, 5, 7)[0].sum() == 5


def test_occlusion_bins_follow_the_paper():
    assert [dataset_bin(r) for r in (0.0, 0.1999, 0.2, 0.4999, 0.5, 1.0)] == \
        ["low", "low", "medium", "medium", "high", "high"]


def test_overlay_draws_visible_tint_occluded_hatch_and_outline():
    rgb = np.full((20, 30, 3), 100, np.uint8)
    amodal = np.zeros((20, 30), bool)
    amodal[4:16, 5:25] = True
    visible = amodal.copy()
    visible[:, 15:] = False
    pic = np.asarray(overlay_image(rgb, [(7, amodal, visible)], min_width=60))  # 2x, no title bar
    colour = np.array(instance_colour(0))
    assert pic.shape == (40, 60, 3)
    tinted = pic[12, 16]  # visible interior at 2x: pixel (6, 8)
    assert np.allclose(tinted, 0.45 * 100 + 0.55 * colour, atol=1)
    occluded = pic[10:30, 32:48].reshape(-1, 3)  # occluded interior
    hatch = np.all(occluded == colour, axis=1)
    assert 0.15 < hatch.mean() < 0.4, "occluded part should be hatched in the instance colour"
    assert np.all(pic[8, 12:48] == colour), "amodal outline along the top edge"
    assert np.all(pic[0, 0] == 75), "background only dimmed"


def test_histogram_and_contact_sheet_shapes():
    hist = np.asarray(occlusion_histogram([0.0, 0.1, 0.3, 0.3, 0.9], width=400, height=200))
    assert hist.shape == (200, 400, 3)
    bar = np.array([60, 90, 160])
    assert np.all(hist == bar, axis=2).any(), "bars drawn"
    tiles = [Image.new("RGB", (100, 50), c) for c in ("red", "green", "blue", "white", "gray")]
    sheet = contact_sheet(tiles, columns=2, thumb_width=64)
    assert sheet.size == (2 * 68 + 4, 3 * 36 + 4)


def test_occluder_farther_than_what_it_hides_is_a_warning(copy):
    ann = first_ann(copy, where=lambda a: a["occluded_by"])
    front = first_ann(copy, where=lambda a: a["id"] == ann["occluded_by"][0])
    if front["order"] < ann["order"]:  # make the occluder rank farther by swapping the two ranks
        edit_ann(copy, ann["id"], lambda a: a.update(order=front["order"]))
        edit_ann(copy, front["id"], lambda a: a.update(order=ann["order"]))
        ann, front = dict(ann, order=front["order"]), dict(front, order=ann["order"])
    proc = run_check(copy, "--no-pictures")
    assert proc.returncode == 0, proc.stderr
    assert (f"[order_vs_occlusion] train image {ann['image_id']} annotation {ann['id']}: order {ann['order']} "
            f"but occluded by annotation {front['id']} of order {front['order']} (farther)") in proc.stdout


def test_unwritable_pictures_folder_exits_2_after_checking(quick_dataset, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = subprocess.run([sys.executable, "-m", "pipeline.check", str(quick_dataset), "--pictures",
                           str(blocker / "pics"), "--reproject-images", "0"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    errors = error_lines(proc.stderr)
    assert len(errors) == 1 and f"cannot write the pictures to {blocker / 'pics'}" in errors[0]
    assert proc.stdout.rstrip().endswith("no violations in the data, but the pictures were not written (see the error)")


# ---------------------------------------------------------------- geometry

GEOMETRY = ["--set", "camera.width_px=160", "--set", "camera.height_px=120",
            "--set", "camera.focal_length_mm=[50.0, 50.0]", "--set", "objects.count=[4,5]", "--set", "lighting.hdris=[]", "--set", "output.num_train=1",
            "--set", "output.num_val=1"]


@pytest.fixture(scope="module")
def large_instances(tmp_path_factory):
    """Two 160x120 images whose objects are large enough (>= 400 px) for the reprojection check."""
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    from support import render_cli

    out = tmp_path_factory.mktemp("geometry") / "dataset"
    proc = render_cli(out, *GEOMETRY)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


@pytest.fixture
def geo(large_instances, tmp_path):
    dst = tmp_path / "geo"
    shutil.copytree(large_instances, dst)
    return dst


def _large(root, n=1):
    with open(os.path.join(root, "annotations", "train.json")) as fh:
        anns = [a for a in json.load(fh)["annotations"] if a["area"] >= 400]
    assert len(anns) >= n, "the geometry render has too few instances of 400 px or more"
    return anns[:n]


def test_the_reprojection_check_passes_a_real_render_and_says_what_it_drew(geo):
    proc = run_check(geo, "--no-pictures")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "ok   reprojection [2 of 2 images, every instance]" in proc.stdout and "ok   geometry" in proc.stdout
    proc = run_check(geo, "--no-pictures", "--reproject-images", "0")
    assert proc.returncode == 0 and "ok   reprojection [not run (--reproject-images 0)]" in proc.stdout
    proc = run_check(geo, "--no-pictures", "--reproject-images", "-1")
    assert proc.returncode == 2 and proc.stderr.strip() == ("error: --reproject-images -1: expected 0 (skip) or a "
                                                            "number of images")


def test_a_wrong_t_cam_fails_the_reprojection(geo):
    (ann,) = _large(geo)
    edit_ann(geo, ann["id"], lambda a: a["pose"]["t_cam"].__setitem__(0, a["pose"]["t_cam"][0] + 0.03))
    report = checks.check_dataset(str(geo))
    assert failing(report) == {"reprojection"}, report.all_violations
    (v,) = report.violations["reprojection"]
    assert v.startswith(f"train image {ann['image_id']} annotation {ann['id']}: its mesh {ann['mesh_file']} drawn "
                        f"with K and its pose (") and f"differs from its amodal mask ({ann['area']} px) in " in v
    assert checks.check_dataset(str(geo), reproject_images=0).ok, "--reproject-images 0 draws nothing"


MASK_KEYS = ("segmentation", "area", "bbox", "visible_mask", "visible_bbox", "visible_area", "occluded_mask",
             "occluded_area", "occlude_rate", "occluded_rate", "inmodal_seg", "inmodal_bbox")


def test_two_annotations_with_swapped_masks_fail_the_reprojection(geo):
    a, b = _large(geo, 2)

    def swap(images, anns):
        if not any(n["id"] == a["id"] for n in anns):
            return  # the val split file and records
        x, y = (next(n for n in anns if n["id"] == i) for i in (a["id"], b["id"]))
        for key in MASK_KEYS:
            x[key], y[key] = y[key], x[key]
    edit(geo, swap)
    report = checks.check_dataset(str(geo))
    assert failing(report) == {"reprojection"}, report.all_violations
    assert {v.split(":")[0] for v in report.violations["reprojection"]} == {
        f"train image {a['image_id']} annotation {a['id']}", f"train image {b['image_id']} annotation {b['id']}"}


def test_a_scaled_rotation_fails_the_geometry_check(geo):
    (ann,) = _large(geo)
    edit_ann(geo, ann["id"], lambda a: a["pose"].update(R_cam=[[2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]]))
    report = checks.check_dataset(str(geo))
    assert (f"train image {ann['image_id']} annotation {ann['id']}: pose R_cam is not orthonormal (R^T R differs "
            f"from the identity by up to 3)") in report.violations["geometry"]
    edit_ann(geo, ann["id"], lambda a: a["pose"].update(R_cam=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]))
    assert any("pose R_cam has determinant -1.0000, not +1 (a reflection)" in v
               for v in checks.check_dataset(str(geo)).violations["geometry"])


@pytest.mark.parametrize("change, expected", [
    (lambda K: K[0].__setitem__(1, 0.5), "K has skew (0.5, 0)"),
    (lambda K: K[2].__setitem__(2, 2.0), "K last row is [0.0, 0.0, 2.0], not [0, 0, 1]"),
    (lambda K: K[0].__setitem__(2, 500.0), "K principal point (500, 47.5) lies outside the 128x96 image"),
    (lambda K: K[1].__setitem__(1, -1.0), "K focal lengths"),
])
def test_a_matrix_that_is_no_camera_fails_the_geometry_check(copy, change, expected):
    def apply(images, anns):
        for im in images:
            if im["id"] == 1:
                change(im["K"])
    edit(copy, apply)
    report = checks.check_dataset(str(copy))
    assert any(v.startswith("train image 1: ") and expected in v for v in report.violations["geometry"]), \
        report.violations["geometry"]


def test_cam_rotation_must_be_a_rotation(copy):
    def apply(images, anns):
        for im in images:
            if im["id"] == 1:
                im["cam_R_world_from_cam"][0] = [1.0, 1.0, 0.0]
    edit(copy, apply)
    assert any(v.startswith("train image 1: cam_R_world_from_cam is not orthonormal")
               for v in checks.check_dataset(str(copy)).violations["geometry"])


def test_a_crowd_annotation_and_unknown_keys_are_reported(copy):
    ann = first_ann(copy)
    edit_ann(copy, ann["id"], lambda a: a.update(iscrowd=1, note="hi", extra_mask={}))
    report = checks.check_dataset(str(copy))
    assert failing(report) == {"numbers", "annotation_keys"}, report.all_violations
    where = f"annotations/train.json image {ann['image_id']} annotation {ann['id']}"
    assert f"{where}: iscrowd is 1, not 0 (every annotation is one object, not a crowd; pycocotools scores a " \
           f"crowd differently)" in report.violations["numbers"]
    assert report.violations["annotation_keys"] == [
        f"{where}: unknown keys 'extra_mask', 'note' (not one Amodal Studio writes)"]


# ------------------------------------------- consistent edits (record and split file alike)

def _all_anns(root):
    """[(split, image)], [annotation] of every split file."""
    images, anns = [], []
    for split in ("train", "val"):
        with open(os.path.join(root, "annotations", f"{split}.json")) as fh:
            data = json.load(fh)
        images += [(split, im) for im in data["images"]]
        anns += data["annotations"]
    return images, anns


def _occluded_px(root, ann):
    return int(decode_rle(ann["occluded_mask"]).sum())


def consistent_edit(root, kind, image_id=None, reseal=True, min_occluded_px=5):
    """Plant one of the issue's consistent edits in an image (``image_id``, or the first that suits
    it); returns (split, {(image id, annotation id)} of the annotations whose geometry it breaks)."""
    images, anns = _all_anns(root)
    for split, im in images:
        i = im["id"]
        if image_id is not None and i != image_id:
            continue
        mine = [a for a in anns if a["image_id"] == i]
        if kind == "swap_masks" and len([a for a in mine if a["area"] < 400]) >= 2:
            a, b = [a for a in mine if a["area"] < 400][:2]

            def swap(images, anns):
                x, y = (next((n for n in anns if n["id"] == j), None) for j in (a["id"], b["id"]))
                if x is not None:
                    for key in MASK_KEYS:
                        x[key], y[key] = y[key], x[key]
            edit(root, swap, reseal)
            return split, {(i, a["id"]), (i, b["id"])}
        if kind == "t_cam_3cm" and mine:
            a = min(mine, key=lambda n: n["area"])
            edit_ann(root, a["id"], lambda n: n["pose"]["t_cam"].__setitem__(0, n["pose"]["t_cam"][0] + 0.03), reseal)
            return split, {(i, a["id"])}
        if kind == "K_times_1.05" and mine:
            def scale(images, anns):
                for im in images:
                    if im["id"] == i:
                        im["K"][0][0] *= 1.05
                        im["K"][1][1] *= 1.05
            edit(root, scale, reseal)
            return split, {(i, a["id"]) for a in mine}
        occluded = [a for a in mine if _occluded_px(root, a) >= min_occluded_px]
        if kind == "amodal_is_visible" and occluded:
            a = max(occluded, key=lambda n: _occluded_px(root, n))
            empty = encode_rle(np.zeros((im["height"], im["width"]), bool))
            edit_ann(root, a["id"], lambda n: n.update(
                segmentation=n["visible_mask"], area=n["visible_area"], bbox=n["visible_bbox"], occluded_mask=empty,
                occluded_area=0, occlude_rate=0.0, occluded_rate=0.0), reseal)
            return split, {(i, a["id"])}
    raise LookupError(f"no image of {root} suits the edit {kind}")


EDITS = ("swap_masks", "t_cam_3cm", "K_times_1.05", "amodal_is_visible")


@pytest.mark.parametrize("kind", EDITS)
def test_a_consistent_edit_fails_the_record_seal_and_the_reprojection(quick_dataset, copy, kind):
    """Each edit keeps every mask, area, box and file hash consistent; the record's seal names the
    edited record, and with the seal forged too the reprojection of every instance still finds it."""
    split, broken = consistent_edit(copy, kind, reseal=False)
    report = checks.check_dataset(str(copy))
    (image_id,) = {i for i, _ in broken}
    assert report.violations["record_hashes"] == [
        f"records/{split}/{image_id:06d}.json: edited since the run wrote it (its content no longer has the "
        f"record_sha256 it was written with); rerun the render command to render it again"]
    shutil.rmtree(copy)
    shutil.copytree(quick_dataset, copy, ignore=shutil.ignore_patterns("check"))
    split, broken = consistent_edit(copy, kind, reseal=True)
    report = checks.check_dataset(str(copy))
    assert "record_hashes" not in failing(report)
    named = {tuple(int(x) for x in v.split(":")[0].removeprefix(f"{split} image ").split(" annotation "))
             for v in report.violations["reprojection"]}
    assert named and (named == broken if kind != "K_times_1.05" else named <= broken), report.violations


def test_the_reprojection_draws_every_image_of_a_larger_dataset(copy):
    """24 images (the quick dataset's three, eight times over): an edit on image 15 of 24 is found."""
    view = checks.load_dataset(str(copy))
    base = [r for split in view.splits for r in view.records[split]]
    records = [json.loads(json.dumps(base[n % len(base)])) for n in range(24)]
    records[14]["annotations"][0]["pose"]["t_cam"][0] += 0.03
    for n, rec in enumerate(records):
        rec["image"]["id"] = n + 1
        for k, a in enumerate(rec["annotations"]):
            a.update(image_id=n + 1, id=(n + 1) * 1000 + k + 1)
    big = checks.DatasetView(root=str(copy), splits=("train",), split_files={"train": None},
                             records={"train": records})
    assert [v.split(":")[0] for v in checks.check_reprojection(big)] == [
        "train image 15 annotation 15001"]
    assert checks.check_reprojection(big, 0) == []


@pytest.mark.slow
def test_a_resume_renders_each_consistently_edited_image_again(tiny_dataset, tmp_path):
    """The four edits on four images, record and split file edited together (the t_cam one with
    a forged seal, found by the reprojection): the resume names each, renders those four again
    and ends byte-identical to the uninterrupted run."""
    from support import TINY, dataset_files, render_cli

    out = tmp_path / "edited"
    shutil.copytree(tiny_dataset, out)
    edited = {}  # kind -> (split, image id)
    for kind in ("amodal_is_visible", "swap_masks", "t_cam_3cm", "K_times_1.05"):
        for split, im in _all_anns(out)[0]:
            if all(im["id"] != i for _, i in edited.values()):
                try:
                    consistent_edit(out, kind, image_id=im["id"], reseal=kind == "t_cam_3cm", min_occluded_px=1)
                except LookupError:
                    continue
                edited[kind] = (split, im["id"])
                break
    assert len(edited) == 4, edited
    assert run_check(out, "--no-pictures").returncode == 1
    proc = render_cli(out, *TINY)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    for kind, (split, i) in edited.items():
        why = (f"fails a check ([reprojection] {split} image {i} annotation" if kind == "t_cam_3cm"
               else "was edited since the run wrote it (its content no longer has its record_sha256)")
        assert any(line.startswith(f"re-rendering {split} {i:06d}: records/{split}/{i:06d}.json {why}")
                   for line in lines), (kind, split, i, [x for x in lines if x.startswith("re-rendering")])
    assert "resuming: 1 of 5 images already done" in lines
    resumed, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(resumed) == sorted(whole) and [rel for rel in whole if resumed[rel] != whole[rel]] == []


@pytest.mark.parametrize("target, shown", [("bop", "camera.json, models/models_info.json"),
                                           ("yolo-seg", "data.yaml, labels/")])
def test_a_converted_folder_is_checked_as_its_format_not_called_a_broken_dataset(quick_dataset, tmp_path, target,
                                                                                  shown):
    """pipeline.check on what pipeline.convert wrote says which format it found and checks it against
    the converter's manifest (not exit 1 "split file missing", as if a dataset were broken); without
    the manifest it names the format it found, exit 2."""
    from pipeline.core.formats.convert_manifest import MANIFEST_NAME
    from pipeline.core.formats.convert_targets import convert_dataset

    out = tmp_path / target
    convert_dataset(str(quick_dataset), target, str(out))
    proc = run_check(out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith(f"converted folder {out}: found a {target} folder written by python -m "
                                  f"pipeline.convert; checking every file it wrote against {MANIFEST_NAME}\n")
    assert not (out / "check").exists()
    label = sorted(p for p in out.rglob("*") if p.is_file() and p.suffix in (".txt", ".json") and p.name != MANIFEST_NAME)[0]
    label.write_text(label.read_text() + " ")
    proc = run_check(out)
    assert proc.returncode == 1
    assert f"[converted_files] {label.relative_to(out)}: its bytes differ from those the converter wrote" in proc.stderr
    os.remove(out / MANIFEST_NAME)
    proc = run_check(out, "--no-pictures")
    assert (proc.returncode, proc.stdout) == (2, "")
    assert proc.stderr.startswith(f"error: {out}: not a dataset of this studio: found a {target} folder ({shown}")
    assert proc.stderr.endswith("); pipeline.check checks the folders pipeline/render.py writes (python -m "
                                "pipeline.convert writes the other formats from one)\n") and proc.stderr.count("\n") == 1


def test_a_folder_of_nothing_it_knows_is_bad_input(tmp_path):
    proc = run_check(tmp_path)
    assert proc.returncode == 2 and proc.stderr == (
        f"error: {tmp_path}: not a dataset of this studio: it holds none of config.toml, records, annotations, "
        f"fingerprint.json, shards; pipeline.check checks the folders pipeline/render.py writes (python -m pipeline.convert "
        f"writes the other formats from one)\n")
    assert os.listdir(tmp_path) == []
