"""A targeted run's saved calibration (``DIR/occlusion.json``) that was damaged or edited before
a resume is bad input: one ``error:`` line naming the file, exit 2, no traceback, nothing
written (``pipeline/core/targets/occlusion_calibration.py`` reads it for ``occlusion_run.Chooser``);
and ``pipeline.check`` judges a targeted dataset by the target its run calibrated for, so a
``config.toml`` edited to what the run reached, or a missing or edited ``occlusion.json``, is a
violation naming the file.

Found by the hostile pass of issue 35 (/work/wt/notes/FINDINGS.md). The damaged-file cases
fail before any render (about 10 s each); the others share one 3-image 64x48 targeted render.
"""

import json
import re
import shutil
import subprocess
import sys

import pytest

from support import ROOT, dataset_files, error_lines, render_cli
from test_occlusion_target_runs import TARGETED  # their tiny targeted run: three 64x48 images, tolerance 100

pytestmark = [pytest.mark.blender]

CHECK = ["--no-pictures", "--reproject-images", "0"]


def _check(root) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline.check", str(root), *CHECK], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def _errors(proc) -> list:
    return error_lines(proc.stdout + proc.stderr)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path_factory.mktemp("calibrated") / "dataset"
    proc = render_cli(out, *TARGETED)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


@pytest.mark.parametrize("content", [
    '{"config": {"bin": {"inner_length_m": [0.4',  # cut by a full disk or an editor
    json.dumps([1, 2, 3]),  # not an object: was AttributeError 'list' object has no attribute 'get'
], ids=["truncated", "not_an_object"])
def test_a_damaged_calibration_file_is_one_error_line_naming_it(tmp_path, content):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path / "dataset"
    out.mkdir()
    (out / "occlusion.json").write_text(content)
    proc = render_cli(out, *TARGETED)
    errors = _errors(proc)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert len(errors) == 1 and str(out / "occlusion.json") in errors[0] and "delete it" in errors[0], errors
    assert sorted(p.name for p in out.iterdir()) == ["occlusion.json"]  # nothing written


@pytest.mark.parametrize("pool, sealed, says", [
    ([["1", "2", "3"]] * 4, False, "pool[0]: expected 3 non-negative integers"),  # was could not convert to float
    ([[1, 2], [3, 4]], False, "pool[0]: expected 3 non-negative integers"),  # was cannot reshape array of size 4
    ([], False, "pool: expected a non-empty list"),  # was the calibration drops hold no instances
    (None, True, "edited since the run wrote it"),  # other valid counts: was used as is
], ids=["strings", "wrong_shape", "empty", "other_valid_counts"])
def test_an_edited_pool_of_this_preset_is_refused_on_resume(rendered, tmp_path, pool, sealed, says):
    out = tmp_path / "dataset"
    shutil.copytree(rendered, out)
    path = out / "occlusion.json"
    data = json.loads(path.read_text())
    assert "calibration_sha256" in data  # the run seals it
    data["pool"] = pool if pool is not None else [[n + 1, m, k] for n, m, k in data["pool"]]
    if not sealed:  # as a file written before calibrations were sealed: its pool itself is checked
        del data["calibration_sha256"]
    path.write_text(json.dumps(data))
    before = dataset_files(out)
    proc = render_cli(out, *TARGETED)
    errors = _errors(proc)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(errors) == 1 and str(path) in errors[0] and says in errors[0] and "delete it" in errors[0], errors
    assert dataset_files(out) == before  # nothing written
    check = _check(out)
    assert check.returncode == 1 and f"[occlusion_calibration] {path}" in check.stderr, check.stderr[-2000:]


def test_a_deleted_calibration_is_made_again_on_resume_and_the_same(rendered, tmp_path):
    out = tmp_path / "dataset"
    shutil.copytree(rendered, out)
    (out / "occlusion.json").unlink()
    check = _check(out)  # a targeted config.toml without its calibration
    assert check.returncode == 1 and "occlusion.json (the run's calibration" in check.stderr, check.stderr[-2000:]
    proc = render_cli(out, *TARGETED)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert dataset_files(out) == dataset_files(rendered)  # the calibration is the preset's: the same file again


def test_the_checker_finds_a_config_toml_whose_target_was_edited_to_what_the_run_reached(rendered, tmp_path):
    """The run missed [60, 25, 15] (tolerance 100 lets it finish); config.toml edited to the
    shares it reached with tolerance 0.5 made pipeline.check pass, while the run's own
    occlusion.json still says [60, 25, 15]."""
    out = tmp_path / "dataset"
    shutil.copytree(rendered, out)
    before = _check(out)
    reached = [float(x) for x in re.findall(r"reached +([0-9.]+) %", before.stdout)[:3]]
    assert before.returncode == 0 and len(reached) == 3, before.stdout[-2000:] + before.stderr[-2000:]
    toml = (out / "config.toml").read_text()
    edited = toml.replace("target = [60.0, 25.0, 15.0]", f"target = {reached}").replace("tolerance = 100.0",
                                                                                        "tolerance = 0.5")
    assert edited != toml
    (out / "config.toml").write_text(edited)
    after = _check(out)
    assert after.returncode == 1, after.stdout[-2000:] + after.stderr[-2000:]
    found = [line for line in after.stderr.splitlines() if "[occlusion_calibration]" in line]
    assert any("occlusion.json says occlusion.target [60.0, 25.0, 15.0]" in line and "config.toml says" in line
               for line in found), found
