"""The extension zips: one per platform from `python -m blender_addon.build`, validated by Blender's own tool."""

import os
import subprocess
import sys
import tomllib
import zipfile

import numpy as np
import pytest

from blender_addon import build
from pipeline import deps

PLATFORMS = {"linux-x64": ("manylinux",), "windows-x64": ("win_amd64",),
             "macos-arm64": ("arm64", "universal2"), "macos-x64": ("x86_64", "universal2")}


def test_wheel_file_names_become_exact_pip_requests():
    assert build.wheel_download_args("trimesh-5.2.4-py3-none-any.whl") == [
        "--no-deps", "--only-binary=:all:", "trimesh==5.2.4"]
    assert build.wheel_download_args("pycocotools-2.0.11-cp312-abi3-manylinux2014_x86_64.manylinux_2_17_x86_64.whl") == [
        "--no-deps", "--only-binary=:all:", "--implementation", "cp", "--python-version", "3.12", "--abi", "abi3",
        "--platform", "manylinux2014_x86_64", "--platform", "manylinux_2_17_x86_64", "pycocotools==2.0.11"]


def test_versions_are_pinned_once_for_the_extension_and_make_blender_deps():
    with open(build.MANIFEST, "rb") as fh:
        wheels = [os.path.basename(w) for w in tomllib.load(fh)["wheels"]]
    versions = {}
    for w in wheels:
        name, version = w.split("-")[:2]
        versions.setdefault(name.lower(), set()).add(version)
    assert all(len(v) == 1 for v in versions.values()), versions  # one version per package, all platforms
    assert set(deps.pinned_packages()) == {f"{n}=={v.pop()}" for n, v in versions.items()}
    assert not any(p.startswith(("scipy", "openexr")) for p in deps.pinned_packages())


def test_the_pipeline_needs_no_scipy(tmp_path):
    """The extension ships no scipy: the procedural library and hulls build with it blocked."""
    code = ("import sys, importlib.abc\n"
            "class B(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name.split('.')[0] == 'scipy': raise ImportError('scipy blocked')\n"
            "sys.meta_path.insert(0, B())\n"
            "from pipeline.core.config import config\n"
            "from pipeline.core.scene import assets, hull\n"
            "lib = assets.build_library(config.ObjectsConfig(), 3, 'train')\n"
            "import numpy as np\n"
            "pts = np.random.default_rng(0).normal(size=(3000, 3))\n"
            "print(len(lib), sum(a.concave for a in lib), round(hull.hull_volume(pts), 9))\n"
            + _PROBE)
    proc = subprocess.run([sys.executable, "-c", code], cwd=build.ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    n, concave, volume, *depths = proc.stdout.split()
    assert int(n) > 0 and int(concave) > 0
    from scipy.spatial import ConvexHull  # the oracle, in this process

    pts = __import__("numpy").random.default_rng(0).normal(size=(3000, 3))
    assert float(volume) == pytest.approx(ConvexHull(pts).volume, rel=1e-9)
    # The contact check's numpy search agrees with the KD-tree one (scipy is here).
    import trimesh
    from pipeline.core.scene.contacts import MeshProbe

    q = np.random.default_rng(1).uniform(-0.05, 0.05, size=(400, 3))
    expected = MeshProbe(trimesh.creation.annulus(0.02, 0.05, 0.04), samples=200).depths(q, 0.0005)
    assert np.allclose([float(d) for d in depths], expected, atol=1e-12)
    assert expected.max() > 0.001  # some probe points do lie inside


# Probe points inside and outside a concave mesh: depths from pipeline.core.scene.contacts.
_PROBE = ("import trimesh\n"
          "from pipeline.core.scene.contacts import MeshProbe\n"
          "m = trimesh.creation.annulus(0.02, 0.05, 0.04)\n"
          "q = np.random.default_rng(1).uniform(-0.05, 0.05, size=(400, 3))\n"
          "print(*[repr(float(x)) for x in MeshProbe(m, samples=200).depths(q, 0.0005)])\n")


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_every_platform_zip_builds_validates_and_fits(extension_zips):
    assert set(extension_zips) == set(PLATFORMS)
    for platform, path in extension_zips.items():
        proc = subprocess.run([sys.executable, build.find_blender_ext(), "validate", path],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert os.path.getsize(path) <= build.MAX_ZIP_MB * 1e6, (platform, os.path.getsize(path))
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        generated = manifest.get("build", {}).get("generated", {})  # what the split build wrote for this zip
        assert generated.get("platforms") == [platform]
        assert {"__init__.py", "props.py", "operators.py", "panels.py", "_pipeline.py", "preview_job.py",
                "studio.py", "browser.py", "background.py", "pipeline/__init__.py", "pipeline/render.py",
                "pipeline/core/config/config.py", "pipeline/core/scene/hull.py", "pipeline/blender/scene.py",
                "presets/quick.toml", "presets/default.toml"} <= set(names)
        tops = {n.split("/")[0] for n in names}
        assert {t for t in tops if not t.endswith((".py", ".toml"))} == {"pipeline", "presets", "wheels"}
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or n == "build.py"]
        wheels = [os.path.basename(w) for w in generated["wheels"]]
        assert sorted("wheels/" + w for w in wheels) == sorted(n for n in names if n.startswith("wheels/"))
        for w in wheels:  # only this platform's wheels (or pure Python ones)
            tag = w[:-4].split("-")[-1]
            assert tag == "any" or any(k in tag for k in PLATFORMS[platform]), (platform, w)
        for package in ("pillow", "pycocotools"):  # official Blender 4.2-5.0 runs Python 3.11 everywhere
            assert any(w.startswith(package + "-") and "-cp311-" in w for w in wheels), (platform, package)
        assert not [w for w in wheels if w.lower().startswith(("openexr", "scipy"))]
        assert manifest["schema_version"] == "1.0.0" and manifest["id"] == "amodal_studio"
        assert manifest["blender_version_min"] == "4.2.0" and manifest["permissions"]["files"]
    with zipfile.ZipFile(extension_zips["linux-x64"]) as z:  # Debian's Blender 4.3 runs Python 3.13
        linux = [n for n in z.namelist() if n.startswith("wheels/")]
    assert any("cp313" in w or "abi3" in w for w in linux if "pycocotools" in w)
    assert any("cp313" in w for w in linux if "pillow" in w)


def test_a_second_build_into_the_same_folder_is_refused_naming_it(tmp_path):
    """Two builds in one checkout used to share one staging folder and one dist/: now each stages
    in its own folder, and a build finding --out-dir held by another exits 2 naming both."""
    import signal

    out = tmp_path / "dist"
    hold = ("import signal, sys; from pipeline.core.folder.lock import hold_folder\n"
            "with hold_folder(sys.argv[1]):\n    print('held', flush=True); signal.pause()\n")
    holder = subprocess.Popen([sys.executable, "-c", hold, str(out)], cwd=build.ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        proc = subprocess.run([sys.executable, "-m", "blender_addon.build", "--out-dir", str(out)], cwd=build.ROOT,
                              capture_output=True, text=True, timeout=300)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stderr.startswith(f"error: {out}: in use by another run (pid {holder.pid} on ")
    assert proc.stderr.rstrip().endswith("wait for it to finish or use another --out-dir")
    assert "+ " not in proc.stdout, "the refused build started working"
