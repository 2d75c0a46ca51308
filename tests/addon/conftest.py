"""Fixtures for the add-on tests: the registered add-on, the built zip, a real Blender with it installed."""

import os
import shutil
import subprocess
import uuid

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCRATCH = os.path.join(ROOT, "build", "tests-addon")  # real-blender only sees the repository


@pytest.fixture
def addon(bpy_module):
    """blender_addon registered on an empty factory file; unregistered afterwards."""
    import blender_addon

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    blender_addon.register()
    yield blender_addon
    blender_addon.unregister()


@pytest.fixture
def scratch():
    """A fresh folder under build/ (visible inside the real-blender chroot), removed after the test."""
    path = os.path.join(SCRATCH, uuid.uuid4().hex[:10])
    os.makedirs(path)
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="session")
def extension_zips(bpy_module):
    """{platform: zip path}, built once per session by ``python -m blender_addon.build`` (one zip per platform).

    $AMODAL_TEST_EXTENSION_DIR tests zips built elsewhere instead (it must lie under the repository).
    """
    out = os.environ.get("AMODAL_TEST_EXTENSION_DIR")
    if not out:
        out = os.path.join(SCRATCH, "dist")
        proc = subprocess.run([os.sys.executable, "-m", "blender_addon.build", "--out-dir", out],
                              cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    zips = {}
    for f in sorted(os.listdir(out)):
        if f.endswith(".zip"):
            platform = f[:-4].rsplit("-", 1)[1].replace("_", "-")
            zips[platform] = os.path.join(os.path.abspath(out), f)
    return zips


@pytest.fixture(scope="session")
def extension_zip(extension_zips):
    """The linux-x64 zip: the one this machine's real Blender installs."""
    assert "linux-x64" in extension_zips, extension_zips
    return extension_zips["linux-x64"]


@pytest.fixture(scope="session")
def install_extension(real_blender, extension_zip):
    """A function that installs the zip and enables it (``install-file -e``) in a private Blender
    user folder; it returns the environment that uses that folder."""
    def install(user_dir: str) -> dict:
        env = dict(os.environ, BLENDER_USER_RESOURCES=user_dir)
        proc = subprocess.run([*real_blender, "--command", "extension", "install-file", "-r", "user_default", "-e",
                               os.path.relpath(extension_zip, ROOT)], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0 and 'Installed "amodal_studio"' in proc.stdout, proc.stdout + proc.stderr
        return env
    return install
