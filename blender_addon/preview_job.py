"""Render Preview's background job: render the Amodal Studio scene of a .blend with its masks.

    blender -b SCENE.blend --python-exit-code 1 --python preview_job.py -- PRESET OUT.npz
    python preview_job.py SCENE.blend PRESET OUT.npz          (under the bpy module)

The Render Preview operator writes the add-on's scene (as the artist left it, objects moved
or not) to a temporary .blend and runs this in another process, so Blender's UI keeps
running while Cycles renders. It prints ``[n/2] <what>`` progress lines and writes
``OUT.npz`` (rgb, instance_ids, pass_indices, amodal) atomically. Exit 2: the file holds
no built scene or the preset is bad; 1: the render failed.
"""

import importlib
import os
import sys


def _addon():
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, os.path.dirname(here))
    return importlib.import_module(os.path.basename(here))


def main(argv) -> int:
    import bpy
    import numpy as np

    if len(argv) == 3:
        blend, preset, out = argv
        bpy.ops.wm.open_mainfile(filepath=blend)
    elif len(argv) == 2:
        preset, out = argv
    else:
        print("error: usage: preview_job.py [SCENE.blend] PRESET OUT.npz", file=sys.stderr)
        return 2
    name = _addon().__name__
    preview = importlib.import_module(f"{name}.preview")
    studio = importlib.import_module(f"{name}.studio")
    pl = importlib.import_module(f"{name}._pipeline")
    config, passes = pl.pipeline("core.config"), pl.pipeline("blender.passes")
    try:
        cfg = config.load_preset(preset)
        scene = studio.find_studio()
        if scene is None:
            raise ValueError("the file holds no Amodal Studio scene: press Build Scene")
        built = preview.find_built_scene(scene)
    except (config.ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("[0/2] Rendering the image", flush=True)
    with preview.only_built_rendered(scene, built), passes.settings_preserved(scene):
        rgb, ids, _depth = passes.render_photoreal(built, cfg.render)
        print("[1/2] Rendering the masks", flush=True)
        keys, amodal = passes.render_amodal(built, cfg.render)
    tmp = out + ".part.npz"
    np.savez(tmp, rgb=rgb, instance_ids=ids, pass_indices=np.asarray(keys, np.int64), amodal=amodal)
    os.replace(tmp, out)
    print("[2/2] Done", flush=True)
    return 0


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        code = main(args)
    except Exception as exc:  # a render failure: say what broke
        import traceback

        traceback.print_exc()
        print(f"error: preview failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.exit(code)
