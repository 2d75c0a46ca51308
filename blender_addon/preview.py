"""Glue between the open file and the pipeline's Blender layer for Build Scene and Render Preview.

The artist may move or delete objects after Build Scene, so Render Preview does not keep
Python handles to the built scene (undo would invalidate them): it finds the objects the
pipeline made in the "Amodal Studio" collection, by the pass index the pipeline gave them.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass

import bpy
import numpy as np

from . import overlay, studio
from ._pipeline import pipeline

__all__ = ["PreviewResult", "load_result", "show_rendered", "built_collection", "BROWSER_IMAGE", "find_built_scene",
           "only_built_rendered", "set_image", "show_image", "last_preview", "RGB_IMAGE", "OVERLAY_IMAGE",
           "SENSOR_IMAGE"]

RGB_IMAGE = "Amodal Preview RGB"
SENSOR_IMAGE = "Amodal Preview Sensor Depth"
OVERLAY_IMAGE = "Amodal Preview Masks"
BROWSER_IMAGE = "Amodal Dataset Browser"


@dataclass
class PreviewResult:
    """What the last Render Preview produced (the panel shows its summary).

    Attributes:
        rgb: (H, W, 3) uint8; instance_ids: (H, W) int32; pass_indices: K ints;
        ids: K annotation ids, the ids the dataset's annotations and the browser give these
            objects (pipeline.core.annotation.annotations.annotation_id of the built image and pass index);
        masks: K pipeline.core.annotation.masks.ObjectMasks; overlay: (H', W', 3) uint8, labelled with ``ids``.
        sensor_depth: (H, W) float32 m the ``[depth_sensor]`` measured, 0 = invalid; None for kind ideal.
        sensor_picture: (H, W * 2, 3) uint8: the ideal depth beside the sensor's (invalid magenta), or None.
    """

    scene_name: str
    rgb: np.ndarray
    instance_ids: np.ndarray
    pass_indices: list
    ids: list
    masks: list
    overlay: np.ndarray
    sensor_depth: np.ndarray | None = None
    sensor_picture: np.ndarray | None = None

    def summary(self) -> str:
        hidden = sum(1 for m in self.masks if m.occlusion_rate > 0.5)
        text = f"{len(self.masks)} objects, {hidden} over half occluded"
        if self.sensor_depth is not None:
            text += f"; sensor depth {100 * float((self.sensor_depth <= 0).mean()):.1f} % invalid"
        return text


def load_result(npz_path: str, scene) -> PreviewResult:
    """Read what ``preview_job.py`` wrote for ``scene`` (the add-on's scene) and paint its overlay."""
    with np.load(npz_path) as data:
        rgb, instance_ids, amodal = data["rgb"], data["instance_ids"], data["amodal"]
        keys = [int(k) for k in data["pass_indices"]]
        sensor = data["sensor_depth"] if "sensor_depth" in data else None
        ideal = data["ideal_depth"] if "ideal_depth" in data else None
    picture = None
    if sensor is not None:
        draw = pipeline("core.sensors.depth_sensor").depth_picture
        valid = ideal[ideal > 0]
        near, far = (np.percentile(valid, [1, 99]) if valid.size else (0.0, 1.0))
        picture = np.concatenate([draw(ideal, near, far), draw(sensor, near, far)], axis=1)
    masks = pipeline("core.annotation.masks").derive_masks(instance_ids, amodal, keys)
    image_id = studio.built_image_id(scene)
    ids = [pipeline("core.annotation.annotations").annotation_id(image_id, k) for k in keys]
    return PreviewResult(scene.name if scene is not None else "", rgb, instance_ids, keys, ids, masks,
                         overlay.compose_overlay(rgb, masks, ids=ids), sensor, picture)


def show_rendered(npz_path: str, window_pointer: int | None, job=None) -> str:
    """Render Preview's last step, once its job is done: the overlay and RGB images, the overlay
    shown in an Image Editor (see ``show_image``). Returns the panel's message."""
    result = load_result(npz_path, studio.find_studio())
    set_image(RGB_IMAGE, result.rgb)
    if result.sensor_picture is not None:
        set_image(SENSOR_IMAGE, result.sensor_picture)
    image = set_image(OVERLAY_IMAGE, result.overlay)
    remember(result)
    shown = show_image(image, window_pointer)
    sensor = f", ideal | sensor depth in '{SENSOR_IMAGE}'" if result.sensor_picture is not None else ""
    return result.summary() + ("" if shown else f" (images '{RGB_IMAGE}' and '{OVERLAY_IMAGE}')") + sensor


_LAST: list = []


def last_preview() -> PreviewResult | None:
    return _LAST[-1] if _LAST else None


def remember(result: PreviewResult) -> None:
    _LAST[:] = [result]


def forget() -> None:
    """Drop the last preview (the scene it showed is gone)."""
    _LAST.clear()


def built_collection(scene):
    """The pipeline's collection (tagged as made by it) if ``scene`` holds one, else None."""
    if scene is None:
        return None
    scene_mod = pipeline("blender.scene")
    return next((c for c in scene.collection.children if c.get(scene_mod.MADE_TAG)
                 and c.name.startswith(scene_mod.COLLECTION)), None)


def find_built_scene(scene):
    """A pipeline BuiltScene for what Build Scene made in ``scene``.

    Objects with a pass index are the dropped objects, meshes with index 0 the bin and
    ground. Raises ValueError when the scene cannot be rendered as the pipeline would.
    """
    scene_mod = pipeline("blender.scene")
    coll = built_collection(scene)
    if coll is None:
        raise ValueError("no scene built yet: press Build Scene")
    objects, statics = {}, []
    for ob in coll.all_objects:
        if ob.type != "MESH":
            continue
        if ob.pass_index == 0:
            statics.append(ob)
        elif ob.pass_index in objects:
            raise ValueError(f"objects {objects[ob.pass_index].name!r} and {ob.name!r} share pass index "
                             f"{ob.pass_index}; delete one or press Build Scene again")
        else:
            objects[ob.pass_index] = ob
    if scene.camera is None:
        raise ValueError("the scene has no camera: press Build Scene again")
    return scene_mod.BuiltScene(scene=scene, collection=coll, objects=objects, statics=statics, camera=scene.camera)


@contextlib.contextmanager
def only_built_rendered(scene, built):
    """Hide from rendering every object outside the pipeline's collection, as in a batch scene."""
    mine = set(built.collection.all_objects)
    hidden = [ob for ob in scene.objects if ob not in mine and not ob.hide_render]
    for ob in hidden:
        ob.hide_render = True
    try:
        yield hidden
    finally:
        for ob in hidden:
            ob.hide_render = False


def set_image(name: str, rgb: np.ndarray):
    """Create or update the Blender image ``name`` with (H, W, 3) uint8 display-referred pixels."""
    h, w = rgb.shape[:2]
    img = bpy.data.images.get(name)
    if img is not None and tuple(img.size) != (w, h):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=False)
        img[pipeline("blender.scene").MADE_TAG] = 1  # Remove Built Scene deletes it
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = rgb[::-1].astype(np.float32) / 255.0  # Blender's rows run bottom to top
    img.pixels.foreach_set(rgba.ravel())
    img.update()
    return img


def _find_window(pointer: int | None):
    """The open window whose ``as_pointer()`` is ``pointer``, else the first window (None without one)."""
    windows = list(bpy.context.window_manager.windows)
    return next((w for w in windows if w.as_pointer() == pointer), windows[0] if windows else None)


def _editor_for(image, window):
    """An open Image Editor to show ``image`` in: one showing an add-on image, else a free viewer
    (nothing shown, or a render result) in ``window`` or any window. None when there is none."""
    ours = {RGB_IMAGE, OVERLAY_IMAGE, BROWSER_IMAGE}
    windows = [window] + [w for w in bpy.context.window_manager.windows if w != window]
    areas = [a for w in windows if w is not None for a in w.screen.areas if a.type == "IMAGE_EDITOR"]
    for a in areas:
        if a.spaces.active.image is not None and a.spaces.active.image.name in ours:
            return a
    for a in areas:
        space = a.spaces.active
        if space.mode == "VIEW" and (space.image is None or space.image.type == "RENDER_RESULT"):
            return a
    return None


def show_image(image, window_pointer: int | None = None) -> bool:
    """Show ``image`` where the user sees it; False without a UI.

    An open Image Editor is reused (see ``_editor_for``). Without one, the largest 3D Viewport
    of the window (``window_pointer``: ``Window.as_pointer()`` of the window the user works
    in) is split in two and its left half becomes an Image Editor. The split is made from a timer,
    never from inside an operator or a property update: an operator that changes the screen
    or the context window under Blender's event handling is what left Render Preview's
    operator running after it had finished (see background.py).
    """
    if bpy.app.background or bpy.context.window_manager is None:
        return False
    area = _editor_for(image, _find_window(window_pointer))
    if area is not None:
        area.spaces.active.image = image
        area.tag_redraw()
        return True
    bpy.app.timers.register(functools.partial(_open_editor, image.name, window_pointer), first_interval=0.0)
    return True


def _open_editor(image_name: str, window_pointer: int | None):
    image = bpy.data.images.get(image_name)
    window = _find_window(window_pointer)
    if image is None or window is None:
        return None
    area = _editor_for(image, window)
    if area is None:
        areas = [a for a in window.screen.areas if a.type == "VIEW_3D"] or \
                [a for a in window.screen.areas if a.type not in ("TOPBAR", "STATUSBAR")]
        if not areas:
            return None
        big = max(areas, key=lambda a: a.width * a.height)
        before = {a.as_pointer() for a in window.screen.areas}
        region = next(r for r in big.regions if r.type == "WINDOW")
        with bpy.context.temp_override(window=window, screen=window.screen, area=big, region=region):
            bpy.ops.screen.area_split(direction="VERTICAL", factor=0.5)
        # Blender gives the new area the left half (its x is not laid out yet): the viewport the
        # artist works in keeps the right half and its sidebar stays where it was, beside the image.
        area = next((a for a in window.screen.areas if a.as_pointer() not in before), None)
        if area is None:
            return None
        area.type = "IMAGE_EDITOR"
        area.spaces.active.mode = "VIEW"
    area.spaces.active.image = image
    area.tag_redraw()
    bpy.app.timers.register(functools.partial(_fit, area.as_pointer(), window_pointer), first_interval=0.05)
    return None


def _fit(area_pointer: int, window_pointer: int | None):
    """Fit the image to its new editor once the editor has been laid out."""
    window = _find_window(window_pointer)
    area = next((a for a in window.screen.areas if a.as_pointer() == area_pointer), None) if window else None
    if area is None or area.type != "IMAGE_EDITOR":
        return None
    region = next(r for r in area.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, screen=window.screen, area=area, region=region):
        bpy.ops.image.view_all(fit_view=True)
    return None
