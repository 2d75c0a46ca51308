"""What active stereo adds to an image's time: one interleaved run on the preset's own images.

Each image is first made as the preset makes it (``generate.render_drop``: scene, drop, photoreal
render, camera effects, amodal masks, annotations), then the active-stereo capture of the same
view runs (``ir_stereo.render_active_stereo``: the two IR renders with the projector, matching,
registration). Alternating the two on every image shares the machine's load between them. The
table prints wall and process-CPU seconds per image (CPU seconds hold better on a shared machine)
and the ratio stereo / image, which issue 34 wants at most 0.5.

    python benchmarks/stereo_cost.py                                   # default preset, D435, 4 images
    python benchmarks/stereo_cost.py --profile ensenso_n35 --images 2
    python benchmarks/stereo_cost.py --set camera.width_px=320 --set camera.height_px=240

Exit status 1 if the CPU ratio is above 0.5.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TARGET = 0.5


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def run(cfg, profile, images: int, samples: int | None = None) -> list:
    """[(image wall s, image CPU s, stereo wall s, stereo CPU s, valid share)] for the first ``images`` images."""
    from pipeline.blender.ir_stereo import IR_SAMPLES, render_active_stereo
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import load_libraries, render_drop

    libs = load_libraries(cfg)
    rows = []
    for job in plan_images(cfg)[:images]:
        res, iw, ic = _timed(lambda: next(render_drop(cfg, libs, [job])))
        import bpy

        built = _Built(bpy.context.scene)
        cap, sw, sc = _timed(lambda: render_active_stereo(built, res.spec, profile, job.seed, cfg,
                                                          rgb_depth=res.passes.depth,
                                                          samples=samples or IR_SAMPLES))
        rows.append((iw, ic, sw, sc, float((cap.depth > 0).mean())))
        print(f"image {job.image_id}: image {iw:.1f} s wall / {ic:.1f} s CPU, stereo {sw:.1f} / {sc:.1f} "
              f"(IR window {cap.window}), valid {rows[-1][4]:.3f}", flush=True)
    return rows


class _Built:
    """The part of a BuiltScene the capture reads: the scene render_drop built in."""

    def __init__(self, scene):
        self.scene = scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default=os.path.join(ROOT, "presets", "default.toml"))
    ap.add_argument("--profile", default="realsense_d435")
    ap.add_argument("--images", type=int, default=4)
    ap.add_argument("--samples", type=int, default=None, help="IR samples per view (default: ir_stereo.IR_SAMPLES)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = ap.parse_args(argv)
    from pipeline.cli import preset_config
    from pipeline.core.config.depth_profiles import load_profile

    cfg = preset_config(args.preset, args.set)
    profile = load_profile(args.profile, ROOT)
    rows = run(cfg, profile, args.images, args.samples)
    iw, ic, sw, sc = (sum(r[k] for r in rows) for k in range(4))
    n = len(rows)
    size = f"{cfg.camera.width_px}x{cfg.camera.height_px}"
    print(f"\n| per image ({n} images, {size}, {args.profile}) | wall s | CPU s |")
    print("|---|---|---|")
    print(f"| image as the preset makes it | {iw / n:.1f} | {ic / n:.1f} |")
    print(f"| active stereo | {sw / n:.1f} | {sc / n:.1f} |")
    print(f"| stereo / image | {sw / iw:.2f} | {sc / ic:.2f} |")
    ok = sc / ic <= TARGET
    print(f"{'within' if ok else 'ABOVE'} the target: active stereo adds {100 * sc / ic:.0f} % (CPU) to the "
          f"preset's time per image (at most {100 * TARGET:.0f} %)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
