"""Helpers for scripts that drive the installed extension in a real Blender GUI (gui_session.py, picture_session.py).

Imported inside Blender (``blender FILE.blend --python SCRIPT``): every wait polls the state it
needs from a ``bpy.app.timers`` function, never a fixed time, and what the script saw goes to a
JSON marker file that the host side reads.
"""

import json
import os
import sys
import time
import traceback

import addon_utils
import bpy

MODULE = "bl_ext.user_default.amodal_studio"
T0 = time.monotonic()


class Record(dict):
    """What the session saw, rewritten atomically to ``path`` (JSON) after every change."""

    def __init__(self, path: str, **fields):
        super().__init__(steps=[], errors=[], tracebacks=[], times=[], **fields)
        self.path = path
        self.write()

    def write(self) -> None:
        with open(self.path + ".tmp", "w") as fh:
            json.dump(self, fh, indent=1)
        os.replace(self.path + ".tmp", self.path)


def capture_output(record: Record) -> None:
    """Send all of Blender's output to ``record.path + ".log"`` and record every Python exception
    that reaches ``sys.excepthook`` (Blender reports an operator's or a timer's traceback there)."""
    log = open(record.path + ".log", "w", buffering=1)
    os.dup2(log.fileno(), 1)
    os.dup2(log.fileno(), 2)
    default = sys.excepthook

    def hook(kind, value, tb):
        record["tracebacks"].append("".join(traceback.format_exception(kind, value, tb)))
        record.write()
        default(kind, value, tb)
    sys.excepthook = hook


def win():
    return bpy.context.window_manager.windows[0]


def area_of(kind):
    return next((a for a in win().screen.areas if a.type == kind), None)


def region_of(area, kind="WINDOW"):
    return next(r for r in area.regions if r.type == kind)


def in_sidebar():
    """Context of a click in the 3D Viewport's sidebar, where the panel is."""
    view = area_of("VIEW_3D")
    return bpy.context.temp_override(window=win(), area=view, region=region_of(view, "UI"))


def editor_image():
    """[image name, area width, area height] of what the window's Image Editor shows, else None."""
    editor = area_of("IMAGE_EDITOR")
    if editor is None or editor.spaces.active.image is None:
        return None
    return [editor.spaces.active.image.name, editor.width, editor.height]


def enable(record: Record):
    """Enable the extension and open the 3D Viewport's sidebar (what pressing N does); returns the add-on."""
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=lambda exc: record["errors"].append(
        "enable: " + "".join(traceback.format_exception(exc))))
    if mod is None or not hasattr(bpy.types, "VIEW3D_PT_amodal_studio"):
        raise RuntimeError(f"{MODULE} did not enable")
    space = area_of("VIEW_3D").spaces.active
    space.show_region_ui = True
    space.shading.type = "SOLID"
    space.shading.color_type = "RANDOM"
    return sys.modules[MODULE]


def preset_path(name: str) -> str:
    return os.path.join(os.path.dirname(sys.modules[MODULE].__file__), "presets", name)


def step(record: Record, name: str, fn) -> bool:
    """Run ``fn``; record its name when it returns, its traceback when it raises."""
    record["times"].append([name, round(time.monotonic() - T0, 2)])
    record["steps"].append(f"start {name}")
    record.write()
    try:
        fn()
        record["steps"].append(name)
        return True
    except Exception:
        record["errors"].append(f"{name}: {traceback.format_exc()}")
        return False
    finally:
        record.write()


def poll(record: Record, check, then, name: str, timeout_s: float = 900.0, every: float = 0.25) -> None:
    """Call ``then`` once ``check()`` is true (checked from a timer), or record a timeout."""
    state = {"left": timeout_s}

    def timer():
        try:
            ok = check()
        except Exception:
            record["errors"].append(f"{name}: {traceback.format_exc()}")
            record.write()
            return None
        if ok:
            then()
            return None
        state["left"] -= every
        if state["left"] <= 0:
            record["errors"].append(f"{name}: timed out")
            record.write()
            return None
        return every
    bpy.app.timers.register(timer, first_interval=every)


def show_tab_then(record: Record, then, category: str = "Amodal") -> None:
    """Make ``category`` the sidebar's active tab, then run ``then`` as a timer.

    The tab is read-only from Python in Blender 4.x, so click down the tab strip (the sidebar's
    right edge) a few pixels at a time, as a user clicks a tab, until it is active; after the
    whole strip, ``then`` runs anyway.
    """
    state = {"y": None}

    def timer():
        sidebar = region_of(area_of("VIEW_3D"), "UI")
        record["category"] = sidebar.active_panel_category
        record.write()
        top = sidebar.y + sidebar.height
        state["y"] = top - 12 if state["y"] is None else state["y"] - 12
        if sidebar.active_panel_category == category or state["y"] < sidebar.y:
            bpy.app.timers.register(then, first_interval=0.5)
            return None
        x = sidebar.x + sidebar.width - 10
        win().event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=state["y"])
        win().event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=state["y"])
        win().event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=state["y"])
        return 0.1
    bpy.app.timers.register(timer, first_interval=0.3)


def children() -> list:
    """This Blender's child processes: [pid, state letter (Z: a zombie), command name]."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        name, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
        if int(rest[1]) == os.getpid():
            found.append([int(pid), rest[0], name])
    return found


def signal_ready(record: Record, ready_path: str) -> None:
    """Let ``real-blender --gui-shot-when`` take the screenshot once the screen has been drawn again."""
    def timer():
        record["steps"].append("ready")
        record.write()
        if ready_path:
            open(ready_path, "w").close()
        return None
    bpy.app.timers.register(timer, first_interval=0.5)
