"""Drive the installed extension in a real Blender GUI (under Xvfb), as an artist would.

Run as ``blender FILE.blend --python gui_session.py`` with the extension installed in
$BLENDER_USER_RESOURCES; FILE.blend is the factory start-up file (cube, light, camera) in
the default Layout workspace, with no Image Editor open. Once the window is up it enables
the extension, opens the 3D Viewport's sidebar (what pressing N does), loads
presets/quick.toml, builds the scene (the add-on's own scene, seen through the studio
camera), starts Render Preview as a background job while a 0.1 s timer counts UI ticks and
waits until the overlay shows in an Image Editor the add-on opened. When $AMODAL_GUI_DATASET
is set it then runs Generate Dataset into that folder until "Done", starts a second Generate
Dataset into $AMODAL_GUI_DATASET-cancel and cancels it once it renders, opens the first
dataset in the dataset browser and steps to its second image.

Every step rewrites $AMODAL_GUI_MARKER (JSON); when all is done it lists the session's child
processes (none may be left, not even a zombie) and writes $AMODAL_GUI_READY, and
real-blender --gui-shot-when takes the final screenshot. All of Blender's output goes to
$AMODAL_GUI_MARKER.log and every Python exception reaching ``sys.excepthook`` (which is how
Blender reports an operator's or a timer's traceback) is recorded. Nothing waits a fixed
time: each step polls for the state it needs.
"""

import json
import os
import sys
import time
import traceback

import addon_utils
import bpy

MODULE = "bl_ext.user_default.amodal_studio"
MARKER = os.environ["AMODAL_GUI_MARKER"]
READY = os.environ.get("AMODAL_GUI_READY", "")
DATASET = os.environ.get("AMODAL_GUI_DATASET", "")
seen = {"draws": 0, "statuses": [], "preview_statuses": [], "cancel_statuses": [], "steps": [], "errors": [],
        "tracebacks": [], "ticks": 0}

_log = open(MARKER + ".log", "w", buffering=1)
os.dup2(_log.fileno(), 1)
os.dup2(_log.fileno(), 2)


def _excepthook(kind, value, tb, _default=sys.excepthook):
    seen["tracebacks"].append("".join(traceback.format_exception(kind, value, tb)))
    write_marker()
    _default(kind, value, tb)


sys.excepthook = _excepthook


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


def in_viewport():
    """Context of a click in the 3D Viewport (the panel lives in its sidebar)."""
    view = area_of("VIEW_3D")
    return bpy.context.temp_override(window=win(), area=view, region=region_of(view, "UI"))


T0 = time.monotonic()


def step(name, fn):
    seen.setdefault("times", []).append([name, round(time.monotonic() - T0, 2)])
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
    seen["areas_at_start"] = sorted(a.type for a in win().screen.areas)
    seen["workspace"] = win().workspace.name
    space = area_of("VIEW_3D").spaces.active
    space.show_region_ui = True  # the artist presses N
    space.shading.type = "SOLID"
    space.shading.color_type = "RANDOM"
    bpy.app.timers.register(tick, first_interval=0.1, persistent=True)


def build():
    quick = os.path.join(os.path.dirname(sys.modules[MODULE].__file__), "presets", "quick.toml")
    with in_viewport():
        assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"}
        settings = bpy.context.scene.amodal_settings
        settings.output.num_train, settings.output.num_val = 2, 0
        settings.camera.width_px, settings.camera.height_px = 64, 48  # tiny: the test is about the UI
        settings.objects.count = (4, 5)
        seen["preset_shown"] = bpy.context.scene.amodal_session.preset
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
    with in_viewport():
        seen["preview_started"] = sorted(bpy.ops.amodal.render_preview("INVOKE_DEFAULT"))
    seen["ticks_at_preview_start"] = seen["ticks"]


def editor_image():
    """(name, area width, area height) of what the first Image Editor of the window shows, else None."""
    editor = area_of("IMAGE_EDITOR")
    if editor is None or editor.spaces.active.image is None:
        return None
    return [editor.spaces.active.image.name, editor.width, editor.height]


def preview_shown():
    st = bpy.context.window_manager.amodal_preview
    if st.status and st.status not in seen["preview_statuses"]:
        seen["preview_statuses"].append(st.status)
    if st.running:
        return False
    seen.setdefault("ticks_at_preview_end", seen["ticks"])
    return st.failed or editor_image() is not None


def after_preview():
    seen["image_editor_shows"] = editor_image()
    seen["windows_after_preview"] = len(bpy.context.window_manager.windows)
    seen["areas_after_preview"] = sorted(a.type for a in win().screen.areas)
    image = bpy.data.images.get("Amodal Preview Masks")
    seen["image_size"] = list(image.size) if image else None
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
    bpy.context.scene.amodal_session.output_dir = DATASET
    with in_viewport():
        seen["generate_started"] = sorted(bpy.ops.amodal.generate_dataset("INVOKE_DEFAULT"))


def after_generate():
    st = bpy.context.window_manager.amodal_job
    if st.status not in seen["statuses"]:
        seen["statuses"].append(st.status)
    seen["generate_failed"], seen["generate_final"] = st.failed, st.status
    step("generate again", generate_to_cancel)
    poll(rendering, cancel, name="second generate")


def generate_to_cancel():
    session = bpy.context.scene.amodal_session
    session.output_dir = DATASET + "-cancel"
    bpy.context.scene.amodal_settings.output.num_train = 50
    with in_viewport():
        assert bpy.ops.amodal.generate_dataset("INVOKE_DEFAULT") == {"FINISHED"}


def rendering():
    st = bpy.context.window_manager.amodal_job
    if st.status and st.status not in seen["cancel_statuses"]:
        seen["cancel_statuses"].append(st.status)
    return st.running and st.status.startswith("Rendering image")


def cancel():
    def press():
        with in_viewport():
            assert bpy.ops.amodal.cancel_dataset("INVOKE_DEFAULT") == {"FINISHED"}
    step("cancel", press)
    poll(generate_stopped, after_cancel, name="cancel")


def generate_stopped():
    st = bpy.context.window_manager.amodal_job
    if st.status and st.status not in seen["cancel_statuses"]:
        seen["cancel_statuses"].append(st.status)
    return not st.running


def after_cancel():
    bpy.context.scene.amodal_session.output_dir = DATASET
    bpy.context.scene.amodal_settings.output.num_train = 2
    step("browse", browse)
    poll(lambda: (editor_image() or [""])[0] == "Amodal Dataset Browser", finish, name="browser shown")


def browse():
    with in_viewport():
        assert bpy.ops.amodal.browse_open(directory=DATASET) == {"FINISHED"}
        assert bpy.ops.amodal.browse_step(step=1) == {"FINISHED"}
    ds = sys.modules[MODULE + ".operators"].browsed()
    idx = bpy.context.scene.amodal_session.browse_index
    seen["browser"] = {"images": len(ds), "index": idx, "title": ds.title(idx - 1),
                       "instances": [[i.id, i.category, i.occlusion_rate, list(i.occluders)]
                                     for i in ds.instances(idx - 1)]}


def children():
    """This Blender's child processes: [pid, state letter, command name]."""
    found = []
    for pid in os.listdir("/proc"):
        try:
            with open(f"/proc/{pid}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        name, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
        if pid.isdigit() and int(rest[1]) == os.getpid():
            found.append([int(pid), rest[0], name])
    return found


def finish():
    seen.setdefault("times", []).append(["finish", round(time.monotonic() - T0, 2)])
    seen["editor_at_end"] = editor_image()
    seen["children_at_end"] = children()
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
    step("build", build)
    step("preview", start_preview)
    poll(preview_shown, after_preview, name="preview")
    return None


write_marker()
bpy.app.timers.register(start, first_interval=1.0)
