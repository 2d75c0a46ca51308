"""Render a dataset from a preset.

Runs the same way inside Blender and with the ``bpy`` module::

    blender -b --python pipeline/render.py -- --preset presets/quick.toml --out out/quick
    python pipeline/render.py --preset presets/quick.toml --out out/quick

The installed package's ``amodal-render`` is the same command (``pipeline.cli.main``). This
file edits ``sys.path`` (:func:`find_dependencies`), as only the add-on's Blender-side loaders
(``blender_addon/_pipeline.py``, ``preview_job.py``) also do: a Blender program runs it with
its own Python, where the package is not installed, so it puts its own repository (and the
packages ``make blender-deps`` vendored) on the path itself. Benchmarks that run inside
Blender load this file for the same bootstrap.
"""

import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def find_dependencies() -> None:
    """Put the repository and any vendored packages for this Python on sys.path.

    A Blender program runs its own Python (3.11 for official 4.2-5.0 builds, the system's
    elsewhere), which may lack trimesh, pycocotools or Pillow: ``make blender-deps``
    installs them into ``.blender-deps/py<major><minor>``.
    """
    sys.path.insert(0, _ROOT)
    vendored = os.path.join(_ROOT, ".blender-deps", f"py{sys.version_info.major}{sys.version_info.minor}")
    if os.path.isdir(vendored):
        sys.path.insert(1, vendored)
    missing = []
    for module in ("numpy", "trimesh", "pycocotools", "PIL"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if missing:
        print(f"error: this Python ({sys.executable}, {sys.version.split()[0]}) lacks {', '.join(missing)}; "
              f"run 'make blender-deps BLENDER=<path to blender>' or pip install them into it",
              file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    find_dependencies()
    from pipeline.cli import main

    sys.exit(main())
