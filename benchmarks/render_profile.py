"""Where a photoreal render's time goes: samples against everything else a setting could cut.

Builds and drops one scene of the preset, then renders it undenoised without adaptive
sampling (so every pixel gets every sample) at several sample counts, and at one sample
count with one part of the scene changed at a time: every object's material swapped for a
plain diffuse one, the world removed, the area lights hidden, fewer transmission, glossy
or diffuse bounces, persistent data. Prints render CPU seconds (all threads) and wall
seconds per row; CPU seconds hold better on a shared machine.

    python benchmarks/render_profile.py                                   # default preset, 640x480
    python benchmarks/render_profile.py --set camera.width_px=320 --set camera.height_px=240
    real-blender -b --python benchmarks/render_profile.py -- --samples 1,16,64

It answers "is the time in the samples, or in something a setting could switch off?"
(docs/history/render-speed.md, "Where the render time goes").
"""

from __future__ import annotations

import argparse
import runpy
import sys
import time
from pathlib import Path

if __name__ == "__main__":  # also run inside a Blender program, where the package is not installed
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "pipeline" / "render.py"))["find_dependencies"]()


def _counts(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of sample counts") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: sample counts must be at least 1")
    return out


def main(argv=None) -> int:
    from pipeline.cli import add_preset_arguments

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_preset_arguments(p, set_help="override a preset value (e.g. camera.width_px=320)")
    p.add_argument("--samples", type=_counts, default=[1, 4, 16, 64],
                   help="sample counts of the scaling rows (default 1,4,16,64)")
    p.add_argument("--change-samples", type=int, default=16,
                   help="sample count of the one-change-at-a-time rows (default 16)")
    if argv is None and "--" in sys.argv:  # inside Blender: our arguments follow "--"
        argv = sys.argv[sys.argv.index("--") + 1:]
    args = p.parse_args(argv)

    import bpy

    from benchmarks.render_cost import load_config
    from pipeline.blender.cycles import Sampling, configure_photoreal
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import build_and_drop, load_libraries

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    try:
        cfg = load_config(args.preset, args.set, None)
    except Exception as exc:
        raise SystemExit(f"error: {exc}")
    job = plan_images(cfg.replace(output={"num_train": 1, "num_val": 0}))[0]
    spec, built, _ = build_and_drop(cfg, load_libraries(cfg), job, bpy.context.scene)
    scene = built.scene
    print(f"Blender {bpy.app.version_string}; one scene of {args.preset}, {cfg.camera.width_px}x"
          f"{cfg.camera.height_px}, {len(spec.objects)} objects; the photoreal settings, undenoised, "
          f"no adaptive sampling", flush=True)
    print("| render | samples | CPU s | wall s |\n|---|---|---|---|", flush=True)

    def render(name: str, samples: int, changes=()) -> float:
        """One render with the photoreal settings and ``changes`` ((owner, attribute, value)
        triples) applied on top, each put back afterwards: one change per row, not a sum."""
        configure_photoreal(scene, cfg.render, Sampling(samples))
        saved = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in changes]
        for owner, attr, value in changes:
            setattr(owner, attr, value)
        try:
            w, c = time.perf_counter(), time.process_time()
            bpy.ops.render.render(write_still=False)
            cpu = time.process_time() - c
        finally:
            for owner, attr, value in reversed(saved):
                setattr(owner, attr, value)
        print(f"| {name} | {samples} | {cpu:.2f} | {time.perf_counter() - w:.2f} |", flush=True)
        return cpu

    render("warm-up (not counted)", 1)
    for n in args.samples:
        render("as built", n)
    n = args.change_samples
    base = render("as built", n)
    configure_photoreal(scene, cfg.render, Sampling(n))  # the values the rows name
    c = scene.cycles
    lights = [o for o in scene.objects if o.type == "LIGHT" and not o.hide_render]
    plain = bpy.data.materials.new("render_profile_plain")
    slots = [slot for o in scene.objects if o.type == "MESH" for slot in o.material_slots]
    rows = [(f"transmission bounces 2 (of {c.transmission_bounces}, max {c.max_bounces})",
             [(c, "transmission_bounces", 2)]),
            (f"glossy bounces 1 (of {c.glossy_bounces})", [(c, "glossy_bounces", 1)]),
            (f"diffuse bounces 1 (of {c.diffuse_bounces})", [(c, "diffuse_bounces", 1)]),
            ("persistent data", [(scene.render, "use_persistent_data", True)]),
            (f"{len(lights)} area lights hidden", [(o, "hide_render", True) for o in lights]),
            ("no world", [(scene, "world", None)]),
            ("every material plain diffuse", [(slot, "material", plain) for slot in slots])]
    cpu = {name: render(name, n, changes) for name, changes in rows}
    fastest = min(cpu, key=cpu.get)
    print(f"fastest change: {fastest}, {cpu[fastest] / base:.2f}x the CPU seconds of the scene as built",
          flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
