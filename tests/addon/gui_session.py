"""Drive the installed extension in a real Blender GUI (under Xvfb), as an artist would.

Run as ``blender FILE.blend --python gui_session.py`` with the extension installed in
$BLENDER_USER_RESOURCES; FILE.blend is the factory start-up file (cube, light, camera). Once
the window is up it enables the extension, loads presets/quick.toml, builds the scene (the
add-on's own scene, seen through the studio camera), starts Render Preview as a background
job while a 0.1 s timer counts UI ticks, waits for the overlay to reach the Image Editor,
then (when $AMODAL_GUI_DATASET is set) runs Generate Dataset into that folder, opens the
result in the dataset browser and steps to its second image. Every step rewrites $AMODAL_GUI_MARKER (JSON); when all is done it writes
$AMODAL_GUI_READY, and real-blender --gui-shot-when takes the final screenshot. Nothing waits a
fixed time: each step polls for the state it needs.
"""

import json
import os
import sys
import traceback

import addon_utils
import bpy

MODULE = "bl_ext.user_default.amodal_studio"
MARKER = os.environ["AMODAL_GUI_MARKER"]
READY = os.environ.get("AMODAL_GUI_READY", "")
DATASET = os.environ.get("AMODAL_GUI_DATASET", "")
seen = {"draws": 0, "statuses": [], "preview_statuses": [], "steps": [], "errors": [], "ticks": 0}


def write_marker():
    with open(MARKER + ".tmp", "w") as fh:
        json.dump(seen, fh, indent=1)
    os.replace(MARKER + ".tmp", MARKER)


def on_draw(panel, context):
    """Appended to the panel's draw(): runs only when Blender draws the panel."""
    wm = context.window_manager
    seen["draws"] += 1
    seen["panel"] = type(panel).__name__
    seen["category"] = context.region.active_panel_category
    for st, key in ((wm.amodal_job, "statuses"), (wm.amodal_preview, "preview_statuses")):
        if st.status and st.status not in seen[key]:
            seen[key].append(st.status)
    write_marker()


def tick():
    """A UI timer: it only advances while Blender's event loop runs."""
    seen["ticks"] += 1
    return 0.1


def win():
    return bpy.context.window_manager.windows[0]


def area_of(kind):
    return next((a for a in win().screen.areas if a.type == kind), None)


def region_of(area, kind="WINDOW"):
    return next(r for r in area.regions if r.type == kind)


def step(name, fn):
    seen["steps"].append(f"start {name}")
    write_marker()
    try:
        fn()
        seen["steps"].append(name)
    except Exception:
        seen["errors"].append(f"{name}: {traceback.format_exc()}")
    write_marker()


def poll(check, then, timeout_s=900.0, every=0.25, name="wait"):
    """Call ``then`` once ``check()`` is true (checked from a timer), or record a timeout."""
    state = {"left": timeout_s}

    def timer():
        try:
            ok = check()
        except Exception:
            seen["errors"].append(f"{name}: {traceback.format_exc()}")
            write_marker()
            return None
        if ok:
            then()
            return None
        state["left"] -= every
        if state["left"] <= 0:
            seen["errors"].append(f"{name}: timed out")
            write_marker()
            return None
        return every
    bpy.app.timers.register(timer, first_interval=every)


def setup():
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=lambda exc: seen["errors"].append(
        "enable: " + "".join(traceback.format_exception(exc))))
    if mod is None or not hasattr(bpy.types, "VIEW3D_PT_amodal_studio"):
        raise RuntimeError(f"{MODULE} did not enable")
    bpy.types.VIEW3D_PT_amodal_studio.append(on_draw)
    seen["user_scene"] = bpy.context.scene.name
    seen["user_objects"] = sorted(ob.name for ob in bpy.context.scene.objects)
    view = area_of("VIEW_3D")
    with bpy.context.temp_override(window=win(), screen=win().screen, area=view, region=region_of(view)):
        bpy.ops.screen.area_split(direction="VERTICAL", factor=0.62)
    bpy.app.timers.register(tick, first_interval=0.1, persistent=True)


def arrange():
    views = sorted((a for a in win().screen.areas if a.type == "VIEW_3D"), key=lambda a: a.x)
    views[-1].type = "IMAGE_EDITOR"
    space = views[0].spaces.active
    space.show_region_ui = True
    space.shading.type = "SOLID"
    space.shading.color_type = "RANDOM"


def build():
    view = area_of("VIEW_3D")
    quick = os.path.join(os.path.dirname(sys.modules[MODULE].__file__), "presets", "quick.toml")
    with bpy.context.temp_override(window=win(), area=view, region=region_of(view)):
        assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"}
        out = bpy.context.scene.amodal_settings.output
        out.num_train, out.num_val = 2, 0
        assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    scene = win().scene
    r3d = area_of("VIEW_3D").spaces.active.region_3d
    cam = scene.camera
    bin_ob = next(ob for ob in scene.objects if ob.name.startswith("Bin"))
    seen["built"] = {"scene": scene.name, "objects": sum(1 for ob in scene.objects if ob.pass_index > 0),
                     "view": r3d.view_perspective, "camera_display_size": cam.data.display_size,
                     "bin_size": max(bin_ob.dimensions), "user_objects_after":
                     sorted(ob.name for ob in bpy.data.scenes[seen["user_scene"]].objects)}


def start_preview():
    view = area_of("VIEW_3D")
    with bpy.context.temp_override(window=win(), area=view, region=region_of(view)):
        seen["preview_started"] = list(bpy.ops.amodal.render_preview("INVOKE_DEFAULT"))
    seen["ticks_at_preview_start"] = seen["ticks"]


def preview_done():
    st = bpy.context.window_manager.amodal_preview
    if st.status and st.status not in seen["preview_statuses"]:
        seen["preview_statuses"].append(st.status)
    return not st.running


def after_preview():
    seen["ticks_at_preview_end"] = seen["ticks"]
    editor = area_of("IMAGE_EDITOR")
    image = editor.spaces.active.image if editor else None
    seen["image_editor_shows"] = image.name if image else None
    seen["image_size"] = list(image.size) if image else None
    if editor:
        with bpy.context.temp_override(window=win(), area=editor, region=region_of(editor)):
            bpy.ops.image.view_all(fit_view=True)
    if DATASET:
        step("generate", generate)
        poll(generate_done, after_generate, name="generate")
    else:
        finish()


def generate_done():
    st = bpy.context.window_manager.amodal_job
    if st.status and st.status not in seen["statuses"]:
        seen["statuses"].append(st.status)
    return not st.running


def generate():
    view = area_of("VIEW_3D")
    bpy.context.scene.amodal_session.output_dir = DATASET
    with bpy.context.temp_override(window=win(), area=view, region=region_of(view)):
        assert bpy.ops.amodal.generate_dataset("INVOKE_DEFAULT") == {"RUNNING_MODAL"}


def after_generate():
    st = bpy.context.window_manager.amodal_job
    if st.status not in seen["statuses"]:
        seen["statuses"].append(st.status)
    step("browse", browse)
    finish()


def browse():
    view = area_of("VIEW_3D")
    with bpy.context.temp_override(window=win(), area=view, region=region_of(view)):
        assert bpy.ops.amodal.browse_open(directory=DATASET) == {"FINISHED"}
        assert bpy.ops.amodal.browse_step(step=1) == {"FINISHED"}
    mod = sys.modules[MODULE + ".operators"]
    ds = mod.browsed()
    idx = bpy.context.scene.amodal_session.browse_index
    editor = area_of("IMAGE_EDITOR")
    seen["browser"] = {"images": len(ds), "index": idx, "title": ds.title(idx - 1),
                       "instances": [[i.id, i.category, i.occlusion_rate, list(i.occluders)]
                                     for i in ds.instances(idx - 1)],
                       "editor_image": editor.spaces.active.image.name if editor else None}


def finish():
    bpy.app.timers.register(open_tab, first_interval=0.3)


def open_tab(tries=[0]):
    """Make "Amodal" the sidebar's active tab (read-only in Blender 4.x, so press Ctrl+Tab there)."""
    view = area_of("VIEW_3D")
    sidebar = region_of(view, "UI")
    seen["category"] = sidebar.active_panel_category
    write_marker()
    if sidebar.active_panel_category == "Amodal" or tries[0] > 40:
        bpy.app.timers.register(ready, first_interval=0.5)
        return None
    tries[0] += 1
    x, y = sidebar.x + sidebar.width - 8, sidebar.y + sidebar.height - 60  # over the tab strip
    win().event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win().event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
    return 0.3


def ready():
    """The panel has been drawn with the final state: let the screenshot be taken."""
    if seen["draws"] < 1:
        return 0.3
    seen["steps"].append("ready")
    write_marker()
    if READY:
        open(READY, "w").close()
    return None


def start():
    step("setup", setup)
    poll(lambda: sum(a.type == "VIEW_3D" for a in win().screen.areas) >= 2, then, name="split")
    return None


def then():
    step("arrange", arrange)
    step("build", build)
    step("preview", start_preview)
    poll(preview_done, after_preview, name="preview")


write_marker()
bpy.app.timers.register(start, first_interval=1.0)
