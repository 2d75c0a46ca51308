"""Render a built scene and return its passes as plain arrays.

The photoreal render gives RGB, depth and the Object Index pass (visible masks come
from the same render, so they match the image exactly). Amodal masks come from one
extra render with every object made a transparent AOV writer ("single_pass"), or from
one render per object with everything else hidden ("per_object", the reference).

The annotation renders cost almost nothing next to the photoreal one: 1 sample, no
bounces but transparency, no world, lights or denoiser, and the single pass renders only
the border around the objects' projected vertices (the rest of the frame holds no mask).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import bpy
import numpy as np

from ..core.exr import read_exr
from ..core.geometry import BLENDER_FROM_CV, intrinsics, pixel_box, world_to_camera
from .materials import make_amodal_material
from .scene import MADE_TAG

__all__ = ["RenderPasses", "configure_cycles", "configure_photoreal", "render_photoreal", "render_amodal",
           "use_sampling_pattern", "pick_device", "denoiser_available", "photoreal_sampling",
           "settings_snapshot", "restore_settings", "settings_preserved"]


@dataclass
class RenderPasses:
    """One image's passes.

    Attributes:
        rgb: (H, W, 3) uint8, display-referred (the scene's view transform applied).
        instance_ids: (H, W) int32 Object Index, 0 = bin, ground or background.
        depth: (H, W) float32 distance to the camera plane in metres, inf = no surface.
        amodal_masks: (K, H, W) bool, in the order of ``pass_indices``.
        pass_indices: K ints.
    """

    rgb: np.ndarray
    instance_ids: np.ndarray
    depth: np.ndarray
    amodal_masks: np.ndarray
    pass_indices: list


_DEVICE_CACHE = {}
_WARNED = {}


def _cycles_preferences():
    try:
        return bpy.context.preferences.addons["cycles"].preferences
    except KeyError:
        return None


def _device_state(prefs) -> tuple:
    return prefs.compute_device_type, {(d.id, d.type): d.use for d in prefs.devices}


def _set_device_state(prefs, state) -> None:
    backend, uses = state
    try:
        prefs.compute_device_type = backend
    except TypeError:
        pass
    for d in prefs.devices:
        if (d.id, d.type) in uses:
            d.use = uses[(d.id, d.type)]


def pick_device(preference: str) -> str:
    """'GPU' when asked for or found ('auto'), else 'CPU'; enables every GPU Cycles sees.

    The preferences (compute device type, device toggles) are written only when a GPU is
    found, and then ``settings_preserved`` puts them back afterwards; finding none leaves
    them exactly as they were.
    """
    if preference == "cpu":
        return "CPU"
    if preference in _DEVICE_CACHE:
        return _DEVICE_CACHE[preference]
    found = "CPU"
    prefs = _cycles_preferences()
    if prefs is not None:
        original = _device_state(prefs)
        for backend in ("OPTIX", "CUDA", "HIP", "METAL", "ONEAPI"):
            try:
                prefs.compute_device_type = backend
            except TypeError:
                continue
            prefs.refresh_devices() if hasattr(prefs, "refresh_devices") else prefs.get_devices()
            gpus = [d for d in prefs.devices if d.type != "CPU"]
            if gpus:
                for d in prefs.devices:
                    d.use = d.type != "CPU"
                found = "GPU"
                _DEVICE_CACHE["backend"] = backend  # OptiX also brings a denoiser (see _denoiser)
                break
        if found == "CPU":
            _set_device_state(prefs, original)
    if preference == "gpu" and found != "GPU":
        raise RuntimeError("render.device = 'gpu' but Blender finds no GPU (OptiX, CUDA, HIP, Metal, oneAPI)")
    _DEVICE_CACHE[preference] = found
    return found


def _struct_values(struct) -> dict:
    """Every writable plain (not pointer, not collection) property of an RNA struct."""
    out = {}
    for p in struct.bl_rna.properties:
        if p.is_readonly or p.type in ("POINTER", "COLLECTION") or p.identifier == "rna_type":
            continue
        v = getattr(struct, p.identifier)
        out[p.identifier] = tuple(v) if getattr(p, "is_array", False) or p.type == "ENUM" and p.is_enum_flag \
            else v
    return out


def _restore_values(struct, values: dict) -> None:
    for k, v in values.items():
        try:
            if getattr(struct, k) != v:
                setattr(struct, k, set(v) if isinstance(v, tuple) and isinstance(getattr(struct, k), set) else v)
        except (AttributeError, TypeError, ValueError):
            pass  # context-dependent or read-only in this state: nothing the pipeline writes


def settings_snapshot(scene) -> dict:
    """What the pipeline's renders write on ``scene`` and in the preferences, to put back later."""
    structs = {"render": scene.render, "image_settings": scene.render.image_settings, "cycles": scene.cycles}
    snap = {"structs": {k: _struct_values(v) for k, v in structs.items()},
            "view_layers": {vl.name: _struct_values(vl) for vl in scene.view_layers},
            "aovs": {vl.name: len(vl.aovs) for vl in scene.view_layers},
            "pointers": {"world": scene.world, "camera": scene.camera}, "frame": scene.frame_current}
    prefs = _cycles_preferences()
    snap["prefs"] = _device_state(prefs) if prefs is not None else None
    return snap


def restore_settings(scene, snap: dict) -> None:
    """Put back what ``settings_snapshot`` saw; a GPU choice cached meanwhile is forgotten with it."""
    structs = {"render": scene.render, "image_settings": scene.render.image_settings, "cycles": scene.cycles}
    for k, values in snap["structs"].items():
        _restore_values(structs[k], values)
    for vl in scene.view_layers:
        if vl.name in snap["view_layers"]:
            _restore_values(vl, snap["view_layers"][vl.name])
            while len(vl.aovs) > snap["aovs"][vl.name]:
                vl.aovs.remove(vl.aovs[-1])
    scene.world, scene.camera = snap["pointers"]["world"], snap["pointers"]["camera"]
    if scene.frame_current != snap["frame"]:
        scene.frame_set(snap["frame"])
    prefs = _cycles_preferences()
    if prefs is not None and snap["prefs"] is not None and _device_state(prefs) != snap["prefs"]:
        _set_device_state(prefs, snap["prefs"])
        _DEVICE_CACHE.clear()


class settings_preserved:
    """``with settings_preserved(scene): render_photoreal(...)`` leaves the scene's render, Cycles,
    view-layer and Cycles-preference settings as they were before (for renders in a
    scene the artist owns; the batch command's throw-away scene does not need it)."""

    def __init__(self, scene):
        self.scene = scene

    def __enter__(self):
        self.snap = settings_snapshot(self.scene)
        return self

    def __exit__(self, *exc):
        restore_settings(self.scene, self.snap)
        return False


_DENOISE_PASSES = {"albedo_normal": "RGB_ALBEDO_NORMAL", "albedo": "RGB_ALBEDO", "none": "RGB"}


def _denoiser(render_cfg) -> str | None:
    """The denoiser a denoised render gets: OpenImageDenoise where the build has it, else
    OptiX's when rendering on an OptiX GPU, else None (the fallback sampling renders instead)."""
    if denoiser_available():
        return "OPENIMAGEDENOISE"
    if pick_device(render_cfg.device) == "GPU" and _DEVICE_CACHE.get("backend") == "OPTIX":
        return "OPTIX"
    return None


def photoreal_sampling(render_cfg) -> tuple:
    """(samples, adaptive threshold, denoiser or None) the photoreal render uses with this build.

    A build without OpenImageDenoise (Debian's Blender, for one) and no OptiX GPU gets the
    preset's fallback sampling instead, which benchmarks/render_quality.py measured to reach
    about the denoised image's quality.
    """
    name = _denoiser(render_cfg) if render_cfg.denoise else None
    if render_cfg.denoise and name is None:
        return render_cfg.fallback_samples, render_cfg.fallback_adaptive_threshold, None
    return render_cfg.samples, render_cfg.adaptive_threshold, name


_PATTERNS = {"blue_noise": "BLUE_NOISE", "tabulated_sobol": "TABULATED_SOBOL"}


def use_sampling_pattern(scene, pattern: str) -> None:
    """Give ``scene`` Cycles' sampling pattern ``pattern`` (``render.sampling_pattern``).

    The pipeline set tabulated Sobol, the factory start-up scene's, until blue noise measured
    better over the whole frame at the same cost (docs/scale.md, run 8): OpenImageDenoise
    removes its fine-grained noise better than tabulated Sobol's clumps at few samples. A
    Blender without blue noise (before 4.2) renders tabulated Sobol, and says so once.
    """
    c = getattr(scene, "cycles", None)  # None where the Cycles add-on is off
    if c is None or not hasattr(c, "sampling_pattern"):
        return
    try:
        c.sampling_pattern = _PATTERNS[pattern]
    except TypeError:  # this Blender has no such pattern
        if not _WARNED.get("pattern"):
            print(f"note: this Blender build has no {pattern} sampling pattern; rendering tabulated Sobol "
                  f"(render.sampling_pattern)", flush=True)
            _WARNED["pattern"] = True
        try:
            c.sampling_pattern = "TABULATED_SOBOL"
        except TypeError:  # a Blender whose patterns have other names: its own
            pass


def configure_cycles(scene, render_cfg, samples=None, denoise=None, adaptive=True, seed=0) -> None:
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = pick_device(render_cfg.device)
    want_denoise = render_cfg.denoise if denoise is None else denoise
    threshold, min_samples = render_cfg.adaptive_threshold, render_cfg.adaptive_min_samples
    name = _denoiser(render_cfg) if want_denoise else None
    if want_denoise and name is None:
        fallback_samples, threshold, _ = photoreal_sampling(render_cfg)
        min_samples = 0  # the fallback was measured with Cycles' automatic minimum
        if samples is None:
            samples = fallback_samples
        if not _WARNED.get("oidn"):
            print(f"note: this Blender build has no OpenImageDenoise; rendering {fallback_samples} samples, "
                  f"adaptive threshold {threshold:g}, undenoised instead of {render_cfg.samples} denoised "
                  f"(render.fallback_samples: about the same quality, slower)", flush=True)
            _WARNED["oidn"] = True
        want_denoise = False
    elif name == "OPTIX" and not _WARNED.get("optix"):
        print("note: this Blender build has no OpenImageDenoise; denoising with OptiX on the GPU", flush=True)
        _WARNED["optix"] = True
    c.samples = render_cfg.samples if samples is None else samples
    c.use_adaptive_sampling = adaptive and threshold > 0
    if c.use_adaptive_sampling:
        c.adaptive_threshold = threshold
        c.adaptive_min_samples = min(min_samples, c.samples)
    c.use_denoising = want_denoise
    if c.use_denoising:
        c.denoiser = name
        c.denoising_input_passes = _DENOISE_PASSES[render_cfg.denoise_passes]
        c.denoising_prefilter = render_cfg.denoise_prefilter.upper()
        if hasattr(c, "denoising_quality"):  # 4.1+
            c.denoising_quality = render_cfg.denoise_quality.upper()
        if hasattr(c, "denoising_use_gpu"):  # denoise on the GPU that renders
            c.denoising_use_gpu = c.device == "GPU"
    c.use_light_tree = render_cfg.light_tree
    c.sample_clamp_indirect = render_cfg.clamp_indirect
    c.caustics_reflective = c.caustics_refractive = render_cfg.caustics
    c.blur_glossy = render_cfg.filter_glossy
    if hasattr(c, "use_guiding"):  # 3.4+, CPU only (Cycles ignores it on a GPU)
        c.use_guiding = render_cfg.path_guiding
    c.seed = seed  # every image samples with one noise pattern unless a caller asks otherwise
    use_sampling_pattern(scene, render_cfg.sampling_pattern)
    scene.render.threads_mode = "FIXED" if render_cfg.threads else "AUTO"
    if render_cfg.threads:
        scene.render.threads = render_cfg.threads


def _save_exr(scene, path: str, half: bool = False) -> None:
    s = scene.render.image_settings
    if hasattr(s, "media_type"):  # Blender 5.0 split media type from file format
        s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "16" if half else "32"
    s.exr_codec = "NONE"  # a temporary file: no time spent compressing it
    bpy.data.images["Render Result"].save_render(filepath=path, scene=scene)


def _save_png(scene, path: str, image=None) -> None:
    """The Render Result (or ``image``) as the 8-bit PNG the dataset stores, through the scene's
    view transform."""
    s = scene.render.image_settings
    if hasattr(s, "media_type"):
        s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"
    s.compression = 15
    (image or bpy.data.images["Render Result"]).save_render(filepath=path, scene=scene)


# Blender 4.x names the Object Index pass "IndexOB" in files; 5.0 calls it "Object Index".
_PASS_ALIASES = {"IndexOB.X": "Object Index.X"}


def _read_exr(path: str) -> dict:
    """{"<pass>.<channel>": (H, W) array} from a Blender multilayer EXR, view layer name dropped."""
    out = {}
    for name, a in read_exr(path).items():
        key = name.split(".", 1)[1] if "." in name else name
        out[_PASS_ALIASES.get(key, key)] = a
    return out


def denoiser_available() -> bool:
    """Whether this Blender build has OpenImageDenoise (some distribution builds lack it)."""
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))


def _render(scene, tmpdir: str, tag: str, png: bool = False, half: bool = False):
    bpy.ops.render.render(write_still=False, scene=scene.name)
    exr = os.path.join(tmpdir, f"{tag}.exr")
    _save_exr(scene, exr, half)
    channels = _read_exr(exr)
    os.unlink(exr)
    rgb = None
    if png:
        path = os.path.join(tmpdir, f"{tag}.png")
        _save_png(scene, path)
        from PIL import Image

        with Image.open(path) as im:
            rgb = np.array(im.convert("RGB"))
        os.unlink(path)
    return channels, rgb


def configure_photoreal(scene, render_cfg, **overrides) -> None:
    """The photoreal image's settings: ``configure_cycles`` (``overrides`` go to it) plus the
    bounces, film and passes (depth, Object Index) it renders with."""
    configure_cycles(scene, render_cfg, **overrides)
    c = scene.cycles
    c.max_bounces = render_cfg.max_bounces
    c.transparent_max_bounces = max(8, render_cfg.max_bounces)
    scene.render.film_transparent = False
    scene.render.filter_size = 1.5
    world = scene.world
    if world is not None and world.get(MADE_TAG):  # the pipeline's own HDRI world, never an artist's
        world.cycles.sample_map_resolution = render_cfg.world_map_px
    vl = scene.view_layers[0]
    vl.use_pass_z = True
    vl.use_pass_object_index = True


def render_photoreal(built, render_cfg, tmpdir: str | None = None, seed: int = 0):
    """Render RGB, depth and Object Index. Returns (rgb, instance_ids, depth).

    ``seed`` is Cycles' noise seed; the quality benchmark gives its reference another one, so
    that a candidate's samples are not the reference's first samples.
    """
    scene = built.scene
    configure_photoreal(scene, render_cfg, seed=seed)
    with tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
        ch, rgb = _render(scene, tmp, "photoreal", png=True)
    ids = np.rint(ch["Object Index.X"]).astype(np.int32)
    return rgb, ids, ch["Depth.Z"].astype(np.float32)


class _AnnotationRender:
    """Switch a scene to 1-sample mask rendering and restore it afterwards.

    Besides the bounces and samples, the world goes: with the HDRI's automatic
    importance map, syncing it costs seconds per render, and no mask needs it.
    """

    _BOUNCES = ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces")
    _RENDER = ("filter_size", "film_transparent", "use_border", "use_crop_to_border", "use_compositing",
               "use_sequencer")

    def __init__(self, built, render_cfg):
        self.built, self.cfg = built, render_cfg

    def __enter__(self):
        scene = self.built.scene
        c = scene.cycles
        self.saved = {k: getattr(c, k) for k in (*self._BOUNCES, "transparent_max_bounces")}
        self.saved_render = {k: getattr(scene.render, k) for k in self._RENDER}
        self.saved_world = scene.world
        lights = [ob for ob in self.built.collection.all_objects if ob.type == "LIGHT"]
        self.hidden = [(ob, ob.hide_render) for ob in (*self.built.statics, *lights)]
        self.snap = settings_snapshot(scene)  # configure_cycles below changes samples, denoising, ...
        configure_cycles(scene, self.cfg, samples=1, denoise=False, adaptive=False)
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
    K = intrinsics(cam.data.lens, cam.data.sensor_width, W, H)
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


def _set_border(scene, box) -> None:
    """Render only pixel box ``box``; the render result holds just that box."""
    r = scene.render
    W, H = r.resolution_x, r.resolution_y
    x0, y0, x1, y1 = box
    # Blender's border runs bottom-up in [0, 1] and is cut to whole pixels by truncation;
    # a quarter-pixel offset lands every edge inside the intended pixel whichever way it rounds.
    r.border_min_x, r.border_max_x = (x0 + 0.25) / W, (x1 + 1.25) / W
    r.border_min_y, r.border_max_y = (H - 1 - y1 + 0.25) / H, (H - y0 + 0.25) / H
    r.border_max_x, r.border_max_y = min(r.border_max_x, 1.0), min(r.border_max_y, 1.0)
    r.use_border, r.use_crop_to_border = True, True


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
        _set_border(scene, box)
        # Crossing counts are small integers, exact in half floats: half the bytes to write and read.
        ch, _ = _render(scene, tmp, "amodal", half=True)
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
            ch, _ = _render(scene, tmp, f"object_{k}")
            masks.append(np.rint(ch["Object Index.X"]).astype(np.int32) == k)
    finally:
        for k, h in saved.items():
            built.objects[k].hide_render = h
        vl.use_pass_z, vl.use_pass_object_index = saved_passes
    return keys, np.stack(masks) if masks else None


def render_amodal(built, render_cfg, method: str | None = None, tmpdir: str | None = None):
    """(pass_indices, (K, H, W) bool amodal masks) by the configured or given method."""
    method = method or render_cfg.amodal_method
    fn = {"single_pass": _amodal_single_pass, "per_object": _amodal_per_object}[method]
    r = built.scene.render
    with _AnnotationRender(built, render_cfg), tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
        keys, masks = fn(built, tmp)
    if masks is None:
        masks = np.zeros((0, r.resolution_y, r.resolution_x), bool)
    return keys, masks
