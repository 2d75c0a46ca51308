"""docs/families.png: one bin of each procedural family, as the preset renders it.

Each family gets its own scene (``objects.families = [family]``, a handful of objects) of
the preset, labels, shading, colour and camera effects as they are, so the sheet shows the
look a dataset has. Re-run it to remake the picture (``make pictures`` does):

    python benchmarks/family_sheets.py                                  # default preset, 12 families
    python benchmarks/family_sheets.py --families can,box --size 320x240 --out /tmp/families.png
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments, preset_config
    from pipeline.core.config.config import FAMILIES

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p)
    p.add_argument("--families", default=",".join(FAMILIES), help="comma-separated families (default: all)")
    p.add_argument("--objects", default="8,10", help="objects per bin, MIN,MAX (default 8,10)")
    p.add_argument("--size", default="480x360", help="render size WxH (default 480x360)")
    p.add_argument("--columns", type=int, default=4)
    p.add_argument("--out", default="docs/families.png")
    args = p.parse_args(argv)

    import bpy
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    from pipeline.core.checks.pictures import save_picture, tile_grid
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_scene

    width, height = (int(v) for v in args.size.lower().split("x"))
    lo, hi = (int(v) for v in args.objects.split(","))
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    font = ImageFont.load_default(size=18)
    tiles = []
    for family in families:
        sets = args.set + [f'objects.families=["{family}"]', f"objects.count=[{lo},{hi}]",
                           f"camera.width_px={width}", f"camera.height_px={height}", "output.num_train=1",
                           "output.num_val=0"]
        cfg = preset_config(args.preset, sets)
        result = render_scene(cfg, load_libraries(cfg), plan_images(cfg)[0], bpy.context.scene)
        tile = Image.new("RGB", (width, height + 26), (255, 255, 255))
        tile.paste(Image.fromarray(np.asarray(result.passes.rgb)), (0, 0))
        ImageDraw.Draw(tile).text((6, height + 3), f"{family} ({len(result.record['annotations'])} objects)",
                                  fill=(0, 0, 0), font=font)
        tiles.append(tile)
        print(f"  {family}: rendered", flush=True)
    save_picture(tile_grid(tiles, min(args.columns, len(tiles)), 8), args.out)
    print(f"{args.out}: {len(tiles)} families, {width}x{height} each")
    return 0


if __name__ == "__main__":
    sys.exit(main())
