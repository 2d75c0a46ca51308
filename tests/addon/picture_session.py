"""Set the real Blender GUI up for one of the add-on's documentation pictures (run by picture.py).

    blender FILE.blend --python picture_session.py      (FILE.blend: the factory start-up file)

$AMODAL_PICTURE_MODE picks the picture:

- ``browser``: opens the dataset folder $AMODAL_PICTURE_DATASET (a path relative to Blender's
  working directory, so the panel's folder field shows that and no machine path) in the
  dataset browser and shows image $AMODAL_PICTURE_IMAGE, or when that is 0 the image whose
  objects are most occluded (its hatching is what the picture is for).
- ``scene``: loads the preset $AMODAL_PICTURE_PRESET, builds image $AMODAL_PICTURE_IMAGE
  (0: the first) and renders its preview.

Either way the picture shows in the Image Editor the add-on opens in the default layout, the
sidebar shows the Amodal tab, and $AMODAL_GUI_READY is written for
``real-blender --gui-shot-when``; $AMODAL_GUI_MARKER records what was shown.
"""

import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gui_support as gui  # noqa: E402

MODE = os.environ["AMODAL_PICTURE_MODE"]
DATASET = os.environ.get("AMODAL_PICTURE_DATASET", "")
IMAGE = int(os.environ.get("AMODAL_PICTURE_IMAGE", "0") or 0)
PRESET = os.environ.get("AMODAL_PICTURE_PRESET", "")
record = gui.Record(os.environ["AMODAL_GUI_MARKER"], mode=MODE)
gui.capture_output(record)
WANTED = {"browser": "Amodal Dataset Browser", "scene": "Amodal Preview Masks"}[MODE]


def most_occluded(ds) -> int:
    """1-based index of the image with the most occluded area (sum of occlusion rates), first on ties."""
    def hidden(i):
        return sum(inst.occlusion_rate for inst in ds.instances(i) if inst.occlusion_rate == inst.occlusion_rate)
    return max(range(len(ds)), key=lambda i: (hidden(i), -i)) + 1


def browse():
    addon = sys.modules[gui.MODULE]
    session = bpy.context.scene.amodal_session
    session.browse_dir = DATASET
    with gui.in_sidebar():
        assert bpy.ops.amodal.browse_open(directory=DATASET) == {"FINISHED"}
    ds = addon.browser_state.browsed()
    session.browse_index = IMAGE or most_occluded(ds)
    idx = session.browse_index - 1
    record["shown"] = {"title": ds.title(idx), "images": len(ds),
                       "occluded": sum(1 for i in ds.instances(idx) if i.occlusion_rate > 0.0)}


def scene():
    session = bpy.context.scene.amodal_session
    with gui.in_sidebar():
        assert bpy.ops.amodal.load_preset(filepath=PRESET or gui.preset_path("quick.toml")) == {"FINISHED"}
        session.preview_image = IMAGE or 1
        assert bpy.ops.amodal.build_scene() == {"FINISHED"}
        bpy.ops.amodal.render_preview("INVOKE_DEFAULT")


def shown():
    st = bpy.context.window_manager.amodal_preview
    if MODE == "scene" and st.failed:
        raise RuntimeError(st.status)
    return (gui.editor_image() or [""])[0] == WANTED and not st.running


def start():
    gui.step(record, "enable", lambda: gui.enable(record))
    if gui.step(record, MODE, {"browser": browse, "scene": scene}[MODE]):
        gui.poll(record, shown, lambda: gui.show_tab_then(record, done), name="shown")
    return None


def done():
    record["editor"] = gui.editor_image()
    gui.signal_ready(record, os.environ.get("AMODAL_GUI_READY", ""))


bpy.app.timers.register(start, first_interval=1.0)
