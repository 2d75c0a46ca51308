"""Vendor the pipeline's Python packages for a Blender program's own Python.

``blender -b --python pipeline/render.py`` runs inside Blender's Python (3.11 for
official 4.2-5.0 builds, the system's Python for distribution builds), which bundles
numpy but not trimesh, pycocotools or Pillow. This asks the Blender
program for its Python version and installs matching binary wheels into
``.blender-deps/py<major><minor>``, where ``pipeline/render.py`` looks first::

    python -m pipeline.deps --blender /path/to/blender
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys

from .core.base.runner import ArgumentParser, BadInput, run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = os.path.join(ROOT, "blender_manifest.toml")


def pinned_packages(manifest: str = MANIFEST) -> tuple:
    """``name==version`` of every wheel the extension manifest lists: the one place versions are pinned.

    Not OpenEXR (its wheel crashes a Blender that links its own OpenEXR) and not scipy (the
    pipeline's hulls are plain numpy): the manifest lists neither.
    """
    import tomllib

    with open(manifest, "rb") as fh:
        wheels = tomllib.load(fh).get("wheels", [])
    pins = {}
    for w in wheels:
        dist, version = os.path.basename(w).split("-")[:2]
        pins.setdefault(dist.lower(), version)
        if pins[dist.lower()] != version:
            raise ValueError(f"{manifest}: {dist} is pinned twice ({pins[dist.lower()]} and {version})")
    return tuple(f"{d}=={v}" for d, v in sorted(pins.items()))


def blender_python_version(blender: list[str]) -> tuple[int, int, str]:
    """(major, minor, numpy version) of the Python inside a Blender program."""
    expr = "import sys, numpy; print('AMODAL-PY', sys.version_info[0], sys.version_info[1], numpy.__version__)"
    out = subprocess.run([*blender, "-b", "--factory-startup", "--python-expr", expr],
                         capture_output=True, text=True, timeout=300)
    m = re.search(r"AMODAL-PY (\d+) (\d+) (\S+)", out.stdout)
    if not m:
        raise RuntimeError(f"could not run {' '.join(blender)}: {out.stderr.strip()[-500:]}")
    return int(m.group(1)), int(m.group(2)), m.group(3)


def vendor(major: int, minor: int, numpy_version: str, target: str | None = None) -> str:
    target = target or os.path.join(ROOT, ".blender-deps", f"py{major}{minor}")
    pkgs = list(pinned_packages())
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--upgrade", "--no-deps", "--only-binary=:all:",
           "--python-version", f"{major}.{minor}", "--implementation", "cp", "--target", target, *pkgs]
    print("+", " ".join(shlex.quote(c) for c in cmd), flush=True)
    subprocess.run(cmd, check=True)
    return target


def main(argv=None) -> int:
    """The vendoring command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_vendor, argv, what="vendoring")


def _vendor(argv) -> None:
    p = ArgumentParser(prog="python -m pipeline.deps", description=__doc__.split("\n\n")[0])
    p.add_argument("--blender", default="blender", help="Blender program (a command, may include arguments)")
    p.add_argument("--python-version", help="skip asking Blender: vendor for this X.Y")
    args = p.parse_args(argv)
    # A flag or the Blender program it names is bad input (2); pip failing is a failure (1).
    try:
        if args.python_version:
            try:
                major, minor = (int(x) for x in args.python_version.split("."))
            except ValueError:
                raise ValueError(f"--python-version: expected X.Y such as 3.11, got {args.python_version!r}") from None
            numpy_version = "2"
        else:
            major, minor, numpy_version = blender_python_version(shlex.split(args.blender))
    except (ValueError, RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        raise BadInput(exc if not isinstance(exc, OSError) else f"--blender {args.blender}: {exc.strerror}") from None
    print(f"Blender's Python is {major}.{minor} with numpy {numpy_version}")
    print(f"vendored into {vendor(major, minor, numpy_version)}")


if __name__ == "__main__":
    sys.exit(main())
