"""The add-on's own scene: Build Scene builds there, so the artist's scenes are never touched.

The first Build Scene adds a scene "Amodal Studio" (tagged with ``SCENE_TAG``), copies the
panel settings into it and shows it in the window; the render, Cycles, rigid-body and
colour settings the pipeline writes all land on that scene. Every data-block the pipeline
or the add-on creates carries the pipeline's ``MADE_TAG``, so Remove Built Scene deletes
exactly those and the scene, then shows the scene the artist came from. Nothing is ever
purged: the artist's orphan data stays.
"""

from __future__ import annotations

import bpy

from ._pipeline import pipeline

__all__ = ["SCENE_TAG", "RETURN_TAG", "IMAGE_TAG", "find_studio", "built_image_id", "ensure_studio", "copy_settings",
           "remove_studio", "show_studio", "frame_built_scene", "tag"]

SCENE_TAG = "amodal_studio_scene"
RETURN_TAG = "amodal_studio_return_scene"
IMAGE_TAG = "amodal_studio_image_id"  # the dataset image id Build Scene built (annotation ids derive from it)
SCENE_NAME = "Amodal Studio"


def tag(ident):
    """Mark a data-block the add-on made (Remove Built Scene deletes it)."""
    ident[pipeline("blender.scene").MADE_TAG] = 1
    return ident


def find_studio():
    """The add-on's scene, or None."""
    return next((s for s in bpy.data.scenes if s.get(SCENE_TAG)), None)


def built_image_id(scene) -> int:
    """The dataset image id of the scene Build Scene made in ``scene`` (0 when unknown)."""
    return int(scene.get(IMAGE_TAG, 0)) if scene is not None else 0


def copy_settings(src, dst) -> None:
    """The panel settings and session of scene ``src`` onto scene ``dst``."""
    dst.amodal_settings.from_config(src.amodal_settings.to_config())
    for key in ("preview_image", "output_dir", "preset_file"):
        setattr(dst.amodal_session, key, getattr(src.amodal_session, key))
    if src.amodal_session.preset:  # the dropdown shows the same preset there
        dst.amodal_session.preset = src.amodal_session.preset


def ensure_studio(source):
    """The add-on's scene, made if missing; ``source`` is the scene the artist works in."""
    studio = find_studio()
    if studio is None:
        studio = bpy.data.scenes.new(SCENE_NAME)
        studio[SCENE_TAG] = 1
        tag(studio)
        _factory_defaults(studio)
    if source is not studio:
        studio[RETURN_TAG] = source.name
    return studio


def _factory_defaults(scene) -> None:
    """Settings where a new scene differs from the factory start-up scene the batch command renders in
    (Blender 4.3-5.0), so Build Scene + Render Preview give the batch command's pixels (Build Scene
    sets the preset's sampling pattern)."""
    vs = scene.view_settings
    if hasattr(vs, "white_balance_temperature"):
        vs.white_balance_temperature, vs.white_balance_tint = 6500.0, 10.0
    r = scene.render
    r.simplify_subdivision_render, r.simplify_child_particles_render = 6, 1.0


def _return_scene(studio):
    name = studio.get(RETURN_TAG, "")
    back = bpy.data.scenes.get(name)
    if back is None or back is studio:
        back = next((s for s in bpy.data.scenes if s is not studio), None)
    return back


def show_studio(context, studio) -> None:
    """Show ``studio`` in the current window."""
    if context.window is not None and context.window.scene is not studio:
        context.window.scene = studio


def remove_studio(context) -> int:
    """Delete the add-on's scene and everything tagged as made; show the artist's scene again.

    Returns how many data-blocks were removed.
    """
    scene_mod = pipeline("blender.scene")
    studio = find_studio()
    made = scene_mod.made_ids()
    if studio is not None:
        back = _return_scene(studio)
        if back is None:
            raise RuntimeError("the Amodal Studio scene is the file's only scene; add another before removing it")
        for win in context.window_manager.windows:
            if win.scene is studio:
                win.scene = back
        scene_mod.clear_scene(studio)
    rest = [i for i in scene_mod.made_ids() if not isinstance(i, bpy.types.Scene)]
    if rest:
        bpy.data.batch_remove(rest)
    if studio is not None:
        bpy.data.scenes.remove(studio)
    return len(made)


def _scene_radius(built) -> float:
    """Half the bin's largest outer dimension, m (the bin is the first static object)."""
    if built.statics:
        dims = built.statics[0].dimensions
        return max(0.05, 0.5 * max(dims.x, dims.y, dims.z))
    return 0.5


def frame_built_scene(context, built) -> int:
    """Size the camera's and lights' viewport drawing to the bin and look through the studio camera
    in every 3D Viewport showing the scene. Returns how many viewports now look through it."""
    radius = _scene_radius(built)
    for ob in built.collection.all_objects:
        if ob.type == "CAMERA":
            ob.data.display_size = 0.4 * radius
            ob.data.show_limits = False
    # Area lights are drawn at their real size (the preset's area_size_m), which is what they light with.
    framed = 0
    for win in context.window_manager.windows:
        if win.scene is not built.scene:
            continue
        for area in win.screen.areas:
            if area.type != "VIEW_3D":
                continue
            space = area.spaces.active
            space.clip_start = min(space.clip_start, 0.01)
            r3d = space.region_3d
            r3d.view_perspective = "CAMERA"
            space.lock_camera = False
            area.tag_redraw()
            framed += 1
    if framed and not bpy.app.background:
        # Fit the camera frame once the window shows the new scene (after this operator returns).
        bpy.app.timers.register(_fit_camera_views, first_interval=0.05)
    return framed


def _fit_camera_views():
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type != "VIEW_3D" or area.spaces.active.region_3d.view_perspective != "CAMERA":
                continue
            region = next((r for r in area.regions if r.type == "WINDOW"), None)
            if region is not None and win.scene.get(SCENE_TAG):
                with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region,
                                               scene=win.scene):
                    bpy.ops.view3d.view_center_camera()
    return None
