"""An occlusion target in real runs: one deterministic dataset (shards merged and a SIGKILLed
run resumed equal the uninterrupted run), the cheap mask pass counts what the rendered image
annotates, and a target out of reach is refused before any photoreal render."""

import json
import os
import signal
import subprocess
import sys

import pytest

from support import ROOT, dataset_files, render_cli, render_killed_after

pytestmark = [pytest.mark.blender]

# Three 64x48 images in groups of 2 drops, 2 candidates each, calibrated on 4 drops; the
# tolerance lets the tiny scene (few objects, little occlusion) miss without failing.
TARGETED = ["--num", "3", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "objects.count=[4,6]",
            "--set", "lighting.hdris=[]", "--set", "occlusion.target=[60,25,15]", "--set", "occlusion.calibration_drops=4",
            "--set", "occlusion.group=2", "--set", "occlusion.candidates=2", "--set", "occlusion.tolerance=100"]


def python_module(*args, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def targeted(tmp_path_factory):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path_factory.mktemp("targeted") / "dataset"
    proc = render_cli(out, *TARGETED)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out, proc.stdout


def _records(root):
    return {f: json.load(open(os.path.join(d, f))) for d, _, fs in os.walk(os.path.join(root, "records")) for f in fs}


def test_each_image_records_its_choice_and_the_mask_pass_counts_what_it_annotates(targeted):
    out, log = targeted
    assert "occlusion: calibrated on 4 mask-only drops" in log and "occlusion: group 2: 1 drops x 2" in log
    assert "  low    target  60.00 %  reached" in log  # the run's own target / reached / difference lines
    from pipeline.core.targets.occlusion_target import bin_counts

    for rec in _records(out).values():
        occ = rec["image"]["occlusion"]
        assert occ["group"] == (rec["image"]["id"] + 1) // 2 and len(occ["candidates"]) == 2
        kept = bin_counts([a["occlude_rate"] for a in rec["annotations"]]).tolist()
        assert occ["candidates"][occ["candidate"]] == kept  # the cheap pass judged the image that was rendered
        assert sum(occ["candidates"][0]) == occ["untargeted"]["instances"]
    check = python_module("pipeline.check", str(out), "--no-pictures", "--reproject-images", "0")
    assert check.returncode == 0, check.stdout[-2000:] + check.stderr[-2000:]
    assert "occlusion target (config.toml occlusion.target)" in check.stdout
    assert "targeted against untargeted" in check.stdout and "instances per image" in check.stdout


@pytest.mark.slow
def test_shards_merged_equal_the_unsharded_targeted_run(targeted, tmp_path):
    out, _ = targeted
    for k in (1, 2):
        proc = render_cli(tmp_path / str(k), *TARGETED, "--shard", f"{k}/2")
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    # Shard 1 holds group 1 (images 1 and 2), shard 2 group 2 (image 3).
    assert sorted(_records(tmp_path / "1")) == ["000001.json", "000002.json"]
    merged = python_module("pipeline.merge", str(tmp_path / "merged"), str(tmp_path / "1"), str(tmp_path / "2"))
    assert merged.returncode == 0, merged.stdout[-2000:] + merged.stderr[-2000:]
    got, whole = dataset_files(tmp_path / "merged"), dataset_files(out)
    assert sorted(got) == sorted(whole)
    assert [rel for rel in whole if got[rel] != whole[rel]] == []


@pytest.mark.slow
def test_a_sigkilled_targeted_run_resumes_to_the_uninterrupted_dataset(targeted, tmp_path):
    out, _ = targeted
    killed = tmp_path / "killed"
    # Image 1 is written; image 2, of the same group, is in flight.
    assert render_killed_after(killed, "[1/3]", *TARGETED) == -signal.SIGKILL
    rerun = render_cli(killed, *TARGETED)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    assert "is this preset's; reusing it" in rerun.stdout  # the calibration is read back, not rendered again
    got, whole = dataset_files(killed), dataset_files(out)
    assert sorted(got) == sorted(whole)
    assert [rel for rel in whole if got[rel] != whole[rel]] == []


def test_a_target_out_of_reach_is_refused_before_anything_is_written(tmp_path):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path / "refused"
    args = [a.replace("occlusion.target=[60,25,15]", "occlusion.target=[0,0,100]").replace(
        "occlusion.tolerance=100", "occlusion.tolerance=3") for a in TARGETED]
    proc = render_cli(out, *args)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "occlusion.target 0.0 / 0.0 / 100.0 % is out of reach" in errors[0]
    assert "the closest it measured is" in errors[0] and "objects.count" in errors[0]
    assert not out.exists()


def test_occlusion_like_sets_the_target_and_refuses_a_second_one(targeted, tmp_path):
    out, _ = targeted
    from pipeline.cli import build_parser, resolve_config
    from pipeline.core.config.config import ConfigError
    from pipeline.core.targets.occlusion_like import distribution_from_file

    args = ["--preset", os.path.join(ROOT, "presets", "quick.toml"), "--out", str(tmp_path / "x")]
    cfg = resolve_config(build_parser().parse_args([*args, "--occlusion-like", str(out)]))
    assert cfg.occlusion.target == pytest.approx(distribution_from_file(str(out)).shares, abs=1e-6)
    assert cfg.occlusion.like == os.path.abspath(out)
    with pytest.raises(ConfigError, match="--occlusion-like .*already gives occlusion.target"):
        resolve_config(build_parser().parse_args([*args, "--occlusion-like", str(out),
                                                  "--set", "occlusion.target=[50,30,20]"]))


def test_the_checker_flags_a_dataset_that_misses_its_target(targeted, tmp_path):
    import shutil

    out, _ = targeted
    copy = tmp_path / "strict"
    shutil.copytree(out, copy)
    config = copy / "config.toml"
    config.write_text(config.read_text().replace("tolerance = 100.0", "tolerance = 0.0"))
    check = python_module("pipeline.check", str(copy), "--no-pictures", "--reproject-images", "0")
    assert check.returncode == 0, check.stdout[-2000:] + check.stderr[-2000:]  # the data itself is sound
    assert "MISSED: occlusion.target is off by" in check.stdout and "occlusion.tolerance 0" in check.stdout
