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

import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gui_support as gui  # noqa: E402
from gui_support import area_of, editor_image, in_sidebar as in_viewport, poll, step  # noqa: E402

READY = os.environ.get("AMODAL_GUI_READY", "")
DATASET = os.environ.get("AMODAL_GUI_DATASET", "")
seen = gui.Record(os.environ["AMODAL_GUI_MARKER"], draws=0, statuses=[], preview_statuses=[], cancel_statuses=[],
                  ticks=0)
gui.capture_output(seen)


def on_draw(panel, context):
    """Appended to the panel's draw(): runs only when Blender draws the panel."""
    wm = context.window_manager
    seen["draws"] += 1
    seen["panel"] = type(panel).__name__
    seen["category"] = context.region.active_panel_category
    for st, key in ((wm.amodal_job, "statuses"), (wm.amodal_preview, "preview_statuses")):
        if st.status and st.status not in seen[key]:
            seen[key].append(st.status)
    seen.write()


def tick():
    """A UI timer: it only advances while Blender's event loop runs."""
    seen["ticks"] += 1
    return 0.1


def setup():
    seen["areas_at_start"] = sorted(a.type for a in gui.win().screen.areas)
    seen["workspace"] = gui.win().workspace.name
    gui.enable(seen)  # and the artist presses N
    bpy.types.VIEW3D_PT_amodal_studio.append(on_draw)
    seen["user_scene"] = bpy.context.scene.name
    seen["user_objects"] = sorted(ob.name for ob in bpy.context.scene.objects)
    bpy.app.timers.register(tick, first_interval=0.1, persistent=True)


def build():
    quick = gui.preset_path("quick.toml")
    with in_viewport():
        assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"}
        settings = bpy.context.scene.amodal_settings
        settings.output.num_train, settings.output.num_val = 2, 0
        settings.camera.width_px, settings.camera.height_px = 64, 48  # tiny: the test is about the UI
        settings.objects.count = (4, 5)
        seen["preset_shown"] = bpy.context.scene.amodal_session.preset
        assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    scene = gui.win().scene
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


def preview_shown():
    st = job_state("preview_statuses", "amodal_preview")
    if st.running:
        return False
    seen.setdefault("ticks_at_preview_end", seen["ticks"])
    return st.failed or editor_image() is not None


def after_preview():
    seen["image_editor_shows"] = editor_image()
    seen["windows_after_preview"] = len(bpy.context.window_manager.windows)
    seen["areas_after_preview"] = sorted(a.type for a in gui.win().screen.areas)
    seen["editor_left_of_viewport"] = area_of("IMAGE_EDITOR").x < area_of("VIEW_3D").x
    image = bpy.data.images.get("Amodal Preview Masks")
    seen["image_size"] = list(image.size) if image else None
    if DATASET:
        step(seen, "generate", generate)
        poll(seen, generate_done, after_generate, name="generate")
    else:
        finish()


def job_state(key: str, prop: str = "amodal_job"):
    """The job's state group, its status noted in ``seen[key]`` when new."""
    st = getattr(bpy.context.window_manager, prop)
    if st.status and st.status not in seen[key]:
        seen[key].append(st.status)
    return st


def generate_done():
    return not job_state("statuses").running


def generate():
    bpy.context.scene.amodal_session.output_dir = DATASET
    with in_viewport():
        seen["generate_started"] = sorted(bpy.ops.amodal.generate_dataset("INVOKE_DEFAULT"))


def after_generate():
    st = job_state("statuses")
    seen["generate_failed"], seen["generate_final"] = st.failed, st.status
    step(seen, "generate again", generate_to_cancel)
    poll(seen, rendering, cancel, name="second generate")


def generate_to_cancel():
    session = bpy.context.scene.amodal_session
    session.output_dir = DATASET + "-cancel"
    bpy.context.scene.amodal_settings.output.num_train = 50
    with in_viewport():
        assert bpy.ops.amodal.generate_dataset("INVOKE_DEFAULT") == {"FINISHED"}


def rendering():
    st = job_state("cancel_statuses")
    return st.running and st.status.startswith("Rendering image")


def cancel():
    def press():
        with in_viewport():
            assert bpy.ops.amodal.cancel_dataset("INVOKE_DEFAULT") == {"FINISHED"}
    step(seen, "cancel", press)
    poll(seen, generate_stopped, after_cancel, name="cancel")


def generate_stopped():
    return not job_state("cancel_statuses").running


def after_cancel():
    bpy.context.scene.amodal_session.output_dir = DATASET
    bpy.context.scene.amodal_settings.output.num_train = 2
    step(seen, "browse", browse)
    poll(seen, lambda: (editor_image() or [""])[0] == "Amodal Dataset Browser", finish, name="browser shown")


def browse():
    with in_viewport():
        assert bpy.ops.amodal.browse_open(directory=DATASET) == {"FINISHED"}
        assert bpy.ops.amodal.browse_step(step=1) == {"FINISHED"}
    ds = sys.modules[gui.MODULE + ".browser_state"].browsed()
    idx = bpy.context.scene.amodal_session.browse_index
    seen["browser"] = {"images": len(ds), "index": idx, "title": ds.title(idx - 1),
                       "instances": [[i.id, i.category, i.occlusion_rate, list(i.occluders)]
                                     for i in ds.instances(idx - 1)]}


def finish():
    seen["times"].append(["finish", round(gui.time.monotonic() - gui.T0, 2)])
    seen["editor_at_end"] = editor_image()
    seen["children_at_end"] = gui.children()
    gui.show_tab_then(seen, ready)


def ready():
    """The panel has been drawn with the final state: let the screenshot be taken."""
    if seen["draws"] < 1:
        return 0.3
    gui.signal_ready(seen, READY)
    return None


def start():
    step(seen, "setup", setup)
    step(seen, "build", build)
    step(seen, "preview", start_preview)
    poll(seen, preview_shown, after_preview, name="preview")
    return None


seen.write()
bpy.app.timers.register(start, first_interval=1.0)
