"""Blender's own noise stays out of a bpy-module run's output unless --verbose asks for it."""

import pytest

from support import render_cli
from pipeline.core.run.quiet import is_noise

pytestmark = pytest.mark.blender


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_a_tiny_run_prints_no_blender_noise_and_verbose_brings_it_back(tmp_path):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    tiny = ["--num", "1", "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "lighting.hdris=[]"]
    quiet = render_cli(tmp_path / "quiet", *tiny)
    assert quiet.returncode == 0, quiet.stdout[-2000:] + quiet.stderr[-2000:]
    lines = (quiet.stdout + quiet.stderr).splitlines()
    assert not [line for line in lines if is_noise(line) or "CUEW" in line or "HIPEW" in line or "pyrna" in line]
    assert any(line.startswith("[1/1] train image 000001:") and "s/image (physics" in line for line in lines)
    verbose = render_cli(tmp_path / "verbose", *tiny, "--verbose")
    assert verbose.returncode == 0, verbose.stdout[-2000:] + verbose.stderr[-2000:]
    noise = [line for line in (verbose.stdout + verbose.stderr).splitlines() if is_noise(line)]
    if not noise:
        pytest.skip("this bpy build found every GPU library it probes: it printed nothing to filter")
    assert any("initialization failed" in line for line in noise)
