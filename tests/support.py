"""Helpers the test modules import (``from support import ROOT, render_cli``).

They live here rather than in conftest.py: a sub-folder's conftest.py would shadow the
name ``conftest`` for modules collected after it.
"""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def render_cli(out_dir, *args, preset="presets/quick.toml", timeout=900) -> subprocess.CompletedProcess:
    """Run ``python pipeline/render.py`` in a fresh process, as a batch user would."""
    cmd = [sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset",
           os.path.join(ROOT, preset) if not os.path.isabs(preset) else preset, "--out", str(out_dir), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
