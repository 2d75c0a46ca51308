"""Active stereo from light transport: Cycles renders what the sensor's two infrared cameras
see, with the sensor's dot projector lighting the scene, and ``pipeline.core.sensors.stereo`` matches
them into depth registered to the RGB camera.

The projector is a spot light whose emission is the dot pattern, looked up along each
light ray's direction (the light's own texture coordinates), so the dots land where light
transport puts them: sharp on matte surfaces, mirrored away by metal, refracted and lost in
glass, missing in the shadow the projector casts. The scene keeps its own materials; its
lamps go dark and its world becomes a uniform infrared ambient of ``depth_sensor.ambient_light``
times the projector's irradiance at 1 m (what an 850 nm band-pass camera sees of a cell lit by
LEDs plus daylight). The IR views render only the part of the IR frame the
RGB image needs (``stereo.ir_window``), at few samples: a real IR image is noisy too, and
the matcher works on dots, not on converged shading.

Everything this writes on the scene (camera, resolution, Cycles sampling and light paths,
colour management, passes, the lamps' visibility, the world) is put back before it
returns, and what it adds (the IR camera, the projector, the pattern image) is removed, so
the photoreal image and the masks of an image do not depend on whether it ran.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..core.camera.geometry import BLENDER_FROM_CV, intrinsics
from ..core.scene.sampling import depth_sensor_rng
from ..core.sensors.stereo import (StereoRig, disparity_to_depth, dot_pattern, expose_ir, ir_window, match_disparity,
                           projector_tangents, refine_subpixel, register_to_rgb, rig_from_profile, window_intrinsics)
from .cycles import Sampling, configure_look, configure_sampling
from .materials import empty_node_tree
from .render_result import render_to_arrays
from .settings import restore_settings, settings_snapshot

__all__ = ["StereoCapture", "render_active_stereo", "render_ir_pair", "pattern_seed"]


@dataclass
class StereoCapture:
    """One active-stereo capture.

    Attributes:
        depth: (H, W) float32 z-depth in the RGB camera, metres, 0 = invalid.
        left_ir: (h, w) uint8 left IR image of the rendered window (None if nothing was in view).
        right_ir: (h, w) uint8 right IR image.
        disparity: (h, w) float32 left disparity, px, NaN where the matcher rejected.
        window: inclusive box (x0, y0, x1, y1) of the IR frame the views cover, or None.
        K_ir: (3, 3) intrinsics of the two IR images (the window's), or None.
        seconds: {"render": IR rendering, "match": matching and registration} wall time.
    """

    depth: np.ndarray
    left_ir: np.ndarray | None
    right_ir: np.ndarray | None
    disparity: np.ndarray | None
    window: tuple | None
    K_ir: np.ndarray | None
    seconds: dict


def pattern_seed(profile_name: str) -> int:
    """The seed of a profile's dot pattern: fixed per device, as a device's projector mask is."""
    return int.from_bytes(profile_name.encode()[:8].ljust(8, b"\0"), "little") % (2 ** 31)


def _pattern_image(name: str, pattern: np.ndarray):
    h, w = pattern.shape
    img = bpy.data.images.new(name, w, h, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = pattern[::-1, :, None]  # Blender's rows run bottom-up
    img.pixels.foreach_set(px.ravel())
    return img


def _solid_angle(tx: float, ty: float) -> float:
    """Solid angle of a rectangular field of view with half-angle tangents ``tx``, ``ty``, sr."""
    return 4.0 * math.asin(math.sin(math.atan(tx)) * math.sin(math.atan(ty)))


def _projector(rig: StereoRig, image, power_w: float, mean_pattern: float):
    """A spot light that projects ``image`` over the projector's field of view, emitting
    ``power_w`` through the pattern. Blender rates a spot light by the power of the point
    light it is cut from, so the power is scaled by the whole sphere over the lit share."""
    light = bpy.data.lights.new("amodal_ir_projector", "SPOT")
    tx, ty = projector_tangents(rig)
    light.spot_size = min(2.0 * math.atan(math.hypot(tx, ty)) + 0.02, math.pi)
    light.spot_blend = 0.0
    light.shadow_soft_size = 0.0  # a laser's emitter is tiny: sharp dots, sharp shadows
    light.use_shadow = True
    light.color = (1.0, 1.0, 1.0)
    light.energy = power_w * 4.0 * math.pi / (_solid_angle(tx, ty) * max(mean_pattern, 1e-6))
    if bpy.app.version < (5, 0, 0) or hasattr(light, "use_nodes"):
        light.use_nodes = True
    nodes, links = light.node_tree.nodes, light.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputLight")
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    coord = nodes.new("ShaderNodeTexCoord")  # a light's Normal: the ray's direction in the light's frame
    xyz = nodes.new("ShaderNodeSeparateXYZ")
    links.new(coord.outputs["Normal"], xyz.inputs[0])
    uv = nodes.new("ShaderNodeCombineXYZ")
    for axis, t in (("X", tx), ("Y", ty)):
        div = nodes.new("ShaderNodeMath")
        div.operation = "DIVIDE"
        links.new(xyz.outputs[axis], div.inputs[0])
        links.new(xyz.outputs["Z"], div.inputs[1])
        # The light looks along its -z: x / -z is the tangent of the ray's angle.
        lin = nodes.new("ShaderNodeMath")
        lin.operation = "MULTIPLY_ADD"
        links.new(div.outputs[0], lin.inputs[0])
        lin.inputs[1].default_value = -0.5 / t
        lin.inputs[2].default_value = 0.5
        links.new(lin.outputs[0], uv.inputs[axis])
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = "Linear"
    tex.extension = "CLIP"  # no light outside the pattern
    links.new(uv.outputs[0], tex.inputs["Vector"])
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs[0], out.inputs["Surface"])
    return light


def _blender_matrix(R_world_from_cv: np.ndarray, position) -> Matrix:
    m = np.eye(4)
    m[:3, :3] = np.asarray(R_world_from_cv, float) @ BLENDER_FROM_CV
    m[:3, 3] = position
    return Matrix(m.tolist())


def _set_camera_K(cam, K: np.ndarray, width: int, height: int) -> None:
    """Give Blender camera data ``cam`` the pixel intrinsics ``K`` of a ``width`` x ``height`` image."""
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = 36.0
    cam.lens = K[0, 0] / width * cam.sensor_width
    # Blender's shift is in units of the image width (horizontal fit); +y shifts the view up.
    cam.shift_x = (width / 2.0 - 0.5 - K[0, 2]) / width
    cam.shift_y = (K[1, 2] - (height / 2.0 - 0.5)) / width
    cam.clip_start, cam.clip_end = 0.01, 100.0


class _InfraredLight:
    """The scene as the IR cameras see it, put back on exit: its lamps off (a cell's LED and
    fluorescent lamps emit next to nothing at the sensor's 850 nm), its world swapped for a
    uniform infrared ambient of radiance ``ambient_radiance`` (W / m^2 / sr: sunlight or
    halogen light through the band-pass filter), and the projector (``keep``) on."""

    def __init__(self, scene, ambient_radiance: float, keep=()):
        self.scene, self.radiance, self.keep = scene, ambient_radiance, set(keep)

    def __enter__(self):
        scene = self.scene
        self.lamps = [(ob, ob.hide_render) for ob in scene.objects if ob.type == "LIGHT" and ob.data not in self.keep]
        for ob, _ in self.lamps:
            ob.hide_render = True
        self.world = scene.world
        self.ir_world = bpy.data.worlds.new("amodal_ir_ambient")
        nodes, links = empty_node_tree(self.ir_world)
        bg = nodes.new("ShaderNodeBackground")
        bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        bg.inputs["Strength"].default_value = self.radiance
        links.new(bg.outputs[0], nodes.new("ShaderNodeOutputWorld").inputs["Surface"])
        scene.world = self.ir_world
        return self

    def __exit__(self, *exc):
        self.scene.world = self.world
        bpy.data.worlds.remove(self.ir_world)
        for ob, hidden in self.lamps:
            ob.hide_render = hidden
        return False


def _configure_ir(scene, render_cfg, samples: int, width: int, height: int) -> None:
    """Every setting the IR views depend on: linear light read from the EXR (no view transform,
    exposure or look matters, but they are set), no denoiser, ``samples`` samples, the light
    paths glass and metal need, the Combined pass only."""
    configure_look(scene, render_cfg)
    configure_sampling(scene, render_cfg, Sampling(samples))
    c = scene.cycles
    c.max_bounces = max(8, render_cfg.max_bounces)
    c.diffuse_bounces, c.glossy_bounces, c.transmission_bounces = 1, 4, 8
    c.transparent_max_bounces, c.volume_bounces = 8, 0
    c.caustics_reflective = c.caustics_refractive = True
    # Every photon of the pattern counts: Cycles' default light threshold (0.01) drops a dim light
    # sample at random and lifts the kept ones to the threshold, unbiased on average but, on a dark
    # floor whose dots fall below it, a speckle of equal bright samples that no real IR camera
    # sees (and the matcher finds depth in).
    c.light_sampling_threshold = 0.0
    vs = scene.view_settings
    vs.view_transform, vs.look, vs.exposure, vs.gamma = "Standard", "None", 0.0, 1.0
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.use_border = r.use_crop_to_border = False
    r.film_transparent = False
    r.use_compositing = r.use_sequencer = False
    vl = scene.view_layers[0]
    vl.use_pass_z = vl.use_pass_object_index = False
    vl.use_pass_combined = True


def render_ir_pair(scene, render_cfg, rig: StereoRig, R_world_from_rgb, rgb_position, window, pattern: np.ndarray,
                   power_w: float, ambient: float, samples: int, seed: int, tmpdir: str | None = None) -> tuple:
    """Render the left and right IR views of ``scene`` over IR-frame box ``window``: two
    (h, w) float32 linear radiance images. The IR cameras sit where ``rig`` puts them relative
    to the RGB camera (``R_world_from_rgb``: its OpenCV axes in the world; ``rgb_position``);
    the projector throws ``pattern`` with ``power_w``; the ambient infrared is ``ambient`` times
    the projector's mean irradiance at 1 m (``depth_sensor.ambient_light``). The scene is left
    as it was."""
    x0, y0, x1, y1 = window
    w, h = x1 - x0 + 1, y1 - y0 + 1
    K = window_intrinsics(rig.K, window)
    R = np.asarray(R_world_from_rgb, float)
    left = np.asarray(rgb_position, float) + R @ np.asarray(rig.left_in_rgb_m, float)
    right = left + R @ np.array([rig.baseline_m, 0.0, 0.0])
    snap = settings_snapshot(scene)
    made = []  # (bpy.data collection, block), removed in reverse order: objects before their data
    try:
        cam_data = bpy.data.cameras.new("amodal_ir_camera")
        made.append((bpy.data.cameras, cam_data))
        _set_camera_K(cam_data, K, w, h)
        cam = bpy.data.objects.new("amodal_ir_camera", cam_data)
        made.append((bpy.data.objects, cam))
        scene.collection.objects.link(cam)
        image = _pattern_image("amodal_ir_pattern", pattern)
        made.append((bpy.data.images, image))
        light = _projector(rig, image, power_w, float(pattern.mean()))
        made.append((bpy.data.lights, light))
        proj = bpy.data.objects.new("amodal_ir_projector", light)
        made.append((bpy.data.objects, proj))
        proj.matrix_world = _blender_matrix(R, left + R @ np.asarray(rig.projector_in_left_m, float))
        scene.collection.objects.link(proj)
        _configure_ir(scene, render_cfg, samples, w, h)
        scene.camera = cam
        views = []
        tx, ty = projector_tangents(rig)
        # The ambient is ``ambient`` times the projector's mean irradiance at 1 m (power over its solid
        # angle); a uniform sky of radiance L lights an open surface with pi * L.
        radiance = ambient * power_w / _solid_angle(tx, ty) / math.pi
        with _InfraredLight(scene, radiance, keep=[light]), tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
            for n, position in enumerate((left, right)):
                cam.matrix_world = _blender_matrix(R, position)
                scene.cycles.seed = (seed * 2 + n) % (2 ** 31 - 1)
                ch, _ = render_to_arrays(scene, tmp, f"ir_{n}")
                views.append(((ch["Combined.R"] + ch["Combined.G"] + ch["Combined.B"]) / 3.0).astype(np.float32))
        return views[0], views[1]
    finally:
        for coll, block in reversed(made):
            coll.remove(block)
        restore_settings(scene, snap)


# Samples per IR view: the dots are lit by a point-like projector (noise-free direct light),
# so a few samples resolve them; the IR imager's own noise comes after (``stereo.expose_ir``).
IR_SAMPLES = 4


def render_active_stereo(built, spec, profile, seed: int, cfg=None, passes: dict | None = None,
                         rgb_depth: np.ndarray | None = None, K_rgb=None, samples: int = IR_SAMPLES,
                         tmpdir: str | None = None) -> StereoCapture:
    """The depth ``profile``'s active-stereo camera measures of ``built`` seen from ``spec``'s
    RGB camera, registered to the RGB image.

    Args:
        built: the BuiltScene, camera placed for this view.
        spec: the view's SceneSpec (its camera is the RGB camera).
        profile: a ``depth_profiles.DepthSensorProfile`` of kind active_stereo.
        seed: the image's seed (the IR cameras' noise; the dot pattern is the profile's own).
        cfg: the SceneConfig (``render`` for the device and light paths,
            ``depth_sensor.ambient_light``); None: the defaults.
        passes: the photoreal render's passes; their ``Depth.Z`` (or ``rgb_depth``: (H, W) z-depth
            in metres, inf where no surface) only chooses the part of the IR frame to render.
        K_rgb: the (3, 3) K of the RGB render (of a calibrated camera's undistorted canvas, which
            the depth is registered to; generate.py distorts it as it does the ideal depth);
            None: from ``spec.camera``.
        samples: Cycles samples per IR view.
    """
    if cfg is None:
        from ..core.config.config import SceneConfig

        cfg = SceneConfig()
    cam = spec.camera
    if rgb_depth is None:
        rgb_depth = passes["Depth.Z"]
    H, W = rgb_depth.shape
    if K_rgb is None:  # the K the Blender camera renders with (a calibrated camera's canvas)
        K_rgb = cam.render_canvas()[0] if hasattr(cam, "render_canvas") else \
            intrinsics(cam.focal_mm, cam.sensor_width_mm, cam.width, cam.height)
    rig = rig_from_profile(profile)
    window = ir_window(rig, K_rgb, rgb_depth)
    if window is None:
        return StereoCapture(np.zeros((H, W), np.float32), None, None, None, None, None,
                             {"render": 0.0, "match": 0.0})
    t0 = time.perf_counter()
    pattern = dot_pattern(rig.width_px, rig.height_px, rig.dot_count, pattern_seed(profile.name))
    left_rad, right_rad = render_ir_pair(built.scene, cfg.render, rig, cam.R_world_from_cam, cam.position, window,
                                         pattern, profile.projector_power_w, float(cfg.depth_sensor.ambient_light),
                                         samples, seed, tmpdir)
    t1 = time.perf_counter()
    rng = depth_sensor_rng(seed)
    left, scale = expose_ir(left_rad, rng)
    right, _ = expose_ir(right_rad, rng, scale)
    disparity = refine_subpixel(left, right, match_disparity(left, right, rig.num_disparities, rig.block_size),
                                2 * rig.block_size + 1)
    depth_ir = disparity_to_depth(disparity, rig.fx_px, rig.baseline_m, rig.min_depth_m, rig.max_depth_m)
    K_ir = window_intrinsics(rig.K, window)
    depth = register_to_rgb(depth_ir, K_ir, rig.left_in_rgb_m, K_rgb, W, H)
    return StereoCapture(depth, left, right, disparity, window, K_ir,
                         {"render": t1 - t0, "match": time.perf_counter() - t1})
