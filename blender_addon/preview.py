"""Glue between the open file and the pipeline's Blender layer for Build Scene and Render Preview.

The artist may move or delete objects after Build Scene, so Render Preview does not keep
Python handles to the built scene (undo would invalidate them): it finds the objects the
pipeline made in the "Amodal Studio" collection, by the pass index the pipeline gave them.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import bpy
import numpy as np

from ._pipeline import pipeline

__all__ = ["PreviewResult", "built_collection", "BROWSER_IMAGE", "find_built_scene", "only_built_rendered", "set_image",
           "show_in_image_editor", "last_preview", "RGB_IMAGE", "OVERLAY_IMAGE"]

RGB_IMAGE = "Amodal Preview RGB"
OVERLAY_IMAGE = "Amodal Preview Masks"
BROWSER_IMAGE = "Amodal Dataset Browser"


@dataclass
class PreviewResult:
    """What the last Render Preview produced (the panel shows its summary).

    Attributes:
        rgb: (H, W, 3) uint8; instance_ids: (H, W) int32; pass_indices: K ints;
        masks: K pipeline.core.masks.ObjectMasks; overlay: (H, W, 3) uint8.
    """

    scene_name: str
    rgb: np.ndarray
    instance_ids: np.ndarray
    pass_indices: list
    masks: list
    overlay: np.ndarray

    def summary(self) -> str:
        hidden = sum(1 for m in self.masks if m.occlusion_rate > 0.5)
        return f"{len(self.masks)} objects, {hidden} over half occluded"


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


def show_in_image_editor(context, image) -> bool:
    """Show ``image`` in an open Image Editor, or open one (Blender's render window). False when headless."""
    def editors():
        for win in context.window_manager.windows:
            for area in win.screen.areas:
                if area.type == "IMAGE_EDITOR":
                    yield area
    area = next(editors(), None)
    if area is None and context.window is not None and not bpy.app.background:
        with context.temp_override(window=context.window):
            bpy.ops.render.view_show("INVOKE_DEFAULT")
        area = next(editors(), None)
    if area is None:
        return False
    area.spaces.active.image = image
    area.tag_redraw()
    return True
