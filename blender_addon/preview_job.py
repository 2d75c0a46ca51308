"""Render Preview's background job: render the Amodal Studio scene of a .blend with its masks.

    blender -q -b --python-exit-code 1 --python preview_job.py -- SCENE.blend PRESET OUT.npz
    python preview_job.py SCENE.blend PRESET OUT.npz          (under the bpy module)

The Render Preview operator writes the add-on's scene (as the artist left it, objects moved
or not) to a temporary .blend and runs this in another process, so Blender's UI keeps
running while Cycles renders. The .blend holds only that scene (``bpy.data.libraries.write``):
its scenes are appended here, because Blender opens such a partial file only with "Warning:
Library file, loading empty scene". It prints ``[n/2] <what>`` progress lines and writes
``OUT.npz`` (rgb, instance_ids, pass_indices, amodal; with a ``[depth_sensor]`` other than ideal,
sensor_depth and ideal_depth too) atomically. Exit status
(``pipeline.core.base.runner``): 2 the file holds no built scene or the preset is bad; 1 the
render failed.
"""

import importlib
import os
import sys
from types import SimpleNamespace


def _addon():
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, os.path.dirname(here))
    return importlib.import_module(os.path.basename(here))


runner = importlib.import_module(f"{_addon().__name__}._pipeline").pipeline("core.base.runner")  # exit codes
BadInput = runner.BadInput


def _as_the_camera_delivers(cfg, scene, rgb, depth, studio, pl):
    """The batch command's camera effects ([sensor]) on the preview's RGB, drawn from the seed of the
    image Build Scene built, so that the preview shows the pixels the dataset would hold."""
    image_id = studio.built_image_id(scene)
    job = next((j for j in pl.pipeline("core.scene.plan").plan_images(cfg) if j.image_id == image_id), None)
    if job is None:  # a scene built before image ids were recorded: no seed to draw from
        return rgb
    cam = scene.camera.data  # the camera as the artist left it
    spec = SimpleNamespace(focal_mm=cam.lens, sensor_width_mm=cam.sensor_width, width=scene.render.resolution_x,
                           height=scene.render.resolution_y)
    return pl.pipeline("core.sensors.camera_effects").apply_camera_effects(rgb, depth, spec, cfg.sensor, job.seed)


def _built_view(cfg, scene, studio, pl):
    """(SceneSpec, seed) of the image Build Scene built, seen from the camera as the artist left it;
    None for a scene built before image ids were recorded (no seed, no materials to read)."""
    image_id = studio.built_image_id(scene)
    job = next((j for j in pl.pipeline("core.scene.plan").plan_images(cfg) if j.image_id == image_id), None)
    if job is None:
        return None
    import dataclasses

    import numpy as np

    spec = pl.pipeline("core.scene.sampling").sample_view(cfg, pl.pipeline("generate").load_libraries(cfg)[job.split], job)
    cam = scene.camera
    M = np.array(cam.matrix_world)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0) @ pl.pipeline("core.camera.geometry").BLENDER_FROM_CV
    camera = dataclasses.replace(spec.camera, position=tuple(M[:3, 3]), R_world_from_cam=tuple(map(tuple, R)),
                                 focal_mm=cam.data.lens, sensor_width_mm=cam.data.sensor_width,
                                 width=scene.render.resolution_x, height=scene.render.resolution_y,
                                 calibrated_K=None, dist=(), distortion_applied=False)  # what was rendered: a pinhole
    return dataclasses.replace(spec, camera=camera), job.seed


def main(argv) -> int:
    if argv in (["-h"], ["--help"]):
        print(__doc__.strip())
        return 0
    if len(argv) not in (2, 3):
        raise BadInput("usage: preview_job.py [SCENE.blend] PRESET OUT.npz")
    import bpy
    import numpy as np

    name = _addon().__name__
    studio = importlib.import_module(f"{name}.studio")
    scenes = list(bpy.data.scenes)
    if len(argv) == 3:
        blend, preset, out = argv
        if not os.path.isfile(blend):
            raise BadInput(f"{blend}: no such .blend file")
        with bpy.data.libraries.load(blend, link=False) as (theirs, ours):
            ours.scenes = list(theirs.scenes)
        scenes = list(ours.scenes)
    else:
        preset, out = argv
    preview = importlib.import_module(f"{name}.preview")
    pl = importlib.import_module(f"{name}._pipeline")
    config, passes = pl.pipeline("core.config.config"), pl.pipeline("blender.passes")
    cfg = config.load_preset(preset)
    scene = next((s for s in scenes if s.get(studio.SCENE_TAG)), None)
    if scene is None:
        raise BadInput("the file holds no Amodal Studio scene: press Build Scene")
    try:
        built = preview.find_built_scene(scene)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    print("[0/2] Rendering the image", flush=True)
    sensor = pl.pipeline("blender.sensor_depth")
    extra = {}
    with preview.only_built_rendered(scene, built), passes.settings_preserved(scene):
        rgb, channels = passes.render_photoreal_passes(built, cfg.render, sensor=sensor.wants_sensor_passes(cfg))
        ids = np.rint(channels["Object Index.X"]).astype(np.int32)
        depth = channels["Depth.Z"].astype(np.float32)
        rgb = _as_the_camera_delivers(cfg, scene, rgb, depth, studio, pl)
        view = _built_view(cfg, scene, studio, pl)
        if cfg.depth_sensor.kind != "ideal" and view is not None:
            print("[0/2] Simulating the depth sensor", flush=True)
            spec, seed = view
            extra["sensor_depth"] = sensor.render_sensor_depth(built, spec, cfg, seed, channels)
            extra["ideal_depth"] = np.where(depth < 1e9, depth, 0).astype(np.float32)
        print("[1/2] Rendering the masks", flush=True)
        keys, amodal = passes.render_amodal(built, cfg.render)
    tmp = out + ".part.npz"
    np.savez(tmp, rgb=rgb, instance_ids=ids, pass_indices=np.asarray(keys, np.int64), amodal=amodal, **extra)
    os.replace(tmp, out)
    print("[2/2] Done", flush=True)
    return 0


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    code = runner.run(main, args, what="preview")
    sys.stdout.flush()
    sys.exit(code)
