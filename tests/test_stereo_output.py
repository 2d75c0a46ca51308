"""Active stereo in a rendered dataset: the RealSense profile's depth and IR pair are written,
named, hashed and checked, and the RGB, ideal depth and masks are byte for byte those of the
same preset without the sensor."""

import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

from support import render_cli

from pipeline.core.checks.checks import check_dataset

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # three tiny CLI renders (about a minute idle)

BASE = ["--num", "2", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "objects.count=[4,5]",
        "--set", "lighting.hdris=[]"]
STEREO = BASE + ["--set", "depth_sensor.kind=active_stereo", "--set", "depth_sensor.write_ir_pair=true"]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    pytest.importorskip("bpy")
    root = tmp_path_factory.mktemp("stereo")
    for name, args in (("stereo", STEREO), ("ideal", BASE), ("shard", STEREO + ["--shard", "2/2"])):
        run = render_cli(root / name, *args)
        assert run.returncode == 0, run.stderr[-3000:]
    return root / "stereo", root / "ideal", root / "shard"


def _records(root):
    return [json.load(open(os.path.join(root, "records", s, f)))
            for s in ("train", "val") for f in sorted(os.listdir(os.path.join(root, "records", s)))]


def test_stereo_depth_and_ir_pair_are_written_named_and_checked(datasets):
    stereo = datasets[0]
    for rec in _records(stereo):
        im = rec["image"]
        assert im["depth_sensor"]["kind"] == "active_stereo" and im["depth_sensor"]["profile"] == "realsense_d435"
        assert im["depth_sensor_file"] in im["sha256"]
        sensor = np.array(Image.open(stereo / im["depth_sensor_file"])).astype(float) * im["depth_scale_mm"] / 1000
        ideal = np.array(Image.open(stereo / im["depth_file"])).astype(float) * im["depth_scale_mm"] / 1000
        both = (sensor > 0) & (ideal > 0)
        assert both.mean() > 0.5 and np.median(np.abs(sensor[both] - ideal[both])) < 0.01
        assert not np.array_equal(sensor, ideal)
        assert im["ir_files"] == [im["depth_file"].replace("depth/", "ir/", 1).replace(".png", f"_{s}.png")
                                  for s in ("left", "right")]
        pair = [np.array(Image.open(stereo / rel)) for rel in im["ir_files"]]
        assert all(rel in im["sha256"] for rel in im["ir_files"])
        assert pair[0].dtype == np.uint8 and pair[0].ndim == 2 and pair[0].shape == pair[1].shape
        assert not np.array_equal(pair[0], pair[1])  # two viewpoints
        K = np.array(im["ir_K"])
        assert K.shape == (3, 3) and 0 < K[0, 2] < pair[0].shape[1] + 200 and im["ir_baseline_m"] == 0.05
    report = check_dataset(str(stereo), 0)
    assert report.ok, report.all_violations


def test_rgb_ideal_depth_and_masks_do_not_change_with_the_sensor(datasets):
    stereo, ideal, _ = datasets
    for a, b in zip(_records(stereo), _records(ideal)):
        for key in ("file_name", "depth_file"):
            assert (stereo / a["image"][key]).read_bytes() == (ideal / b["image"][key]).read_bytes()
        assert a["annotations"] == b["annotations"]  # masks (RLE), boxes, poses, occlusion


def test_the_checker_catches_a_damaged_or_missing_ir_image(datasets, tmp_path):
    stereo = datasets[0]
    dst = tmp_path / "damaged"
    shutil.copytree(stereo, dst)
    rec = _records(dst)[0]["image"]
    left, right = rec["ir_files"]
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(dst / left)
    os.remove(dst / right)
    found = check_dataset(str(dst), 0).all_violations
    assert any(f"{left}: is a RGB image, expected an 8-bit grey IR image" in v for v in found), found
    assert any(f"IR image {right} is missing" in v for v in found), found
    assert any(left in v and "bytes differ" in v for v in found), found


def test_a_shard_renders_the_same_sensor_depth_and_ir_pair(datasets):
    # The shard's process renders the val image first; the whole run rendered it after the train image.
    stereo, _, shard = datasets
    (rec,) = [json.load(open(shard / "records" / "val" / f)) for f in os.listdir(shard / "records" / "val")]
    im = rec["image"]
    for rel in [im["depth_sensor_file"], *im["ir_files"]]:
        assert (shard / rel).read_bytes() == (stereo / rel).read_bytes(), rel
