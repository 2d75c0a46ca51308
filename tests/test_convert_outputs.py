"""Where a conversion writes, and what it leaves for the checker (issues 35 and 36).

Copies by default and hard links on request, with a manifest that ``check_converted`` (which
``pipeline.check`` runs on a converted folder) compares; a read-only, symlinked or mounted
``--out``; and ``--depth sensor`` for BOP.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from pipeline.core.formats.convert_manifest import MANIFEST_NAME, check_converted, converted_target
from pipeline.core.formats.convert_targets import BadInput, convert_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.convert", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def test_copies_by_default_links_on_request_and_the_checker_sees_an_edit(quick_dataset, tmp_path):
    data = tmp_path / "dataset"
    shutil.copytree(quick_dataset, data)
    copied = tmp_path / "copied"
    convert_dataset(str(data), "yolo-seg", str(copied))
    img = copied / "images" / "val" / "000003.png"
    src = data / "images" / "val" / "000003.png"
    assert not os.path.samefile(img, src) and os.stat(img).st_nlink == 1
    assert check_converted(str(copied)) == [] and converted_target(str(copied)) == "yolo-seg"
    manifest = json.loads((copied / MANIFEST_NAME).read_text())
    written = {p.relative_to(copied).as_posix() for p in copied.rglob("*") if p.is_file()} - {MANIFEST_NAME}
    assert set(manifest["sha256"]) == written, "every file the converter wrote is hashed"

    with Image.open(img) as pic:  # a user's in-place augmentation of the copy
        flipped = pic.transpose(Image.FLIP_LEFT_RIGHT)
    flipped.save(img)
    assert src.read_bytes() != img.read_bytes(), "the dataset's file is untouched"
    (copied / "labels" / "train" / "000001.txt").unlink()
    found = check_converted(str(copied))
    assert any(v.startswith("images/val/000003.png: its bytes differ") and "hard link" not in v for v in found)
    assert any(v.startswith("labels/train/000001.txt: is missing") for v in found), found

    linked = tmp_path / "linked"
    convert_dataset(str(data), "bop", str(linked), images="link")
    depth = linked / "test" / "000000" / "depth" / "000000.png"
    assert os.path.samefile(depth, data / "depth" / "val" / "000003.png"), "--link: hard links"
    assert check_converted(str(linked)) == []
    arr = np.array(Image.open(depth))
    Image.fromarray(arr // 2).save(depth)  # edited in place through the link
    found = check_converted(str(linked))
    assert found == ["test/000000/depth/000000.png: its bytes differ from those the converter wrote (a hard link: "
                     "the dataset's own file changed with it)"], found
    assert check_converted(str(tmp_path)) == [f"{tmp_path}: no {MANIFEST_NAME} (not written by python -m "
                                              f"pipeline.convert, or it was removed)"]


def test_read_only_out_is_bad_input(quick_dataset, tmp_path):
    """A read-only --out (here a read-only bind of an empty folder, which root cannot write
    either) is exit 2 naming it, as for render, before any work."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "--bind", "-o", "ro", str(ro), str(ro)], capture_output=True).returncode != 0:
        if os.geteuid() == 0:
            pytest.skip("cannot bind-mount here")
        ro.chmod(0o555)
    try:
        for out in (ro, ro / "inside"):
            proc = cli(quick_dataset, "--to", "kins", "--out", out)
            assert proc.returncode == 2 and proc.stderr.startswith(f"error: --out {out}"), proc.stderr
            assert "cannot write" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)
        ro.chmod(0o755)


def test_mount_point_out_is_filled_in_place(quick_dataset, tmp_path):
    """An empty mount point cannot be renamed over: the folder is built inside it and moved
    into place, so the conversion ends well (and --force replaces what it held)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        proc = cli(quick_dataset, "--to", "bop", "--out", mnt)
        assert proc.returncode == 0, proc.stderr
        assert os.path.ismount(mnt) and (mnt / "test_targets_bop19.json").is_file()
        assert not [n for n in os.listdir(mnt) if n.startswith(".")], "no hidden folder left"
        assert check_converted(str(mnt)) == []
        proc = cli(quick_dataset, "--to", "kins", "--out", mnt, "--force")
        assert proc.returncode == 0, proc.stderr
        assert sorted(os.listdir(mnt)) == [MANIFEST_NAME, "testing", "training", "update_test_2020.json",
                                           "update_train_2020.json"]
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_symlinked_out_is_written_through(quick_dataset, tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    done = convert_dataset(str(quick_dataset), "kins", str(link))
    assert link.is_symlink() and os.readlink(link) == str(real), "the link stays a link"
    assert done.out == str(real) and (real / "update_train_2020.json").is_file()
    convert_dataset(str(quick_dataset), "yolo-seg", str(link), force=True)
    assert link.is_symlink() and (real / "data.yaml").is_file() and not (real / "update_train_2020.json").exists()
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(BadInput, match="is a symbolic link to .*nowhere, which is not a folder"):
        convert_dataset(str(quick_dataset), "kins", str(dangling))
    assert dangling.is_symlink() and not (tmp_path / "nowhere").exists()


def test_bop_depth_sensor(quick_dataset, tmp_path):
    """--depth sensor takes each record's depth_sensor_file (issue 34's contract). The renderer's
    sensor depth has not landed, so the records are extended here with a sensor image of their
    own (the ideal depth with a hole); a dataset without it is exit 2 naming the flag."""
    data = tmp_path / "dataset"
    shutil.copytree(quick_dataset, data)
    for split in ("train", "val"):
        split_file = data / "annotations" / f"{split}.json"
        doc = json.loads(split_file.read_text())
        for im in doc["images"]:
            depth = np.array(Image.open(data / im["depth_file"]))
            depth[: depth.shape[0] // 2] = 0  # invalid, as a sensor reports it
            rel = im["depth_file"].replace("depth/", "depth_sensor/")
            (data / rel).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(depth).save(data / rel)
            im["depth_sensor_file"] = rel
            record = data / "records" / split / f"{os.path.basename(rel)[:-4]}.json"
            rec = json.loads(record.read_text())
            rec["image"]["depth_sensor_file"] = rel
            record.write_text(json.dumps(rec))
        split_file.write_text(json.dumps(doc))
    out = tmp_path / "bop"
    convert_dataset(str(data), "bop", str(out), depth="sensor")
    mapping = json.loads((out / "source_map.json").read_text())
    assert mapping["depth"] == "sensor"
    where = mapping["scenes"]["test/000000"]["0"]
    sensor = np.array(Image.open(out / "test" / "000000" / "depth" / "000000.png"))
    assert (sensor[: sensor.shape[0] // 2] == 0).all() and sensor.any()
    doc = json.loads((data / "annotations" / "val.json").read_text())
    im = next(i for i in doc["images"] if i["id"] == where["image_id"])
    assert np.array_equal(sensor, np.array(Image.open(data / im["depth_sensor_file"])))
    info = json.loads((out / "test" / "000000" / "scene_gt_info.json").read_text())["0"]
    assert any(i["px_count_valid"] < i["px_count_all"] for i in info), "px_count_valid counts the sensor's valid depth"
    proc = cli(quick_dataset, "--to", "bop", "--out", tmp_path / "x", "--depth", "sensor")
    assert proc.returncode == 2 and "--depth sensor" in proc.stderr and "depth_sensor_file" in proc.stderr
    assert not (tmp_path / "x").exists()


def test_bop_refuses_distorted_images(quick_dataset, tmp_path):
    """BOP's camera is pinhole (no distortion field; the toolkit renders pinhole): a dataset whose
    pixels carry lens distortion is refused naming the setting that writes them undistorted."""
    data = tmp_path / "dataset"
    shutil.copytree(quick_dataset, data)
    split_file = data / "annotations" / "val.json"
    doc = json.loads(split_file.read_text())
    doc["images"][0].update(dist_coeffs=[-0.2, 0.05, 0.0, 0.0, 0.0], distortion_applied=True)
    split_file.write_text(json.dumps(doc))
    with pytest.raises(BadInput, match=r'distortion.*camera.distortion = "undistorted"'):
        convert_dataset(str(data), "bop", str(tmp_path / "bop"))
    assert not (tmp_path / "bop").exists()
    doc["images"][0]["distortion_applied"] = False  # undistorted pixels: pinhole K is right
    split_file.write_text(json.dumps(doc))
    convert_dataset(str(data), "bop", str(tmp_path / "bop"))


def test_bop_split_folders_and_rgb_format_are_choosable(quick_dataset, tmp_path):
    """--bop-split / --bop-rgb: the split folders and image format a user asks for; without a test
    split there is no targets file, and a warning says what the toolkit's scripts will miss."""
    out = tmp_path / "amodal"
    done = convert_dataset(str(quick_dataset), "bop", str(out), bop_splits={"val": "val_pbr"}, bop_rgb="png")
    assert {"train_pbr", "val_pbr"} <= set(os.listdir(out)) and not (out / "test").exists()
    rgb = sorted(out.glob("*_pbr/*/rgb/*"))
    assert rgb and all(p.suffix == ".png" for p in rgb)
    assert (rgb[0]).read_bytes() in {p.read_bytes() for p in (quick_dataset / "images").rglob("*.png")}
    assert not (out / "test_targets_bop19.json").exists()
    assert any("no split was written to test/" in w and "test_targets_bop19.json" in w for w in done.warnings)
    coco = json.loads((out / "val_pbr" / "000000" / "scene_gt_coco.json").read_text())
    assert all(im["file_name"].endswith(".png") for im in coco["images"])
    done = convert_dataset(str(quick_dataset), "bop", str(tmp_path / "my-set"), bop_rgb="jpg")
    assert all(p.suffix == ".jpg" for p in (tmp_path / "my-set").glob("*/*/rgb/*"))
    assert any("parses result file names on '_' and '-'" in w for w in done.warnings), done.warnings
