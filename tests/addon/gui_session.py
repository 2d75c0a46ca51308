"""Drive the installed extension in a real Blender GUI (under Xvfb), as an artist would.

Run as ``blender --factory-startup --python gui_session.py`` with the extension installed
in $BLENDER_USER_RESOURCES. Once the window is up it enables the extension, loads
presets/quick.toml from the extension, builds the scene, renders the preview into an Image
Editor beside the viewport, opens the "Amodal" sidebar tab and (when
$AMODAL_GUI_DATASET is set) starts Generate Dataset into that folder. Every draw of the
panel rewrites $AMODAL_GUI_MARKER (JSON) with what was drawn, so a test can tell that the
panel was registered and really drawn.
"""

import json
import math
import os
import sys
import traceback

import addon_utils
import bpy
from mathutils import Euler

MODULE = "bl_ext.user_default.amodal_studio"
MARKER = os.environ["AMODAL_GUI_MARKER"]
DATASET = os.environ.get("AMODAL_GUI_DATASET", "")
PREVIEW = os.environ.get("AMODAL_GUI_PREVIEW", "") == "1"
seen = {"draws": 0, "statuses": [], "steps": [], "errors": []}


def write_marker():
    with open(MARKER + ".tmp", "w") as fh:
        json.dump(seen, fh, indent=1)
    os.replace(MARKER + ".tmp", MARKER)


def on_draw(panel, context):
    """Appended to the panel's draw(): runs only when Blender draws the panel."""
    st = context.window_manager.amodal_job
    seen["draws"] += 1
    seen["panel"] = type(panel).__name__
    seen["category"] = context.region.active_panel_category
    seen["built_objects"] = sum(1 for ob in context.scene.objects if ob.pass_index > 0)
    seen["running"] = st.running
    if st.status and st.status not in seen["statuses"]:
        seen["statuses"].append(st.status)
    write_marker()


def window_region(area):
    return next(r for r in area.regions if r.type == "WINDOW")


def area_of(kind):
    screen = bpy.context.window_manager.windows[0].screen
    return next(a for a in screen.areas if a.type == kind)


def step(name, fn):
    seen["steps"].append(f"start {name}")
    write_marker()
    try:
        fn()
        seen["steps"].append(name)
    except Exception:
        seen["errors"].append(f"{name}: {traceback.format_exc()}")
    write_marker()


def setup():
    win = bpy.context.window_manager.windows[0]
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=lambda exc: seen["errors"].append(
        "enable: " + "".join(traceback.format_exception(exc))))
    if mod is None or not hasattr(bpy.types, "VIEW3D_PT_amodal_studio"):
        raise RuntimeError(f"{MODULE} did not enable")
    bpy.types.VIEW3D_PT_amodal_studio.append(on_draw)
    for ob in list(bpy.data.objects):  # the factory cube, light and camera
        bpy.data.objects.remove(ob)
    view = area_of("VIEW_3D")
    if PREVIEW:
        with bpy.context.temp_override(window=win, screen=win.screen, area=view, region=window_region(view)):
            bpy.ops.screen.area_split(direction="VERTICAL", factor=0.62)


def split_done() -> bool:
    """Whether the viewport split has reached the screen (it lands on a later redraw)."""
    win = bpy.context.window_manager.windows[0]
    return not PREVIEW or sum(a.type == "VIEW_3D" for a in win.screen.areas) >= 2


def arrange():
    """Runs after a redraw, once the split areas have their new positions."""
    win = bpy.context.window_manager.windows[0]
    views = sorted((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.x)
    if PREVIEW:
        views[-1].type = "IMAGE_EDITOR"
    view = views[0]
    space = next(s for s in view.spaces if s.type == "VIEW_3D")
    space.show_region_ui = True
    space.shading.type = "SOLID"
    space.shading.color_type = "RANDOM"
    space.overlay.show_floor = False
    r3d = space.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_location = (0.13, 0.075, 0.06)  # the bin left of the sidebar
    r3d.view_distance = 1.1
    r3d.view_rotation = Euler((math.radians(50), 0.0, math.radians(30))).to_quaternion()


def build_and_preview():
    win = bpy.context.window_manager.windows[0]
    view = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    quick = os.path.join(os.path.dirname(sys.modules[MODULE].__file__), "presets", "quick.toml")
    with bpy.context.temp_override(window=win, area=view):
        assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"}
        out = bpy.context.scene.amodal_settings.output
        out.num_train, out.num_val = 1, 0
        assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    if PREVIEW:
        with bpy.context.temp_override(window=win, area=view):
            assert bpy.ops.amodal.render_preview() == {"FINISHED"}
        editor = area_of("IMAGE_EDITOR")
        with bpy.context.temp_override(window=win, area=editor, region=window_region(editor)):
            bpy.ops.image.view_all(fit_view=True)


def generate():
    win = bpy.context.window_manager.windows[0]
    view = area_of("VIEW_3D")
    bpy.context.scene.amodal_session.output_dir = DATASET
    with bpy.context.temp_override(window=win, area=view):
        assert bpy.ops.amodal.generate_dataset() == {"RUNNING_MODAL"}


def open_tab(tries=[0]):
    """Make "Amodal" the sidebar's active tab (read-only in Blender 4.x, so press Ctrl+Tab there)."""
    win = bpy.context.window_manager.windows[0]
    view = area_of("VIEW_3D")
    sidebar = next(r for r in view.regions if r.type == "UI")
    seen["category"] = sidebar.active_panel_category
    write_marker()
    if sidebar.active_panel_category == "Amodal" or tries[0] > 12:
        return None
    tries[0] += 1
    x, y = sidebar.x + sidebar.width - 8, sidebar.y + sidebar.height - 60  # over the tab strip
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
    return 0.3


def start():
    step("setup", setup)
    bpy.app.timers.register(then, first_interval=0.5)
    return None


def then(waited=[0]):
    if not split_done() and waited[0] < 40:  # under load a redraw can take seconds
        waited[0] += 1
        return 0.25
    step("arrange", arrange)
    step("build", build_and_preview)
    if DATASET:
        step("generate", generate)
    bpy.app.timers.register(open_tab, first_interval=0.5)
    return None


write_marker()
bpy.app.timers.register(start, first_interval=1.0)
