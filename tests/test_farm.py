"""Sharded runs: pipeline.farm on a local Ray instance and pipeline.merge equal one unsharded run."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from support import ROOT, TINY, dataset_files, render_cli

pytestmark = [pytest.mark.blender]


def python_module(*args, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def farmed(tmp_path_factory):
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path_factory.mktemp("farm") / "farmed"
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(out), "--shards", "2",
                         "--num-cpus", "2", *TINY)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout


@pytest.mark.slow
def test_two_ray_shards_merge_to_the_unsharded_dataset(tiny_dataset, farmed):
    out, log = farmed
    assert "shard 1/2: 3/3 images" in log and "shard 2/2: 2/2 images" in log
    assert "shard 1/2: done" in log and "shard 2/2: done" in log
    # Each shard really rendered only its own images (ids 1, 3, 5 and 2, 4).
    for k, ids in ((1, {1, 3, 5}), (2, {2, 4})):
        records = {int(f[:6]) for _, _, fs in os.walk(out / "shards" / str(k) / "records") for f in fs}
        assert records == ids
    merged, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(merged) == sorted(whole)
    assert [rel for rel in whole if merged[rel] != whole[rel]] == []


@pytest.mark.slow
def test_merge_is_idempotent_and_refuses_conflicting_ids(farmed, tmp_path):
    out, _ = farmed
    shards = [str(out / "shards" / k) for k in ("1", "2")]
    again = python_module("pipeline.merge", str(out), *shards)
    assert again.returncode == 0, again.stderr
    assert "0 new images" in again.stdout

    # A shard from another run holding image 3 with other content must not be mixed in.
    other = tmp_path / "other"
    shutil.copytree(out / "shards" / "1", other)
    rec = other / "records" / "train" / "000003.json"
    data = json.loads(rec.read_text())
    data["annotations"][0]["area"] += 1
    rec.write_text(json.dumps(data))
    clash = python_module("pipeline.merge", str(tmp_path / "merged"), shards[1], str(other), shards[0])
    assert clash.returncode == 2
    assert "image id 3 is in more than one shard with different content" in clash.stderr
    assert not (tmp_path / "merged" / "records").exists()


@pytest.mark.slow
def test_merge_refuses_shards_of_different_settings_and_reports_gaps(farmed, tiny_dataset, tmp_path):
    out, _ = farmed
    other = tmp_path / "seed1"
    shutil.copytree(out / "shards" / "2", other)
    cfg = other / "config.toml"
    cfg.write_text(cfg.read_text().replace("seed = 0", "seed = 1"))
    mixed = python_module("pipeline.merge", str(tmp_path / "m1"), str(out / "shards" / "1"), str(other))
    assert mixed.returncode == 2
    assert "made with other settings" in mixed.stderr and "output.seed = 0 vs 1" in mixed.stderr
    assert not (tmp_path / "m1").exists()

    partial = python_module("pipeline.merge", str(tmp_path / "m2"), str(out / "shards" / "1"))
    assert partial.returncode == 1
    assert "2 of 5 planned images are missing (000002, 000004)" in partial.stderr
    ok = python_module("pipeline.merge", str(tmp_path / "m2"), str(out / "shards" / "2"))
    assert ok.returncode == 0, ok.stderr
    assert dataset_files(tmp_path / "m2") == dataset_files(tiny_dataset)


@pytest.mark.slow
def test_farm_retries_a_failing_shard_then_exits_1_without_merging(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    out = tmp_path / "failing"
    # Shard 2's folder holds another seed's dataset, so its renderer exits 2 every time.
    (out / "shards" / "2").mkdir(parents=True)
    (out / "shards" / "2" / "config.toml").write_text('[output]\nseed = 7\n')
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(out), "--shards", "2",
                         "--retries", "1", "--num-cpus", "2", *TINY)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "shard 2/2: failed (exit 2" in proc.stdout and "retry 1 of 1" in proc.stdout
    assert "error: shard 2/2 failed 2 times" in proc.stderr and "2.log" in proc.stderr
    assert "shard 1/2: done" in proc.stdout
    assert not (out / "records").exists() and not (out / "annotations").exists()


def test_farm_rejects_bad_input_before_starting_ray(tmp_path):
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(tmp_path / "x"),
                         "--shards", "0")
    assert proc.returncode == 2 and "--shards: expected at least 1, got 0" in proc.stderr
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(tmp_path / "x"),
                         "--shards", "2", "--set", "camera.width_px=-5")
    assert proc.returncode == 2 and "camera" in proc.stderr and "width_px" in proc.stderr
    assert not (tmp_path / "x").exists()
