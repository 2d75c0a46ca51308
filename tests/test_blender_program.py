"""The `blender -b --python pipeline/render.py -- ...` entry point in a real Blender program."""

import os
import shutil
import subprocess
import sys
import uuid

import numpy as np
import pytest
from pycocotools.coco import COCO

from support import ROOT
from pipeline.core.annotation.rle import decode_rle

pytestmark = [pytest.mark.real_blender, pytest.mark.slow]


@pytest.fixture
def scratch():
    """A folder inside the repository: the real-blender chroot only sees the current directory."""
    path = os.path.join(ROOT, "out", f"test-{uuid.uuid4().hex[:8]}")
    yield path
    shutil.rmtree(path, ignore_errors=True)


_VENDORED = []


def blender_deps(real_blender):
    """Vendor the pipeline's packages for that Blender's Python (once per session; needs PyPI)."""
    if _VENDORED:
        return
    proc = subprocess.run([sys.executable, "-m", "pipeline.deps", "--blender", " ".join(real_blender)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    if proc.returncode != 0:
        pytest.skip(f"could not vendor packages for the real Blender: {proc.stderr[-500:]}")
    _VENDORED.append(True)


def test_blender_b_renders_the_same_kind_of_dataset(real_blender, scratch):
    blender_deps(real_blender)
    out = os.path.relpath(scratch, ROOT)
    cmd = [*real_blender, "-b", "--python-exit-code", "1", "--python", "pipeline/render.py", "--",
           "--preset", "presets/quick.toml", "--out", out, "--num", "1",
           "--set", "camera.width_px=64", "--set", "camera.height_px=48"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "[1/1] train image 000001" in proc.stdout
    coco = COCO(os.path.join(scratch, "annotations", "train.json"))
    anns = coco.loadAnns(coco.getAnnIds())
    assert anns
    for ann in anns:
        amodal, visible = coco.annToMask(ann).astype(bool), decode_rle(ann["visible_mask"])
        assert visible.any() and not (visible & ~amodal).any()
        assert np.array_equal(decode_rle(ann["occluded_mask"]), amodal & ~visible)


def test_blender_b_keeps_blenders_noise_out_unless_verbose(real_blender, scratch):
    """No per-frame Fra: lines and no enum warnings by default; --verbose brings Blender's lines back."""
    blender_deps(real_blender)
    outputs = {}
    for flags in ((), ("--verbose",)):
        cmd = [*real_blender, "-b", "--python-exit-code", "1", "--python", "pipeline/render.py", "--",
               "--preset", "presets/quick.toml", "--out", os.path.relpath(os.path.join(scratch, "verbose" if flags else "quiet"), ROOT),
               "--num", "1", "--set", "camera.width_px=64", "--set", "camera.height_px=48", *flags]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        outputs[flags] = (proc.stdout + proc.stderr).splitlines()
    quiet, verbose = outputs[()], outputs[("--verbose",)]
    assert not [line for line in quiet if line.startswith("Fra:") or "pyrna" in line or "initialization failed" in line]
    assert any(line.startswith("[1/1] train image 000001:") and "s/image (physics" in line for line in quiet)
    assert sum(line.startswith("Fra:") for line in verbose) > 10
    assert not [line for line in verbose if "pyrna" in line]  # the denoiser enum is no longer read


def test_blender_b_bad_preset_exits_2(real_blender, scratch):
    blender_deps(real_blender)
    cmd = [*real_blender, "-b", "--python-exit-code", "1", "--python", "pipeline/render.py", "--",
           "--preset", "presets/quick.toml", "--out", os.path.relpath(scratch, ROOT),
           "--set", "objects.count=[9,3]"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 2, proc.stdout[-1000:] + proc.stderr[-1000:]
    assert "objects.count: min 9 > max 3" in proc.stdout + proc.stderr
    assert not os.path.exists(scratch)


def test_a_build_without_openimagedenoise_renders_the_fallback_and_says_so(real_blender, scratch):
    """Debian's Blender has no OpenImageDenoise: the denoised preset renders its fallback sampling."""
    blender_deps(real_blender)
    probe = subprocess.run([*real_blender, "-b", "--factory-startup", "--python-expr",
                            "import _cycles; print('AMODAL-OIDN', _cycles.with_openimagedenoise)"],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    if "AMODAL-OIDN True" in probe.stdout:
        pytest.skip("this Blender build has OpenImageDenoise")
    assert "AMODAL-OIDN False" in probe.stdout, probe.stdout[-1000:] + probe.stderr[-1000:]
    cmd = [*real_blender, "-b", "--python-exit-code", "1", "--python", "pipeline/render.py", "--",
           "--preset", "presets/quick.toml", "--out", os.path.relpath(scratch, ROOT), "--num", "1",
           "--set", "camera.width_px=64", "--set", "camera.height_px=48", "--set", "render.denoise=true",
           "--set", "render.fallback_samples=6", "--set", "render.fallback_adaptive_threshold=0.05"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert ("note: this Blender build has no OpenImageDenoise; rendering 6 samples, adaptive threshold 0.05, "
            "undenoised instead of 4 denoised") in proc.stdout
    assert proc.stdout.count("no OpenImageDenoise") == 1  # said once, not per render


def test_a_real_blender_shades_flat_faces_flat_and_curved_ones_smooth(real_blender, scratch):
    """The Normal pass of tests/shading_probe.py's scene in the real Blender 4.3 program meets
    what the bpy module's does (test_shading_render.py): shading is set, not inherited from a version."""
    import json

    from test_shading_render import check_normal_pass

    blender_deps(real_blender)
    os.makedirs(scratch)
    result = os.path.join(scratch, "normals.json")
    cmd = [*real_blender, "-b", "--python-exit-code", "1", "--python", "tests/shading_probe.py", "--",
           os.path.relpath(result, ROOT)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    with open(result) as fh:
        measured = json.load(fh)
    assert measured["blender"].startswith("4.")
    check_normal_pass(measured)


def test_q_before_b_drops_blenders_version_line_and_after_b_does_not(real_blender):
    """The README's promise about Blender's own lines: ``-q -b`` prints none, ``-b -q`` its version."""
    def run(*flags):
        proc = subprocess.run([*real_blender, *flags, "--factory-startup", "--python-expr", "print('AMODAL-RAN')"],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert proc.returncode == 0 and "AMODAL-RAN" in proc.stdout, proc.stdout[-1000:] + proc.stderr[-1000:]
        return [line for line in (proc.stdout + proc.stderr).splitlines() if line.startswith("Blender ")]

    assert run("-q", "-b") == []
    assert [line.split()[:1] for line in run("-b", "-q")] == [["Blender"]]
    assert any(line == "Blender quit" for line in run("-b"))
