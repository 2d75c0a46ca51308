"""The ToF sensor's depth in a rendered dataset: written beside depth/, named in the record, hashed,
checked by pipeline.check (and damage to it caught), identical across shards and a resume."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from support import ROOT, dataset_files, render_cli

from pipeline.core.checks.checks import check_dataset

TOF = ["--num", "2", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "objects.count=[4,5]",
       "--set", "lighting.hdris=[]", "--set", "depth_sensor.kind=tof"]


@pytest.fixture(scope="module")
def tof_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("tof") / "data"
    run = render_cli(out, *TOF)
    assert run.returncode == 0, run.stderr
    return out


def _records(root):
    return [json.load(open(os.path.join(root, "records", s, f)))
            for s in ("train", "val") if os.path.isdir(os.path.join(root, "records", s))
            for f in sorted(os.listdir(os.path.join(root, "records", s)))]


def test_sensor_depth_is_written_registered_and_named(tof_dataset):
    for rec in _records(tof_dataset):
        im = rec["image"]
        assert im["depth_sensor_file"] == im["depth_file"].replace("depth/", "depth_sensor/", 1)
        assert im["depth_sensor"]["kind"] == "tof" and im["depth_sensor"]["profile"] == "azure_kinect_nfov_unbinned"
        assert im["depth_sensor"]["profile_numbers"]["width_px"] == 640
        assert im["depth_sensor_file"] in im["sha256"]
        with Image.open(tof_dataset / im["depth_sensor_file"]) as pic:
            assert pic.mode.startswith("I;16") and pic.size == (im["width"], im["height"])
            sensor = np.array(pic).astype(float) * im["depth_scale_mm"] / 1000
        ideal = np.array(Image.open(tof_dataset / im["depth_file"])).astype(float) * im["depth_scale_mm"] / 1000
        both = (sensor > 0) & (ideal > 0)
        assert both.mean() > 0.3 and np.median(np.abs(sensor[both] - ideal[both])) < 0.01
        assert not np.array_equal(sensor, ideal)  # a sensor, not the ideal depth again
    report = check_dataset(str(tof_dataset), 0)
    assert report.ok, report.all_violations


def _damaged(src, tmp_path, name, damage):
    dst = tmp_path / name
    shutil.copytree(src, dst)
    rel = _records(dst)[0]["image"]["depth_sensor_file"]
    damage(dst / rel, dst)
    return check_dataset(str(dst), 0).violations["depth_sensor"]


def test_the_checker_catches_a_damaged_sensor_image(tof_dataset, tmp_path):
    def shifted(path, _):  # another view's depth, or another unit: 5 cm off everywhere
        a = np.array(Image.open(path)).astype(np.int64)
        Image.fromarray(np.where(a > 0, a + 500, 0).astype(np.uint16)).save(path)

    def blank(path, _):
        Image.fromarray(np.zeros((48, 64), np.uint16)).save(path)

    def small(path, _):
        Image.fromarray(np.ones((24, 32), np.uint16)).save(path)

    def eight_bit(path, _):
        Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(path)

    def missing(path, _):
        os.remove(path)

    for name, damage, expected in (("shifted", shifted, "more than 20 mm: not the same view"), ("blank", blank, "% of its pixels"),
                                   ("small", small, "is 32x24 px"), ("rgb", eight_bit, "expected a 16-bit"),
                                   ("missing", missing, "is missing")):
        found = _damaged(tof_dataset, tmp_path, name, damage)
        assert any(expected in v for v in found), (name, found)


def test_a_record_without_its_sensor_file_is_a_violation(tof_dataset, tmp_path):
    dst = tmp_path / "unnamed"
    shutil.copytree(tof_dataset, dst)
    for path, images in ((dst / "records" / "train" / "000001.json", lambda d: [d["image"]]),
                         (dst / "annotations" / "train.json", lambda d: d["images"])):
        data = json.load(open(path))
        for im in images(data):
            del im["depth_sensor_file"]
        path.write_text(json.dumps(data))
    found = check_dataset(str(dst), 0).violations["depth_sensor"]
    assert any("no depth_sensor_file although the preset's depth_sensor.kind is 'tof'" in v for v in found)


@pytest.mark.slow
def test_shards_merged_equal_the_unsharded_sensor_depth(tof_dataset, tmp_path):
    for k in (1, 2):
        run = render_cli(tmp_path / f"s{k}", *TOF, "--shard", f"{k}/2")
        assert run.returncode == 0, run.stderr
    merge = subprocess.run([sys.executable, "-m", "pipeline.merge", str(tmp_path / "merged"), str(tmp_path / "s1"),
                            str(tmp_path / "s2")], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert merge.returncode == 0, merge.stderr
    whole, merged = dataset_files(tof_dataset), dataset_files(tmp_path / "merged")
    sensor = sorted(k for k in whole if k.startswith("depth_sensor"))
    assert len(sensor) == 2 and all(whole[k] == merged[k] for k in sensor)  # same seed, same sensor depth


@pytest.mark.slow
def test_a_resumed_run_rewrites_a_damaged_sensor_image_identically(tof_dataset, tmp_path):
    dst = tmp_path / "resume"
    shutil.copytree(tof_dataset, dst)
    rel = _records(dst)[0]["image"]["depth_sensor_file"]
    before = (dst / rel).read_bytes()
    (dst / rel).write_bytes(before[:100])  # a torn file
    run = render_cli(dst, *TOF)
    assert run.returncode == 0, run.stderr
    assert f"{rel} does not match its sha256" in run.stdout
    assert (dst / rel).read_bytes() == before


@pytest.mark.slow
def test_through_a_calibrated_lens_the_sensor_depth_is_remapped_like_the_ideal_depth(tmp_path):
    out = tmp_path / "cal"
    run = render_cli(out, "--num", "1", "--set", "render.samples=4", "--set", "render.denoise=false",
                     "--set", "objects.count=[4,5]", "--set", "lighting.hdris=[]", "--set", "depth_sensor.kind=tof",
                     preset="presets/calibrated.toml")
    assert run.returncode == 0, run.stderr
    (rec,) = _records(out)
    im = rec["image"]
    assert im["distortion_applied"] is True
    sensor = np.array(Image.open(out / im["depth_sensor_file"])).astype(float)
    ideal = np.array(Image.open(out / im["depth_file"])).astype(float)
    both = (sensor > 0) & (ideal > 0)
    assert both.mean() > 0.3 and np.median(np.abs(sensor[both] - ideal[both])) * im["depth_scale_mm"] < 5.0
    assert ((sensor > 0) & (ideal == 0)).mean() < 0.005  # no sensor depth where the lens shows nothing
    report = check_dataset(str(out), 0)
    assert report.ok, report.all_violations


def test_the_sensor_sees_through_clear_bottles_to_what_lies_behind(bpy_module):
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_view
    from pipeline.generate import load_libraries, render_scene

    cfg = load_preset(os.path.join(ROOT, "presets", "quick.toml")).replace(
        camera={"width_px": 96, "height_px": 72}, objects={"count": [4, 4], "families": ["bottle"]},
        lighting={"hdris": []}, depth_sensor={"kind": "tof"}, output={"num_train": 6, "num_val": 0})
    libraries = load_libraries(cfg)

    def clear(spec):
        return [o.pass_index for o in spec.objects if o.material.transmission > 0 and not o.material.filled]
    job = next(j for j in plan_images(cfg) if clear(sample_view(cfg, libraries[j.split], j)))
    result = render_scene(cfg, libraries, job, bpy_module.context.scene)
    ideal, sensor, ids = result.passes.depth, result.passes.sensor_depth, result.passes.instance_ids
    on_clear = np.isin(ids, clear(result.spec)) & (sensor > 0)
    assert on_clear.sum() >= 20
    # The clear wall returns little, the floor behind it most: where the wall is clear (not under the
    # label or cap) the sensor reads deeper than the bottle, by more than 1 cm.
    deeper = sensor - ideal > 0.01
    opaque = (ids == 0) & (sensor > 0)  # the bin: only multipath in its corners reads it deeper
    assert deeper[on_clear].mean() > max(0.25, 2 * deeper[opaque].mean())
    assert abs(np.median(sensor[opaque] - ideal[opaque])) < 0.005
