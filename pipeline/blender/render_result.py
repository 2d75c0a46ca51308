"""Render a scene and read the Render Result back as arrays: its passes through a multilayer
EXR, its image through the 8-bit PNG the dataset stores.

Both go through files because that is how Blender writes a Render Result with its passes
and with the scene's colour management applied; the files live in a temporary folder and
are deleted once read.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.run.quiet import blender_quiet
from ..core.sensors.exr import read_exr

__all__ = ["render_to_arrays", "save_exr", "save_png", "read_render_exr", "set_border"]


def save_exr(scene, path: str, half: bool = False) -> None:
    """The Render Result as an uncompressed multilayer EXR (every pass), 32-bit or ``half`` floats."""
    s = scene.render.image_settings
    if hasattr(s, "media_type"):  # Blender 5.0 split media type from file format
        s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "16" if half else "32"
    s.exr_codec = "NONE"  # a temporary file: no time spent compressing it
    bpy.data.images["Render Result"].save_render(filepath=path, scene=scene)


def save_png(scene, path: str, image=None, bits: int = 8) -> None:
    """The Render Result (or ``image``) as the 8-bit PNG the dataset stores, through the scene's
    colour management (dithered, as the scene says); ``bits=16`` keeps finer steps, undithered."""
    s = scene.render.image_settings
    if hasattr(s, "media_type"):
        s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = str(bits)
    s.compression = 15
    (image or bpy.data.images["Render Result"]).save_render(filepath=path, scene=scene)


# Blender 4.x names passes in files by their short names ("IndexOB", "DiffCol"); 5.0 by their
# long ones ("Object Index", "Diffuse Color"): the long names are the ones returned.
_PASS_ALIASES = {"IndexOB.X": "Object Index.X",
                 **{f"{short}.{c}": f"{long}.{c}" for short, long in (("DiffCol", "Diffuse Color"),
                                                                      ("GlossCol", "Glossy Color"),
                                                                      ("TransCol", "Transmission Color"))
                    for c in "RGB"}}


def read_render_exr(path: str) -> dict:
    """{"<pass>.<channel>": (H, W) array} from a Blender multilayer EXR, view layer name dropped."""
    out = {}
    for name, a in read_exr(path).items():
        key = name.split(".", 1)[1] if "." in name else name
        out[_PASS_ALIASES.get(key, key)] = a
    return out


def render_to_arrays(scene, tmpdir: str, tag: str, png: bool = False, half: bool = False):
    """Render ``scene`` as it is set up. Returns (passes, rgb): every pass as
    {"<pass>.<channel>": (H, W) float array}, and with ``png`` the (H, W, 3) uint8 display-referred
    image (else None). ``half`` writes the passes as half floats (exact for small integers)."""
    with blender_quiet():  # a Blender program's Fra: status lines; the first render's GPU probe
        bpy.ops.render.render(write_still=False, scene=scene.name)
    exr = os.path.join(tmpdir, f"{tag}.exr")
    save_exr(scene, exr, half)
    channels = read_render_exr(exr)
    os.unlink(exr)
    rgb = None
    if png:
        path = os.path.join(tmpdir, f"{tag}.png")
        save_png(scene, path)
        from PIL import Image

        with Image.open(path) as im:
            rgb = np.array(im.convert("RGB"))
        os.unlink(path)
    return channels, rgb


def set_border(scene, box) -> None:
    """Render only inclusive pixel box ``box`` (x0, y0, x1, y1), rows from the top; the Render
    Result then holds just that box."""
    r = scene.render
    W, H = r.resolution_x, r.resolution_y
    x0, y0, x1, y1 = box
    # Blender's border runs bottom-up in [0, 1] and is cut to whole pixels by truncation;
    # a quarter-pixel offset lands every edge inside the intended pixel whichever way it rounds.
    r.border_min_x, r.border_max_x = (x0 + 0.25) / W, (x1 + 1.25) / W
    r.border_min_y, r.border_max_y = (H - 1 - y1 + 0.25) / H, (H - y0 + 0.25) / H
    r.border_max_x, r.border_max_y = min(r.border_max_x, 1.0), min(r.border_max_y, 1.0)
    r.use_border, r.use_crop_to_border = True, True
