"""docs/camera_effects.png: one crop of a rendered bin under each camera effect.

Renders one image of the preset with the camera effects off, then applies each effect of
``pipeline/core/sensors/camera_effects.py`` alone to the same pixels (strong settings, so that a
small crop shows them; the label under each crop gives the setting), and the preset's own
camera last. Re-run it to remake the picture:

    python benchmarks/camera_effects_picture.py                       # default preset, 640x480
    python benchmarks/camera_effects_picture.py --set render.samples=16 --out /tmp/effects.png
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

# (caption, [sensor] overrides from everything off)
PANELS = [
    ("rendered (no camera)", {}),
    ("noise: gain 16", {"noise": True, "gain": (16.0, 16.0)}),
    ("defocus: f/1.4 at the floor", {"f_number": 1.4, "focus_distance_m": "floor"}),
    ("white balance off by 15 %", {"white_balance_error": 0.15}),
    ("vignetting: full cos^4", {"vignetting": 1.0}),
    ("JPEG quality 15", {"jpeg_quality": 15}),
    ("the preset's camera", None),
]


def sensor_for(base, overrides: dict, depth: np.ndarray):
    """The preset's [sensor] with every effect off, then ``overrides`` (None: the preset's own)."""
    from pipeline.core.config.config import Range

    if overrides is None:
        return base
    off = dataclasses.replace(base, enabled=True, noise=False, f_number=0.0, vignetting=0.0,
                              white_balance_error=0.0, jpeg_quality=0)
    values = {}
    for key, value in overrides.items():
        if key == "focus_distance_m" and value == "floor":
            far = float(np.percentile(depth[np.isfinite(depth)], 90))
            value = (far, far)
        values[key] = Range(*value) if isinstance(value, tuple) else value
    return dataclasses.replace(off, **values)


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments, preset_config

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p)
    p.add_argument("--image", type=int, default=1, help="which image of the preset's plan (default 1)")
    p.add_argument("--crop", type=int, default=200, help="crop width, px of the render (default 200)")
    p.add_argument("--out", default="docs/camera_effects.png")
    args = p.parse_args(argv)

    import bpy
    from PIL import Image, ImageDraw, ImageFont

    from pipeline.core.sensors.camera_effects import apply_camera_effects
    from pipeline.core.checks.pictures import save_picture, tile_grid
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_scene

    cfg = preset_config(args.preset, args.set)
    bare = cfg.replace(sensor={"enabled": False})
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    job = plan_images(bare)[args.image - 1]
    result = render_scene(bare, load_libraries(bare), job, bpy.context.scene)
    rgb, depth, camera = result.passes.rgb, result.passes.depth, result.spec.camera
    h, w = rgb.shape[:2]
    cw = min(args.crop, w)
    ch = int(round(cw * 3 / 4))
    ids = result.passes.instance_ids
    ys, xs = np.nonzero(ids > 0)
    cy, cx = (int(np.median(ys)), int(np.median(xs))) if len(ys) else (h // 2, w // 2)
    y0, x0 = int(np.clip(cy - ch // 2, 0, h - ch)), int(np.clip(cx - cw // 2, 0, w - cw))
    scale = max(1, 300 // cw)
    font = ImageFont.load_default(size=14) if hasattr(ImageFont, "FreeTypeFont") else ImageFont.load_default()
    tiles = []
    for caption, overrides in PANELS:
        sensor = sensor_for(cfg.sensor, overrides, depth)
        out = apply_camera_effects(rgb, depth, camera, sensor, job.seed)
        if caption.startswith("vignetting"):  # the falloff needs the whole frame
            crop = np.asarray(Image.fromarray(out).resize((cw, int(round(cw * h / w)))))
            crop = np.pad(crop, ((0, ch - crop.shape[0]), (0, 0), (0, 0)), constant_values=255)
        else:
            crop = out[y0:y0 + ch, x0:x0 + cw]
        tile = Image.fromarray(crop).resize((cw * scale, ch * scale), Image.NEAREST)
        canvas = Image.new("RGB", (tile.size[0], tile.size[1] + 22), (255, 255, 255))
        canvas.paste(tile, (0, 0))
        ImageDraw.Draw(canvas).text((4, tile.size[1] + 3), caption, fill=(0, 0, 0), font=font)
        tiles.append(canvas)
    save_picture(tile_grid(tiles, 4, 6), args.out)
    print(f"{args.out}: {len(tiles)} crops of image {job.image_id} ({w}x{h}, crop {cw}x{ch} at x {x0}, y {y0})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
