"""Crash safety: a run killed with SIGKILL and rerun equals an uninterrupted run."""

import os
import shutil
import signal
import subprocess
import sys

import pytest

from support import ROOT, TINY, dataset_files, render_cli

pytestmark = [pytest.mark.blender]


@pytest.mark.slow
def test_sigkilled_run_resumes_to_the_uninterrupted_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset",
           os.path.join(ROOT, "presets", "quick.toml"), "--out", str(out), *TINY]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:  # the first finished image: the second is in flight
            if line.startswith("[1/5]"):
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    done = [f for _, _, files in os.walk(out / "records") for f in files if f.endswith(".json")]
    assert 1 <= len(done) < 5, f"the kill did not land mid-run: {len(done)} records"
    assert not (out / "annotations").exists()
    # What a kill inside atomic_write leaves: a temporary beside the file it was writing.
    (out / "images" / "train" / ".tmp-half-written").write_bytes(b"\x89PNG half")

    rerun = render_cli(out, *TINY)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    assert f"resuming: {len(done)} of 5 images already done" in rerun.stdout
    assert not [f for _, _, files in os.walk(out) for f in files if f.startswith(".tmp-")]
    resumed, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(resumed) == sorted(whole)
    assert [rel for rel in whole if resumed[rel] != whole[rel]] == []


@pytest.mark.slow
@pytest.mark.parametrize("args, named", [
    (["--seed", "1"], "output.seed = 0 there, 1 here"),
    (["--set", "camera.width_px=96"], "camera.width_px = 64 there, 96 here"),
    (["--preset", os.path.join(ROOT, "presets", "default.toml")], "render.samples = 4 there, 64 here"),
])
def test_run_refuses_a_folder_made_from_another_preset_or_seed(tiny_dataset, args, named):
    before = {p: os.stat(os.path.join(d, p)).st_mtime_ns for d, _, fs in os.walk(tiny_dataset) for p in fs}
    proc = render_cli(tiny_dataset, *TINY, *args)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "holds a dataset made with another preset or seed" in proc.stderr
    assert named in proc.stderr and str(tiny_dataset) in proc.stderr
    after = {p: os.stat(os.path.join(d, p)).st_mtime_ns for d, _, fs in os.walk(tiny_dataset) for p in fs}
    assert after == before, "the refused run wrote into the folder"


@pytest.mark.slow
def test_shards_and_a_rerun_fill_one_folder_to_the_whole_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "sharded"
    for part in ("1/2", "2/2"):
        proc = render_cli(out, *TINY, "--shard", part)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    whole = render_cli(out, *TINY)
    assert whole.returncode == 0, whole.stderr[-2000:]
    assert "resuming: 5 of 5 images already done" in whole.stdout
    assert dataset_files(out) == dataset_files(tiny_dataset)


def test_run_refuses_a_count_that_renumbers_rendered_images(tiny_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    before = dataset_files(out)
    args = [a for a in TINY if a not in ("--num", "5")]
    proc = render_cli(out, *args, "--num", "7")  # 5 train + 2 val: val image 4 would become train 4
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "holds images numbered for 3 train + 2 val" in proc.stderr
    assert "would renumber its val image 000004" in proc.stderr and "--num 5" in proc.stderr
    assert dataset_files(out) == before
