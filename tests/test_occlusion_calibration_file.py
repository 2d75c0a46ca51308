"""A targeted run's saved calibration (``DIR/occlusion.json``) that was damaged or edited before
a resume is bad input: one ``error:`` line naming the file, exit 2, no traceback.

Found by the hostile pass of issue 35; the fix belongs in ``pipeline/occlusion_run.py``
(``Chooser.__init__`` reads the file unchecked), see /work/wt/notes/FINDINGS.md. Each case
fails before any render (the file is read when the run starts), about 10 s each. A saved
calibration whose config matches but whose pool holds strings, the wrong shape or no drops
fails the same way (a traceback, exit 1); writing that file needs the run's private
``_calibration_key``, so it is not a case here.
"""

import json

import pytest

from support import render_cli
from test_occlusion_target_runs import TARGETED  # their tiny targeted run: three 64x48 images, tolerance 100

pytestmark = [pytest.mark.blender]


@pytest.mark.xfail(strict=True, reason="occlusion_run.Chooser reads occlusion.json unchecked (FINDINGS.md, hyg)")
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
    errors = [line for line in (proc.stdout + proc.stderr).splitlines() if line.startswith("error:")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert len(errors) == 1 and str(out / "occlusion.json") in errors[0], errors


@pytest.mark.xfail(strict=True, reason="pipeline.check takes the target from config.toml alone (FINDINGS.md, hyg)")
def test_the_checker_finds_a_config_toml_whose_target_was_edited_to_what_the_run_reached(tmp_path):
    """The run missed [60, 25, 15] (tolerance 100 lets it finish); config.toml edited to the
    shares it reached with tolerance 0.5 made pipeline.check pass, while the run's own
    occlusion.json still says [60, 25, 15]."""
    import re
    import subprocess
    import sys

    from support import ROOT

    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    out = tmp_path / "dataset"
    proc = render_cli(out, *TARGETED)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    check = [sys.executable, "-m", "pipeline.check", str(out), "--no-pictures", "--reproject-images", "0"]
    before = subprocess.run(check, capture_output=True, text=True, cwd=ROOT, timeout=300)
    reached = [float(x) for x in re.findall(r"reached +([0-9.]+) %", before.stdout)[:3]]
    assert before.returncode == 0 and len(reached) == 3, before.stdout[-2000:]
    toml = (out / "config.toml").read_text()
    edited = toml.replace("target = [60.0, 25.0, 15.0]", f"target = {reached}").replace("tolerance = 100.0",
                                                                                        "tolerance = 0.5")
    assert edited != toml
    (out / "config.toml").write_text(edited)
    after = subprocess.run(check, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert after.returncode == 1 and "occlusion.json" in after.stdout, after.stdout[-2000:]
