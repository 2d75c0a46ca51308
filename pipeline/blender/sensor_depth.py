"""The ``[depth_sensor]``'s depth image for one rendered view: the one hook ``generate.py`` calls.

``render_sensor_depth`` dispatches on the kind: ``ideal`` gives None (nothing extra is
written); ``tof`` simulates a time-of-flight camera from the photoreal render's own passes
(``pipeline/core/sensors/tof.py``), plus one 1-sample pass behind the clear objects when the view has
any; ``active_stereo`` renders the two IR views (``ir_stereo.py``, where this build has it).
Every result is (H, W) float32 z-depth in the RGB camera's pinhole render canvas, metres, 0 =
invalid; ``generate`` remaps it through a calibrated lens like the ideal depth, so the stored
image is registered to the RGB image (same size and K).
"""

from __future__ import annotations

import tempfile

import numpy as np

from ..core.config.depth_profiles import profile_for
from ..core.scene.sampling import depth_sensor_rng
from ..core.sensors.tof import DIELECTRIC_F0, ToFSurfaces, simulate_tof
from .amodal import AnnotationRender
from .render_result import render_to_arrays, set_border

__all__ = ["wants_sensor_passes", "render_sensor_depth", "tof_surfaces"]

_LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear RGB


def wants_sensor_passes(cfg) -> bool:
    """Whether the photoreal render must add ``passes.SENSOR_PASSES`` for this config's sensor."""
    return cfg.depth_sensor.kind == "tof"


def _rgb(ch: dict, name: str) -> np.ndarray:
    return np.stack([ch[f"{name}.{c}"] for c in "RGB"], axis=-1).astype(np.float64)


def _luma(ch: dict, name: str) -> np.ndarray:
    return _rgb(ch, name) @ _LUMA


def _material_maps(spec, ids: np.ndarray):
    """(roughness, metallic) per pixel from the scene spec's materials (Object Index 0: the bin's)."""
    n = max([o.pass_index for o in spec.objects] + [0]) + 1
    rough, metal = np.full(n, spec.bin.material.roughness), np.full(n, spec.bin.material.metallic)
    for o in spec.objects:
        rough[o.pass_index], metal[o.pass_index] = o.material.roughness, o.material.metallic
    idx = np.clip(ids, 0, n - 1)
    return rough[idx], metal[idx]


def tof_surfaces(ch: dict, spec, with_clear: bool = True) -> ToFSurfaces:
    """The first surface of each pixel, from a render's passes (Depth, Object Index, Normal, Diffuse,
    Glossy and Transmission Color) and the spec's materials.

    Normals come in world space (Cycles' Normal pass) and go to the camera frame. The specular
    reflectance is a dielectric's F0 on non-metals and the glossy colour on metals.
    """
    cam = spec.camera
    R_cw = np.asarray(cam.R_world_from_cam, float).T
    ids = np.rint(ch["Object Index.X"]).astype(np.int32)
    n_world = np.stack([ch[f"Normal.{c}"] for c in "XYZ"], axis=-1).astype(np.float64)
    n_cam = n_world @ R_cw.T
    n_cam /= np.maximum(np.linalg.norm(n_cam, axis=-1, keepdims=True), 1e-9)
    rough, metal = _material_maps(spec, ids)
    gloss = _luma(ch, "Glossy Color")
    specular = DIELECTRIC_F0 + metal * np.clip(gloss - DIELECTRIC_F0, 0.0, 1.0)
    z = ch["Depth.Z"].astype(np.float64)
    clear = np.clip(_luma(ch, "Transmission Color"), 0.0, 1.0) if with_clear and "Transmission Color.R" in ch else None
    return ToFSurfaces(z=np.where(z < 1e9, z, np.inf), normal=n_cam, albedo=np.clip(_luma(ch, "Diffuse Color"), 0, 1),
                       specular=specular, roughness=rough, clear=clear)


def _clear_objects(built, spec) -> list:
    return [built.objects[o.pass_index] for o in spec.objects
            if o.pass_index in built.objects and o.material.transmission > 0 and not o.material.filled]


def _render_behind(built, spec, cfg, objects: list, box) -> dict:
    """Depth, Object Index and the data passes with ``objects`` hidden from the camera (1 sample),
    rendered only over inclusive pixel box ``box`` (x0, y0, x1, y1) and pasted into full frames
    (no surface outside it: the model reads the pass only where the view is clear)."""
    scene = built.scene
    vl = scene.view_layers[0]
    names = ("use_pass_z", "use_pass_object_index", "use_pass_combined", "use_pass_normal",
             "use_pass_diffuse_color", "use_pass_glossy_color", "use_pass_transmission_color")
    saved = {k: getattr(vl, k) for k in names}
    seen = [(ob, ob.visible_camera) for ob in objects]
    try:
        with AnnotationRender(built, cfg.render, hide_statics=False), tempfile.TemporaryDirectory() as tmp:
            for k in names:
                setattr(vl, k, k != "use_pass_combined" and k != "use_pass_transmission_color")
            for ob, _ in seen:
                ob.visible_camera = False
            set_border(scene, box)  # AnnotationRender puts the border back
            crop, _ = render_to_arrays(scene, tmp, "behind_clear")
    finally:
        for ob, v in seen:
            ob.visible_camera = v
        for k, v in saved.items():
            setattr(vl, k, v)
    r = scene.render
    x0, y0, x1, y1 = box
    ch = {}
    for key, a in crop.items():
        if a.shape != (y1 - y0 + 1, x1 - x0 + 1):
            raise RuntimeError(f"the pass behind clear objects came back {a.shape[1]}x{a.shape[0]} px, expected "
                               f"the {x1 - x0 + 1}x{y1 - y0 + 1} px border {box}")
        full = np.full((r.resolution_y, r.resolution_x), np.inf if key == "Depth.Z" else 0.0, a.dtype)
        full[y0:y1 + 1, x0:x1 + 1] = a
        ch[key] = full
    return ch


def _clear_box(clear: np.ndarray):
    """Inclusive pixel box (x0, y0, x1, y1) of every pixel that shows any clear surface (clear > 0)."""
    ys, xs = np.nonzero(clear > 0)
    return int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())


def _render_tof(built, spec, cfg, profile, seed: int, passes: dict) -> np.ndarray:
    K, _, _ = spec.camera.render_canvas()  # the pinhole canvas the passes cover (generate remaps the result)
    first = tof_surfaces(passes, spec)
    behind = None
    clear_objects = _clear_objects(built, spec)
    if clear_objects and first.clear is not None and float(first.clear.max()) > 0.01:
        ch = _render_behind(built, spec, cfg, clear_objects, _clear_box(first.clear))
        behind = tof_surfaces(ch, spec, with_clear=False)
    return simulate_tof(profile, first, K, depth_sensor_rng(seed), behind, cfg.depth_sensor.ambient_light)


def render_sensor_depth(built, spec, cfg, seed: int, passes: dict, ir_pair: dict | None = None) -> np.ndarray | None:
    """The depth the configured sensor measures in this view, or None for kind ideal.

    Args:
        built: the BuiltScene, camera placed for this view.
        spec: the view's SceneSpec.
        cfg: the SceneConfig (``cfg.depth_sensor``; a profile path in it is absolute).
        seed: the image's seed; every random draw of the sensor comes from it.
        passes: the photoreal render's {"<pass>.<channel>": (H, W)} (``render_photoreal_passes``
            with ``sensor=wants_sensor_passes(cfg)``).
        ir_pair: a dict that receives an active-stereo sensor's IR images (``left``, ``right``:
            uint8 crops of the IR frame, None when nothing was in view), their intrinsics ``K``
            and ``baseline_m``.

    Returns:
        (H, W) float32 z-depth in the RGB camera, m, 0 = invalid; None for kind ideal.
    """
    profile = profile_for(cfg.depth_sensor)
    if profile is None:
        return None
    if profile.kind == "tof":
        return _render_tof(built, spec, cfg, profile, seed, passes)
    from .ir_stereo import render_active_stereo

    capture = render_active_stereo(built, spec, profile, seed, cfg, passes=passes)
    if ir_pair is not None:
        ir_pair.update(left=capture.left_ir, right=capture.right_ir, K=capture.K_ir, baseline_m=profile.baseline_m)
    return capture.depth

