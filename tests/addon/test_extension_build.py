"""The extension zip: built by `python -m blender_addon.build`, validated by Blender's own tool."""

import os
import subprocess
import sys
import tomllib
import zipfile

from blender_addon import build


def test_wheel_file_names_become_exact_pip_requests():
    assert build.wheel_download_args("trimesh-5.2.4-py3-none-any.whl") == [
        "--no-deps", "--only-binary=:all:", "trimesh==5.2.4"]
    assert build.wheel_download_args("pycocotools-2.0.11-cp312-abi3-manylinux2014_x86_64.manylinux_2_17_x86_64.whl") == [
        "--no-deps", "--only-binary=:all:", "--implementation", "cp", "--python-version", "3.12", "--abi", "abi3",
        "--platform", "manylinux2014_x86_64", "--platform", "manylinux_2_17_x86_64", "pycocotools==2.0.11"]


def test_zip_builds_and_passes_blender_validation(extension_zip):
    proc = subprocess.run([sys.executable, build.find_blender_ext(), "validate", extension_zip],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    with zipfile.ZipFile(extension_zip) as z:
        names = z.namelist()
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    assert {"__init__.py", "props.py", "operators.py", "panels.py", "_pipeline.py", "pipeline/__init__.py",
            "pipeline/render.py", "pipeline/core/config.py", "pipeline/blender/scene.py",
            "presets/quick.toml", "presets/default.toml"} <= set(names)
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith((".py", ".toml"))} == {"pipeline", "presets", "wheels"}
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or n == "build.py"]

    assert manifest["schema_version"] == "1.0.0" and manifest["id"] == "amodal_studio"
    assert manifest["blender_version_min"] == "4.2.0" and manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert manifest["permissions"]["files"]
    wheels = [os.path.basename(w) for w in manifest["wheels"]]
    assert sorted("wheels/" + w for w in wheels) == sorted(n for n in names if n.startswith("wheels/"))
    assert not [w for w in wheels if w.lower().startswith("openexr")]
    for package in ("scipy", "pillow", "pycocotools"):  # compiled: one wheel each for Python 3.11 and 3.13
        tags = [w.split("-")[2] for w in wheels if w.startswith(package + "-")]
        assert "cp311" in tags and ({"cp313", "cp312"} & set(tags)), (package, tags)
    assert any(w.startswith("trimesh-") and "py3-none-any" in w for w in wheels)
    assert os.path.getsize(extension_zip) < 120e6
