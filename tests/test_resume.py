"""Crash safety: a run killed with SIGKILL and rerun equals an uninterrupted run."""

import os
import shutil
import signal
import subprocess
import sys

import pytest

from support import ROOT, TINY, dataset_files, error_lines, render_cli, render_killed_after

pytestmark = [pytest.mark.blender]


@pytest.mark.slow
def test_sigkilled_run_resumes_to_the_uninterrupted_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "killed"
    # Killed after the first finished image: the second is in flight.
    assert render_killed_after(out, "[1/5]", *TINY) == -signal.SIGKILL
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
    assert "Amodal Studio:" not in proc.stdout, "the refused run announced the run it refuses"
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


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _check(root):
    return subprocess.run([sys.executable, "-m", "pipeline.check", str(root), "--no-pictures"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_a_resume_verifies_finished_images_and_restores_damaged_files(tiny_dataset, tmp_path):
    """The issue's damage (a truncated PNG, a deleted depth file, a deleted mesh) and a hostile
    record edit that keeps every hash valid: each is named, repaired, and the folder equals the
    uninterrupted run's."""
    import json

    out = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, out)
    _truncate(out / "images" / "train" / "000002.png")
    os.remove(out / "depth" / "val" / "000004.png")
    record = json.loads((out / "records" / "train" / "000001.json").read_text())
    shared = sorted({a["mesh_file"] for a in record["annotations"]})[0]
    os.remove(out / shared)
    flipped = sorted((out / "meshes").glob("*.ply"))[-1]
    data = bytearray(flipped.read_bytes())
    data[-9] ^= 0x55
    flipped.write_bytes(bytes(data))
    val = out / "records" / "val" / "000005.json"
    edited = json.loads(val.read_text())
    edited["annotations"][0]["area"] += 1  # no file hash covers the record: its own seal does
    val.write_text(json.dumps(edited))
    assert _check(out).returncode == 1

    rerun = render_cli(out, *TINY)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    lines = rerun.stdout.splitlines()
    assert "re-rendering train 000002: images/train/000002.png does not match its sha256" in lines
    assert "re-rendering val 000004: depth/val/000004.png is missing" in lines
    assert any(line.startswith(f"rewriting {shared}: it is missing (listed by ") for line in lines), rerun.stdout
    assert any(line.startswith(f"rewriting meshes/{flipped.name}: it does not match its sha256") for line in lines)
    assert ("re-rendering val 000005: records/val/000005.json was edited since the run wrote it (its content no "
            "longer has its record_sha256)") in lines, rerun.stdout
    assert "resuming: 2 of 5 images already done" in lines
    assert sum(line.startswith("[") for line in lines) == 3, "only the damaged images are rendered again"
    resumed, whole = dataset_files(out), dataset_files(tiny_dataset)
    assert sorted(resumed) == sorted(whole)
    assert [rel for rel in whole if resumed[rel] != whole[rel]] == []
    assert _check(out).returncode == 0


@pytest.mark.blender
def test_a_resume_refuses_damage_it_cannot_repair_naming_it(tiny_dataset, tmp_path):
    """Shard 1/2 resumed in a folder that also holds shard 2's images: a damaged image of the
    other shard is not this run's to render, so the run exits 2 naming it, never 0."""
    out = tmp_path / "shared"
    shutil.copytree(tiny_dataset, out)
    _truncate(out / "images" / "train" / "000002.png")  # image 2 is shard 2/2's
    proc = render_cli(out, *TINY, "--shard", "1/2")
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    errors = error_lines(proc.stderr)
    assert len(errors) == 1 and "Traceback" not in proc.stderr
    assert "the resumed dataset fails pipeline.check" in errors[0] and "images/train/000002.png" in errors[0]
    assert "resuming: 3 of 3 images already done" in proc.stdout
