"""An occlusion target in real runs: one deterministic dataset (shards merged, a SIGKILLed run
resumed, the farm's and the experiment's render equal the uninterrupted run; the kept drop's
photoreal render from its judged settle equals one after a second simulation), the cheap mask
pass counts what the rendered image annotates, a target out of reach is refused before any
photoreal render, and a whole run short of its target exits 1, as the checker does (MISSED),
which also shows what the choice changed besides occlusion."""

import json
import os
import signal
import subprocess
import sys

import pytest

from support import ROOT, dataset_files, error_lines, render_cli, render_killed_after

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


def _stricter(folder) -> None:
    """Make ``folder`` a dataset rendered with tolerance 0 that missed its target (a real run with
    it is refused before rendering): its config.toml and its run's sealed occlusion.json alike,
    or the checker names the edit (tests/test_occlusion_calibration_file.py)."""
    from pipeline.core.targets.occlusion_calibration import CALIBRATION_DIGEST, write_calibration

    config = folder / "config.toml"
    config.write_text(config.read_text().replace("tolerance = 100.0", "tolerance = 0.0"))
    data = json.loads((folder / "occlusion.json").read_text())
    data["config"]["occlusion"]["tolerance"] = 0.0
    write_calibration(str(folder), {k: v for k, v in data.items() if k != CALIBRATION_DIGEST})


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
    assert "occlusion over 13 instances (the dataset):" in merged.stdout  # the merged dataset is judged as a run's
    # A shard alone misses a strict target without failing the check: the whole dataset is what counts.
    import shutil

    strict = tmp_path / "strict"
    shutil.copytree(tmp_path / "1", strict)
    _stricter(strict)
    part = python_module("pipeline.check", str(strict), "--no-pictures", "--reproject-images", "0")
    assert part.returncode == 0, part.stdout[-2000:] + part.stderr[-2000:]
    assert "MISSED" not in part.stdout and "over the 2 of 3 planned images this folder holds" in part.stdout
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
    errors = error_lines(proc.stderr)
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
    _stricter(copy)
    check = python_module("pipeline.check", str(copy), "--no-pictures", "--reproject-images", "0")
    assert check.returncode == 1, check.stdout[-2000:] + check.stderr[-2000:]
    assert "MISSED: occlusion.target is off by" in check.stdout and "occlusion.tolerance 0" in check.stdout
    assert "no violations in the data, but it misses its occlusion.target" in check.stdout  # the data is sound


# A drop with two views, dropped in two waves over the middle of the bin, stopped by the frame
# limit before it settles, one object thrown out of the bin: the state a kept candidate's
# photoreal render takes over from its judging.
SETTLED = ["--num", "4", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "objects.count=[8,10]",
           "--set", "lighting.hdris=[]", "--set", "occlusion.target=[60,25,15]", "--set", "occlusion.calibration_drops=4",
           "--set", "occlusion.group=2", "--set", "occlusion.candidates=2", "--set", "occlusion.tolerance=100",
           "--set", "camera.views_per_scene=2", "--set", "physics.drop_height_m=[0.1,0.3]", "--set",
           "physics.spawn_spread=0.5", "--set", "physics.max_frames=60", "--set", "physics.waves=2"]

# generate_dataset as render.py calls it, with the kept drops simulated a second time.
RESIMULATED = """
import sys
sys.path.insert(0, {root!r})
import bpy
from pipeline.cli import build_parser, resolve_config
from pipeline.generate import generate_dataset
bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
args = build_parser().parse_args(sys.argv[1:])
generate_dataset(resolve_config(args), args.out, reuse_settled=False)
"""


@pytest.mark.slow  # two renders of the same dataset
def test_the_kept_drop_renders_from_its_judged_settle_the_files_a_second_simulation_renders(tmp_path):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    preset = os.path.join(ROOT, "presets", "quick.toml")
    reused = render_cli(tmp_path / "reused", *SETTLED)
    assert reused.returncode == 0, reused.stdout[-2000:] + reused.stderr[-2000:]
    assert "3 kept drops rendered from the state their judging settled" in reused.stdout
    again = subprocess.run([sys.executable, "-c", RESIMULATED.format(root=ROOT), "--preset", preset,
                            "--out", str(tmp_path / "again"), *SETTLED],
                           capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert "0 kept drops rendered from the state" in again.stdout
    images = [r["image"] for r in _records(tmp_path / "reused").values()]
    # What the reuse must carry over is there: another candidate than 0, a second view, an
    # unsettled drop, an object that left the bin.
    assert any(im["occlusion"]["candidate"] for im in images) and any(im["view"] for im in images)
    assert not all(im["settled"] for im in images) and any(im["removed_outside_bin"] for im in images)
    got, want = dataset_files(tmp_path / "reused"), dataset_files(tmp_path / "again")
    assert sorted(got) == sorted(want)
    assert [rel for rel in want if got[rel] != want[rel]] == []


# One image of at most 4 instances cannot be within 5 points of 58 / 28 / 14 % (its shares are
# multiples of 1/4 or 1/3 or 1/2), while groups of 8 of the crowded little bin's calibration drops
# are predicted within it: the run is not refused and ends short of its target.
MISSING = ["--num", "1", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "objects.count=[4,4]",
           "--set", "lighting.hdris=[]", "--set", "bin.inner_length_m=[0.14,0.14]",
           "--set", "bin.inner_width_m=[0.11,0.11]", "--set", "occlusion.target=[58,28,14]",
           "--set", "occlusion.calibration_drops=8", "--set", "occlusion.candidates=3", "--set", "occlusion.tolerance=5"]


def test_a_whole_run_short_of_its_target_exits_1_and_the_checker_says_missed(tmp_path):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path / "missed"
    proc = render_cli(out, *MISSING)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    predicted = next(line for line in proc.stdout.splitlines() if line.startswith("occlusion: target 58.0"))
    shares = [float(x) for x in predicted.split("predicted ")[1].split(" %")[0].split(" / ")]
    assert max(abs(a - b) for a, b in zip(shares, (58, 28, 14))) <= 5  # the calibration let it run
    errors = error_lines(proc.stderr)
    assert len(errors) == 1 and "occlusion.target 58.0 / 28.0 / 14.0 % missed" in errors[0], proc.stderr
    assert "render more images" in errors[0]
    assert len(_records(out)) == 1 and (out / "annotations" / "train.json").is_file()  # the data is kept
    # Merged from shards (what pipeline.farm and train.experiment --render-jobs N do), it misses alike.
    merged = python_module("pipeline.merge", str(tmp_path / "merged"), str(out))
    assert merged.returncode == 1, merged.stdout[-2000:] + merged.stderr[-2000:]
    assert error_lines(merged.stderr) == errors
    check = python_module("pipeline.check", str(out), "--no-pictures", "--reproject-images", "0")
    assert check.returncode == 1, check.stdout[-2000:] + check.stderr[-2000:]
    assert "MISSED: occlusion.target is off by" in check.stdout and "over all 1 planned images" in check.stdout
    # What the choice changed besides occlusion, the image against its own candidate 0.
    effects = check.stdout.split("targeted against untargeted")[1].splitlines()
    for name in ("instances per image", "visible px per instance", "camera height (m)", "camera tilt (deg)",
                 "family ", "layer 1 (% of instances)"):
        rows = [line for line in effects if line.strip().startswith(name)]
        assert rows and all("targeted" in r and "untargeted" in r and "difference" in r for r in rows), name

    def figures(name):  # (targeted, untargeted) of one line
        row = next(line for line in effects if line.strip().startswith(name)).split()
        return float(row[row.index("targeted") + 1]), float(row[row.index("untargeted") + 1])

    # The targeted side from the COCO file as a user's code reads it, the untargeted side from the
    # image's own candidate 0 (the counts its mask pass judged).
    from pycocotools.coco import COCO

    coco = COCO(str(out / "annotations" / "train.json"))
    anns = coco.loadAnns(coco.getAnnIds())
    (image,) = coco.loadImgs(coco.getImgIds())
    assert figures("instances per image") == (pytest.approx(len(anns), abs=0.005),
                                              pytest.approx(sum(image["occlusion"]["candidates"][0]), abs=0.005))
    assert figures("visible px per instance")[0] == pytest.approx(sum(a["visible_area"] for a in anns) / len(anns),
                                                                  abs=0.005)
    assert figures("camera height (m)")[0] == pytest.approx(image["cam_position"][2], abs=0.005)
    for fam in {a["family"] for a in anns}:
        share = 100.0 * sum(a["family"] == fam for a in anns) / len(anns)
        assert figures(f"family {fam} (% of instances)")[0] == pytest.approx(share, abs=0.005)



@pytest.mark.slow  # a local Ray instance and two shard renders
def test_the_farm_renders_the_targeted_dataset_render_py_renders(targeted, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed; `pip install -r requirements-farm.txt`")
    out, _ = targeted
    farmed = tmp_path / "farmed"
    proc = python_module("pipeline.farm", "--preset", "presets/quick.toml", "--out", str(farmed), "--shards", "2",
                         "--num-cpus", "2", *TARGETED)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "shard 1/2: 2/2 images" in proc.stdout and "shard 2/2: 1/1 images" in proc.stdout  # whole groups
    assert "occlusion over 13 instances (the dataset):" in proc.stdout  # judged once merged
    got, whole = dataset_files(farmed), dataset_files(out)
    assert sorted(got) == sorted(whole)
    assert [rel for rel in whole if got[rel] != whole[rel]] == []


@pytest.mark.slow  # the experiment's render stage: one more render of the targeted dataset
def test_the_experiment_renders_the_targeted_dataset_render_py_renders(targeted, tmp_path):
    out, _ = targeted
    sets = ["--render-set" if a == "--set" else a for a in TARGETED[2:]]
    exp = tmp_path / "exp"
    proc = subprocess.run([sys.executable, "-m", "train.experiment", "--preset", "presets/quick.toml",
                           "--train-config", "train/configs/experiment_cpu.toml", "--out", str(exp),
                           "--stages", "render", "--render-set", "output.num_train=2", "--render-set",
                           "output.num_val=1", *sets], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got, whole = dataset_files(exp / "dataset"), dataset_files(out)
    assert sorted(got) == sorted(whole)
    assert [rel for rel in whole if got[rel] != whole[rel]] == []
