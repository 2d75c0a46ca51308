"""Take a documentation picture of the add-on in the real Blender 4.3 GUI (under Xvfb, 1600x900).

    .venv/bin/python tests/addon/picture.py browser OUT.png --dataset DIR [--image N]
    .venv/bin/python tests/addon/picture.py scene OUT.png [--preset PRESET] [--image N]

``browser``: the dataset browser on the dataset folder DIR (which must lie inside the
repository, the only folder the real Blender sees), showing image N or, by default, the image
whose objects are most occluded, so that the hatching of hidden parts shows. The panel's folder
field shows DIR relative to the repository, no machine path. ``scene``: Build Scene and Render
Preview of image N (default 1) of PRESET (default presets/quick.toml). Both start from
Blender's factory start-up file in its default layout, as a new user does; the extension is
built from this checkout and installed in a private user folder under build/pictures/.

Exit codes: 0 written, 1 the session failed, 2 bad input. Needs shared/tools/real-blender.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import uuid

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REAL_BLENDER = os.environ.get("AMODAL_REAL_BLENDER", os.path.join(ROOT, "..", "shared", "tools", "real-blender"))
HERE = os.path.relpath(os.path.dirname(os.path.abspath(__file__)), ROOT)


def _run(argv, **kw):
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, **kw)


def take(mode: str, out: str, dataset: str = "", preset: str = "", image: int = 0, timeout_s: int = 900) -> dict:
    """Write the picture to ``out``; returns what the session recorded. Raises RuntimeError on failure."""
    scratch = os.path.join(ROOT, "build", "pictures", uuid.uuid4().hex[:8])
    os.makedirs(scratch)
    try:
        proc = _run([sys.executable, "-m", "blender_addon.build", "--out-dir", os.path.join(scratch, "dist")],
                    timeout=900)
        if proc.returncode != 0:
            raise RuntimeError(f"extension build failed: {(proc.stdout + proc.stderr)[-2000:]}")
        zip_path = next(os.path.join(scratch, "dist", f) for f in os.listdir(os.path.join(scratch, "dist"))
                        if f.endswith("linux_x64.zip"))
        env = dict(os.environ, BLENDER_USER_RESOURCES=os.path.join(scratch, "user"))
        proc = _run([REAL_BLENDER, "--command", "extension", "install-file", "-r", "user_default", "-e",
                     os.path.relpath(zip_path, ROOT)], env=env, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"extension install failed: {(proc.stdout + proc.stderr)[-2000:]}")
        blend = os.path.join(scratch, "start.blend")
        _run([REAL_BLENDER, "-b", "--factory-startup", "--python-expr",
              f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={blend!r})"], env=env, check=True, timeout=300)
        marker, shot, ready = (os.path.join(scratch, n) for n in ("marker.json", "shot.png", "ready"))
        env.update(AMODAL_GUI_MARKER=marker, AMODAL_GUI_READY=ready, AMODAL_PICTURE_MODE=mode,
                   AMODAL_PICTURE_DATASET=dataset, AMODAL_PICTURE_PRESET=preset, AMODAL_PICTURE_IMAGE=str(image))
        proc = _run([REAL_BLENDER, "--gui-shot-when", os.path.relpath(ready, ROOT), os.path.relpath(shot, ROOT),
                     str(timeout_s), "--enable-event-simulate", os.path.relpath(blend, ROOT),
                     "--python", os.path.join(HERE, "picture_session.py")], env=env, timeout=timeout_s + 120)
        seen = {}
        if os.path.isfile(marker):
            with open(marker) as fh:
                seen = json.load(fh)
        if proc.returncode != 0 or seen.get("errors") or seen.get("tracebacks") or not os.path.isfile(shot):
            log = open(marker + ".log", errors="replace").read()[-2000:] if os.path.isfile(marker + ".log") else ""
            raise RuntimeError(f"the GUI session failed (exit {proc.returncode}): {seen.get('errors')} "
                               f"{seen.get('tracebacks')} {proc.stderr[-1000:]} {log}")
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        shutil.copyfile(shot, out + ".part")
        os.replace(out + ".part", out)
        return seen
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", choices=("browser", "scene"))
    p.add_argument("out", help="the PNG to write")
    p.add_argument("--dataset", help="browser: the dataset folder to show (inside the repository)")
    p.add_argument("--preset", default="", help="scene: the preset to build (default presets/quick.toml)")
    p.add_argument("--image", type=int, default=0, help="the image to show (1-based; default: see above)")
    p.add_argument("--timeout", type=int, default=900, help="seconds the GUI session may take")
    args = p.parse_args(argv)
    dataset = ""
    if args.mode == "browser":
        if not args.dataset:
            print("error: --dataset: the browser picture needs a dataset folder", file=sys.stderr)
            return 2
        path = os.path.realpath(args.dataset)
        if not os.path.isdir(os.path.join(path, "annotations")):
            print(f"error: --dataset: {args.dataset} is not a dataset folder (no annotations/ in it)", file=sys.stderr)
            return 2
        if not path.startswith(os.path.realpath(ROOT) + os.sep):
            print(f"error: --dataset: {args.dataset} lies outside the repository {ROOT}, which is all the real "
                  "Blender sees", file=sys.stderr)
            return 2
        dataset = os.path.relpath(path, os.path.realpath(ROOT)) + os.sep
    preset = ""
    if args.preset:
        preset = os.path.relpath(os.path.realpath(args.preset), os.path.realpath(ROOT))
        if not os.path.isfile(args.preset) or preset.startswith(".."):
            print(f"error: --preset: {args.preset} is not a file inside the repository", file=sys.stderr)
            return 2
    if args.image < 0:
        print("error: --image: must be 1 or more", file=sys.stderr)
        return 2
    try:
        seen = take(args.mode, args.out, dataset=dataset, preset=preset, image=args.image, timeout_s=args.timeout)
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {seen.get('shown') or seen.get('editor')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
