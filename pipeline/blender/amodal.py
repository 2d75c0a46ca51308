"""The amodal masks: every object's full silhouette, the parts hidden behind others included.

Two methods. ``single_pass`` (the default) renders once with every object made a fully
transparent surface that writes its own AOV, so a camera ray reports every object it passes
through. ``per_object`` (the reference) renders once per object with everything else hidden.

Both are annotation renders, which cost almost nothing next to the photoreal one: 1 sample,
no bounces but transparency, no world, lights or denoiser, and the single pass renders only
the border around the objects' projected vertices (the rest of the frame holds no mask).
"""

from __future__ import annotations

import tempfile

import bpy
import numpy as np

from ..core.camera.geometry import BLENDER_FROM_CV, intrinsics, pixel_box, world_to_camera
from .cycles import ONE_SAMPLE, configure_look, configure_sampling
from .materials import make_amodal_material
from .render_result import render_to_arrays, set_border
from .settings import restore_settings, settings_snapshot

__all__ = ["render_amodal", "render_labels", "supersampled", "objects_pixel_box", "AnnotationRender"]


class AnnotationRender:
    """Switch a scene to 1-sample mask rendering and restore it afterwards (the amodal masks; the
    depth sensor's pass behind clear objects).

    Besides the bounces and samples, the world goes: with the HDRI's automatic
    importance map, syncing it costs seconds per render, and no mask needs it.
    """

    _BOUNCES = ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces")
    _RENDER = ("filter_size", "film_transparent", "use_border", "use_crop_to_border", "use_compositing",
               "use_sequencer")

    def __init__(self, built, render_cfg, hide_statics: bool = True):
        self.built, self.cfg, self.hide_statics = built, render_cfg, hide_statics

    def __enter__(self):
        scene = self.built.scene
        c = scene.cycles
        self.saved = {k: getattr(c, k) for k in (*self._BOUNCES, "transparent_max_bounces")}
        self.saved_render = {k: getattr(scene.render, k) for k in self._RENDER}
        self.saved_world = scene.world
        lights = [ob for ob in self.built.collection.all_objects if ob.type == "LIGHT"]
        statics = self.built.statics if self.hide_statics else []
        self.hidden = [(ob, ob.hide_render) for ob in (*statics, *lights)]
        self.snap = settings_snapshot(scene)  # the configuration below changes samples, denoising, ...
        configure_look(scene, self.cfg)
        configure_sampling(scene, self.cfg, ONE_SAMPLE)
        for k in self._BOUNCES:
            setattr(c, k, 0)
        r = scene.render
        # A tiny filter puts the single sample at the pixel centre: masks are not anti-aliased.
        r.filter_size = 0.01
        r.film_transparent = True
        r.use_border = False
        r.use_compositing = r.use_sequencer = False
        scene.world = None
        for ob, _ in self.hidden:
            ob.hide_render = True
        return self

    def __exit__(self, *exc):
        scene = self.built.scene
        for k, v in self.saved.items():
            setattr(scene.cycles, k, v)
        for k, v in self.saved_render.items():
            setattr(scene.render, k, v)
        scene.world = self.saved_world
        restore_settings(scene, self.snap)
        for ob, h in self.hidden:
            ob.hide_render = h
        return False


def objects_pixel_box(built, keys, pad: int = 2):
    """Inclusive pixel box (x0, y0, x1, y1), rows from the top, around objects ``keys``; None if none in view."""
    scene, cam = built.scene, built.camera
    r = scene.render
    W, H = r.resolution_x, r.resolution_y
    K = intrinsics(cam.data.lens, cam.data.sensor_width, W, H, cam.data.shift_x, cam.data.shift_y,
                   (r.pixel_aspect_x, r.pixel_aspect_y))
    M = np.array(cam.matrix_world)
    R_cw, t_cw = world_to_camera(M[:3, :3] @ BLENDER_FROM_CV, M[:3, 3])
    boxes = []
    for k in keys:
        ob = built.objects[k]
        v = np.empty(len(ob.data.vertices) * 3, np.float32)
        ob.data.vertices.foreach_get("co", v)
        m = np.array(ob.matrix_world)
        world = v.reshape(-1, 3).astype(float) @ m[:3, :3].T + m[:3, 3]
        box = pixel_box(world @ R_cw.T + t_cw, K, W, H, pad)
        if box is not None:
            boxes.append(box)
    if not boxes:
        return None
    b = np.array(boxes)
    return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())


def _amodal_single_pass(built, tmp) -> tuple:
    scene = built.scene
    vl = scene.view_layers[0]
    keys = sorted(built.objects)
    r = scene.render
    box = objects_pixel_box(built, keys)
    if box is None:  # nothing in view: every amodal mask is empty, no render needed
        return keys, np.zeros((len(keys), r.resolution_y, r.resolution_x), bool)
    saved_mats = {k: list(built.objects[k].data.materials) for k in keys}
    saved_passes = (vl.use_pass_z, vl.use_pass_object_index, vl.use_pass_combined)
    aovs = []
    try:
        for k in keys:
            aov = vl.aovs.add()
            aov.name, aov.type = f"amodal_{k}", "VALUE"
            aovs.append(aov)
            me = built.objects[k].data
            me.materials.clear()
            me.materials.append(make_amodal_material(aov.name))
        # Only the AOVs: no Combined pass to fill, write and read back.
        vl.use_pass_z = vl.use_pass_object_index = vl.use_pass_combined = False
        # Every surface crossing is a transparent bounce: allow all of them for K objects.
        scene.cycles.transparent_max_bounces = min(1024, 8 * len(keys) + 16)
        set_border(scene, box)
        # Crossing counts are small integers, exact in half floats: half the bytes to write and read.
        ch, _ = render_to_arrays(scene, tmp, "amodal", half=True)
        x0, y0, x1, y1 = box
        crop = np.stack([ch[f"amodal_{k}.X"] > 0 for k in keys])
        if crop.shape[1:] != (y1 - y0 + 1, x1 - x0 + 1):
            raise RuntimeError(f"amodal render came back {crop.shape[2]}x{crop.shape[1]} px, "
                               f"expected the {x1 - x0 + 1}x{y1 - y0 + 1} px border {box}")
        # Pasting the box into an empty frame is exact: no mask reaches outside it.
        masks = np.zeros((len(keys), r.resolution_y, r.resolution_x), bool)
        masks[:, y0:y1 + 1, x0:x1 + 1] = crop
        return keys, masks
    finally:
        for aov in aovs:
            vl.aovs.remove(aov)
        vl.use_pass_z, vl.use_pass_object_index, vl.use_pass_combined = saved_passes
        for k in keys:
            me = built.objects[k].data
            amodal_mat = me.materials[0] if len(me.materials) else None
            me.materials.clear()
            for m in saved_mats[k]:
                me.materials.append(m)
            if amodal_mat is not None and amodal_mat.name.startswith("amodal_"):
                bpy.data.materials.remove(amodal_mat)


def _amodal_per_object(built, tmp) -> tuple:
    """The reference: one full-frame render per object, the others hidden (no projection involved)."""
    scene = built.scene
    vl = scene.view_layers[0]
    keys = sorted(built.objects)
    saved = {k: built.objects[k].hide_render for k in keys}
    saved_passes = (vl.use_pass_z, vl.use_pass_object_index)
    vl.use_pass_object_index, vl.use_pass_z = True, False
    masks = []
    try:
        for k in keys:
            for j in keys:
                built.objects[j].hide_render = j != k
            ch, _ = render_to_arrays(scene, tmp, f"object_{k}")
            masks.append(np.rint(ch["Object Index.X"]).astype(np.int32) == k)
    finally:
        for k, h in saved.items():
            built.objects[k].hide_render = h
        vl.use_pass_z, vl.use_pass_object_index = saved_passes
    return keys, np.stack(masks) if masks else None


def render_labels(built, render_cfg, tmpdir: str | None = None):
    """(instance_ids, depth) of the scene, sampled at pixel centres: a 1-sample render of the Object
    Index and depth passes with the bin and ground in place (they hide objects) and no shading.

    What the photoreal render gives too; rendered apart where the stored image is remapped from a
    supersampled canvas (a calibrated camera's distortion), so that its labels come from the finer
    grid the amodal masks do.
    """
    scene = built.scene
    vl = scene.view_layers[0]
    saved = (vl.use_pass_z, vl.use_pass_object_index, vl.use_pass_combined)
    try:
        with AnnotationRender(built, render_cfg, hide_statics=False), \
                tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
            vl.use_pass_z = vl.use_pass_object_index = True
            vl.use_pass_combined = False
            ch, _ = render_to_arrays(scene, tmp, "labels")
    finally:
        vl.use_pass_z, vl.use_pass_object_index, vl.use_pass_combined = saved
    return np.rint(ch["Object Index.X"]).astype(np.int32), ch["Depth.Z"].astype(np.float32)


class supersampled:
    """``with supersampled(scene, n):`` renders at ``n`` times the resolution in each axis (the same
    camera: with a horizontal sensor fit the field of view and the lens shift stay), restored after."""

    def __init__(self, scene, factor: int):
        self.render, self.factor = scene.render, int(factor)

    def __enter__(self):
        r = self.render
        self.saved = (r.resolution_x, r.resolution_y)
        r.resolution_x, r.resolution_y = self.saved[0] * self.factor, self.saved[1] * self.factor
        return self

    def __exit__(self, *exc):
        self.render.resolution_x, self.render.resolution_y = self.saved
        return False


def render_amodal(built, render_cfg, method: str | None = None, tmpdir: str | None = None):
    """(pass_indices, (K, H, W) bool amodal masks) by the configured or given method."""
    method = method or render_cfg.amodal_method
    fn = {"single_pass": _amodal_single_pass, "per_object": _amodal_per_object}[method]
    r = built.scene.render
    with AnnotationRender(built, render_cfg), tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
        keys, masks = fn(built, tmp)
    if masks is None:
        masks = np.zeros((0, r.resolution_y, r.resolution_x), bool)
    return keys, masks

