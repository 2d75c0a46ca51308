"""With CI=true a missing real Blender fails its tests instead of skipping them."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TEST = "tests/addon/test_real_blender.py::test_installed_extension_generates_a_dataset_in_blender_b"


def _run(ci: str):
    env = dict(os.environ, CI=ci, AMODAL_REAL_BLENDER="/nonexistent/real-blender")
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", TEST],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_missing_real_blender_skips_locally_and_fails_on_ci():
    local = _run("")
    assert local.returncode == 0 and "1 skipped" in local.stdout and "real Blender unavailable" in local.stdout, \
        local.stdout[-2000:]
    ci = _run("true")
    assert ci.returncode == 1 and "1 error" in ci.stdout and "real Blender unavailable on CI" in ci.stdout, \
        ci.stdout[-2000:]
