"""benchmarks/occlusion_mix.py: the candidates are valid presets, and a run's rows are the checker's counts."""

import os

import pytest

from benchmarks.occlusion_mix import CANDIDATES, CHEAP, ROOT, main, render_command, row, shares
from pipeline.core.config.config import apply_overrides, config_from_dict, config_to_dict, load_preset


@pytest.mark.parametrize("name", sorted(CANDIDATES))
def test_every_candidate_is_a_valid_preset(name):
    preset, sets, what = CANDIDATES[name]
    cfg = config_from_dict(apply_overrides(config_to_dict(load_preset(os.path.join(ROOT, preset))), list(sets)))
    assert what and cfg.objects.count.lo >= 15 and cfg.objects.count.hi <= 20


def test_rows_bin_at_20_and_50_percent():
    assert shares([0.0, 0.19, 0.2, 0.49, 0.5, 1.0]) == pytest.approx([100 / 3] * 3)
    # 43.5 / 33.69 / 22.81 is the paper: a row of 2 low, 1 medium, 1 high is 50 / 25 / 25, 8.69 off
    assert row("x", 3, [0.0, 0.1, 0.3, 0.9]) == "| x | 3 | 4 | 50.0 | 25.0 | 25.0 | 8.7 |"


def test_runs_cut_only_the_photoreal_render():
    cmd = render_command("presets/vita_simdata.toml", "/tmp/x", 20, 7, (320, 240), ("bin.wall_height_m=0.2",))
    sets = [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"]
    assert sets == [*CHEAP, "occlusion.target=[]", "camera.width_px=320", "camera.height_px=240", "bin.wall_height_m=0.2"]
    assert all(s.startswith(("render.", "lighting.")) for s in CHEAP)  # nothing that moves a mask
    assert cmd[cmd.index("--seed") + 1] == "7" and cmd[cmd.index("--num") + 1] == "20"


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "1,x"], "--seeds"),
    (["--set", "objects.count=16"], "--set needs --tag"),
])
def test_bad_flags_are_one_error_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


@pytest.mark.blender
@pytest.mark.slow
def test_a_run_prints_the_checkers_distribution(tmp_path, capsys):
    from pipeline.core.checks.checks import check_dataset

    argv = ["--mix", "preset", "--num", "1", "--seeds", "3", "--size", "64x48", "--work", str(tmp_path),
            "--per-family"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    report = check_dataset(str(tmp_path / "preset_s3_n1_64x48"))
    rates = [r for split in report.rates.values() for r in split]
    assert report.ok and len(rates) >= 5
    assert row("preset, seed 3", 1, rates) in out
    family_rows = [line for line in out.splitlines() if line.startswith("| preset: ")]
    assert {line.split()[2] for line in family_rows} <= {"slim_box", "can", "bottle", "carton"}
    assert sum(int(line.split("|")[3]) for line in family_rows) == len(rates)  # every instance, once
