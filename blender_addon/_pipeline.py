"""Find the pipeline package and its files in either layout the add-on runs from.

Installed as an extension, the zip's root is this add-on and ``pipeline/`` and ``presets/``
are folders beside this file, so the pipeline is the subpackage
``bl_ext.<repo>.amodal_studio.pipeline``. In the repository, ``blender_addon/`` and
``pipeline/`` are sibling top-level packages. Every pipeline import in the add-on goes
through :func:`pipeline`, so the same code works in both.
"""

from __future__ import annotations

import importlib
import os
import sys

__all__ = ["BUNDLED", "ROOT", "pipeline", "presets_dir", "render_script"]

_HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.isfile(os.path.join(_HERE, "pipeline", "__init__.py"))
ROOT = _HERE if BUNDLED else os.path.dirname(_HERE)  # the folder holding pipeline/ and presets/


def pipeline(module: str = ""):
    """Import ``pipeline.<module>`` (e.g. ``"core.config.config"``) from the layout in use."""
    if BUNDLED:
        name = f"{__package__}.pipeline"
    else:
        if not os.path.isfile(os.path.join(ROOT, "pipeline", "__init__.py")):
            raise ImportError(f"Amodal Studio: no pipeline package next to {_HERE} or in {ROOT}")
        if ROOT not in sys.path:
            sys.path.insert(0, ROOT)
        name = "pipeline"
    mod = importlib.import_module(f"{name}.{module}" if module else name)
    where = os.path.abspath(mod.__file__)
    if not where.startswith(os.path.join(ROOT, "pipeline") + os.sep):
        raise ImportError(f"Amodal Studio: 'pipeline' resolves to {where}, not the one in {ROOT}")
    return mod


def presets_dir() -> str:
    return os.path.join(ROOT, "presets")


def render_script() -> str:
    """``pipeline/render.py``, the batch command the Generate Dataset operator runs."""
    return os.path.join(ROOT, "pipeline", "render.py")
