"""Build and validate the Amodal Studio extension zips, one per platform::

    python -m blender_addon.build [--out-dir dist] [--wheel-cache build/wheels] [--blender BLENDER]

Stages a clean folder (``build/extension-<random>/amodal_studio``, one per build, removed
afterwards) with exactly what the zip
holds: the add-on (this package, without this file) as the zip's root, ``pipeline/``,
``presets/``, ``blender_manifest.toml`` and the wheels the manifest lists. A wheel missing
from the cache is fetched from PyPI with ``pip download`` for the Python and platform its
file name names; nothing else is downloaded. Blender's own extension tool
(``blender_ext.py`` from the ``bpy`` wheel, run as plain Python) then builds the zip and
validates it. The build is split by platform (``--split-platforms``): each of the
manifest's ``platforms`` gets a zip ``<id>-<version>-<platform>.zip`` with only its wheels,
and each must stay within ``MAX_ZIP_MB``. ``--blender`` also validates the zips with a
Blender program (``blender --command extension validate``). One build at a time writes an
``--out-dir``: it holds the folder's lock (``pipeline.core.folder.lock``), so a second build into it
exits 2 naming the folder and the build holding it.
"""

from __future__ import annotations

import contextlib
import glob
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import tomllib

from pipeline.core.base.runner import ArgumentParser, BadInput, check_output_folder, run
from pipeline.core.folder.lock import FolderBusy, hold_folder

__all__ = ["ROOT", "find_blender_ext", "wheel_download_args", "fetch_wheels", "stage", "build", "main"]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(ROOT, "blender_addon")
MANIFEST = os.path.join(ROOT, "blender_manifest.toml")
NOT_SHIPPED = {"build.py"}  # this tool stays in the repository
MAX_ZIP_MB = 40.0  # per platform


def find_blender_ext() -> str:
    """Path of ``blender_ext.py`` inside the installed ``bpy`` wheel (newest Blender version)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("error: the bpy module is not installed (pip install bpy); it carries blender_ext.py. "
                         "Or pass --blender-ext PATH")
    found = []
    for folder in spec.submodule_search_locations:
        found += glob.glob(os.path.join(folder, "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py"))
    if not found:
        raise SystemExit(f"error: no blender_ext.py in {list(spec.submodule_search_locations)}")
    return max(found, key=lambda p: tuple(int(x) for x in p.split(os.sep)[-6].split(".") if x.isdigit()))


def wheel_download_args(filename: str) -> list:
    """``pip download`` arguments that fetch exactly the wheel ``filename`` names."""
    if not filename.endswith(".whl"):
        raise ValueError(f"{filename}: not a wheel file name")
    parts = filename[:-4].split("-")
    if len(parts) not in (5, 6):
        raise ValueError(f"{filename}: not a wheel file name (name-version-python-abi-platform.whl)")
    dist, version, py, abi, plat = parts[0], parts[1], parts[-3], parts[-2], parts[-1]
    args = ["--no-deps", "--only-binary=:all:"]
    if py.startswith("cp") and py[2:].isdigit():
        args += ["--implementation", "cp", "--python-version", f"{py[2]}.{py[3:]}", "--abi", abi]
    for tag in plat.split("."):
        if tag != "any":
            args += ["--platform", tag]
    return args + [f"{dist}=={version}"]


def fetch_wheels(names: list, cache: str) -> list:
    """Paths of the wheels ``names`` in ``cache``, downloading the missing ones from PyPI."""
    os.makedirs(cache, exist_ok=True)
    paths = []
    for name in names:
        path = os.path.join(cache, name)
        if not os.path.isfile(path):
            cmd = [sys.executable, "-m", "pip", "download", "-q", "--dest", cache, *wheel_download_args(name)]
            print("+", shlex.join(cmd), flush=True)
            subprocess.run(cmd, check=True)
            if not os.path.isfile(path):
                raise SystemExit(f"error: pip did not fetch {name} (the cache holds: "
                                 f"{', '.join(sorted(os.listdir(cache)))}); fix the file name in {MANIFEST}")
        paths.append(path)
    return paths


def _copy_tree(src: str, dst: str, suffixes: tuple, skip=frozenset()) -> None:
    for folder, dirs, files in os.walk(src):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__" and not d.startswith("."))
        for name in sorted(files):
            if name.endswith(suffixes) and name not in skip:
                rel = os.path.relpath(os.path.join(folder, name), src)
                os.makedirs(os.path.dirname(os.path.join(dst, rel)), exist_ok=True)
                shutil.copy2(os.path.join(folder, name), os.path.join(dst, rel))


def stage(stage_dir: str, wheel_cache: str) -> dict:
    """Fill ``stage_dir`` with the extension's files; returns the parsed manifest."""
    with open(MANIFEST, "rb") as fh:
        manifest = tomllib.load(fh)
    wheels = [w.removeprefix("./wheels/") for w in manifest.get("wheels", [])]
    bad = [w for w in manifest.get("wheels", []) if not w.startswith("./wheels/")]
    if bad:
        raise SystemExit(f"error: {MANIFEST}: wheels must lie in ./wheels/, not {bad}")
    if any(w.lower().startswith("openexr") for w in wheels):
        raise SystemExit("error: do not ship OpenEXR: its wheel crashes Blender builds that link their own OpenEXR")
    paths = fetch_wheels(wheels, wheel_cache)
    if os.path.exists(stage_dir):
        shutil.rmtree(stage_dir)
    os.makedirs(stage_dir)
    for name in sorted(os.listdir(ADDON)):
        if name.endswith(".py") and name not in NOT_SHIPPED:
            shutil.copy2(os.path.join(ADDON, name), os.path.join(stage_dir, name))
    _copy_tree(os.path.join(ROOT, "pipeline"), os.path.join(stage_dir, "pipeline"), (".py",))
    # Presets and the calibration files they name (presets/calibration/).
    _copy_tree(os.path.join(ROOT, "presets"), os.path.join(stage_dir, "presets"), (".toml", ".yaml", ".yml", ".json"))
    shutil.copy2(MANIFEST, os.path.join(stage_dir, "blender_manifest.toml"))
    os.makedirs(os.path.join(stage_dir, "wheels"))
    for p in paths:
        shutil.copy2(p, os.path.join(stage_dir, "wheels", os.path.basename(p)))
    return manifest


def _run(cmd: list, cwd: str | None = None) -> str:
    print("+", shlex.join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    if output:
        print(output, flush=True)
    if proc.returncode != 0:
        raise SystemExit(f"error: {cmd[0]} {cmd[1] if len(cmd) > 1 else ''} failed with exit code {proc.returncode}")
    return output


def build(out_dir: str, wheel_cache: str, blender_ext: str | None = None, blender: str | None = None) -> list:
    """Stage, build one zip per platform and validate each; returns the zips' paths.

    Raises:
        BadInput: another build holds ``out_dir`` (exit 2, naming the folder and that build).
    """
    blender_ext = blender_ext or find_blender_ext()
    out_dir = os.path.abspath(out_dir)
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(hold_folder(out_dir))
        except FolderBusy as exc:
            raise BadInput(str(exc).replace("use another --out", "use another --out-dir")) from None
        os.makedirs(os.path.join(ROOT, "build"), exist_ok=True)
        scratch = stack.enter_context(tempfile.TemporaryDirectory(prefix="extension-", dir=os.path.join(ROOT, "build")))
        return _build_into(out_dir, wheel_cache, blender_ext, blender, os.path.join(scratch, "amodal_studio"))


def _build_into(out_dir: str, wheel_cache: str, blender_ext: str, blender: str | None, stage_dir: str) -> list:
    manifest = stage(stage_dir, wheel_cache)
    prefix = f"{manifest['id']}-{manifest['version']}"
    for old in glob.glob(os.path.join(out_dir, f"{prefix}*.zip")):
        os.unlink(old)
    _run([sys.executable, blender_ext, "build", "--source-dir", stage_dir, "--output-dir", out_dir,
          "--split-platforms"])
    zips = sorted(glob.glob(os.path.join(out_dir, f"{prefix}-*.zip")))
    if len(zips) != len(manifest["platforms"]):
        raise SystemExit(f"error: expected one zip per platform {manifest['platforms']}, got {zips}")
    too_big = []
    for zip_path in zips:
        _run([sys.executable, blender_ext, "validate", zip_path])
        if blender:
            # A real Blender may run in a sandbox that sees only the current folder: pass a relative path.
            _run([*shlex.split(blender), "--command", "extension", "validate", os.path.basename(zip_path)],
                 cwd=out_dir)
        mb = os.path.getsize(zip_path) / 1e6
        print(f"built {zip_path} ({mb:.1f} MB)", flush=True)
        if mb > MAX_ZIP_MB:
            too_big.append(f"{os.path.basename(zip_path)} ({mb:.1f} MB)")
    if too_big:
        raise SystemExit(f"error: over the {MAX_ZIP_MB:.0f} MB limit: {', '.join(too_big)}")
    return zips


def main(argv=None) -> int:
    """The build command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_build, argv, what="building the extension")


def _build(argv) -> None:
    p = ArgumentParser(prog="python -m blender_addon.build", description=__doc__.split("\n\n")[0])
    p.add_argument("--out-dir", default=os.path.join(ROOT, "dist"), help="where the zips go (default: dist/)")
    p.add_argument("--wheel-cache", default=os.environ.get("AMODAL_WHEEL_CACHE", os.path.join(ROOT, "build", "wheels")),
                   help="folder of downloaded wheels (default: build/wheels, or $AMODAL_WHEEL_CACHE)")
    p.add_argument("--blender-ext", help="path of Blender's blender_ext.py (default: the one in the bpy wheel)")
    p.add_argument("--blender", help="also validate with this Blender program (a command, may include arguments)")
    args = p.parse_args(argv)
    check_output_folder(args.out_dir, "--out-dir")
    check_output_folder(args.wheel_cache, "--wheel-cache")
    try:
        build(args.out_dir, args.wheel_cache, args.blender_ext, args.blender)
    except ValueError as exc:  # a wheel name or the manifest: bad input (2)
        raise BadInput(str(exc)) from None


if __name__ == "__main__":
    sys.exit(main())
