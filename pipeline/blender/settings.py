"""A snapshot of what the pipeline's renders write on a scene, to put it back afterwards.

The batch command renders in a throw-away scene; the add-on renders in a file the artist
owns, where a Render Preview must leave the render, Cycles, view-layer and Cycles-preference
settings exactly as they were (``settings_preserved``).
"""

from __future__ import annotations

import bpy

from .device import cycles_preferences, device_state, forget_device_choice, set_device_state

__all__ = ["settings_snapshot", "restore_settings", "settings_preserved"]


class _Stored(int):
    """The integer a Python-defined enum stores; ``_UNSET`` where none is (its default applies)."""


_UNSET = -1


def _is_stored_enum(struct, p) -> bool:
    """An enum of a Python-defined property group (Cycles' settings), kept as the integer it stores.

    Reading such an enum through RNA on a build that lacks the item it holds (Cycles'
    ``denoiser`` defaults to OpenImageDenoise, which Debian's Blender 4.3 does not have)
    prints a ``pyrna_enum_to_py ... matches no enum`` warning and returns ''; its stored
    integer reads silently and puts back exactly what was there.
    """
    return p.type == "ENUM" and not p.is_enum_flag and isinstance(struct, bpy.types.PropertyGroup)


def _struct_values(struct) -> dict:
    """Every writable plain (not pointer, not collection) property of an RNA struct."""
    out = {}
    for p in struct.bl_rna.properties:
        if p.is_readonly or p.type in ("POINTER", "COLLECTION") or p.identifier == "rna_type":
            continue
        if _is_stored_enum(struct, p):
            stored = struct.get(p.identifier)
            out[p.identifier] = _Stored(_UNSET if stored is None else stored)
            continue
        v = getattr(struct, p.identifier)
        out[p.identifier] = tuple(v) if getattr(p, "is_array", False) or p.type == "ENUM" and p.is_enum_flag \
            else v
    return out


def _restore_stored(struct, k: str, v: _Stored) -> bool:
    """Put a ``_Stored`` enum back; whether it had changed."""
    stored = struct.get(k)
    if (_UNSET if stored is None else stored) == v:
        return False
    if v == _UNSET:
        del struct[k]
    else:
        struct[k] = int(v)
    return True


def _restore_values(struct, values: dict) -> bool:
    """Put ``values`` back on ``struct``; whether a ``_Stored`` enum changed (its update callback,
    which an RNA write runs, did not)."""
    stored_changed = False
    for k, v in values.items():
        if isinstance(v, _Stored):
            stored_changed |= _restore_stored(struct, k, v)
            continue
        try:
            if getattr(struct, k) != v:
                setattr(struct, k, set(v) if isinstance(v, tuple) and isinstance(getattr(struct, k), set) else v)
        except (AttributeError, TypeError, ValueError):
            pass  # context-dependent or read-only in this state: nothing the pipeline writes
    return stored_changed


def _structs(scene) -> dict:
    return {"render": scene.render, "image_settings": scene.render.image_settings, "cycles": scene.cycles,
            "display_settings": scene.display_settings, "view_settings": scene.view_settings}


def settings_snapshot(scene) -> dict:
    """What the pipeline's renders write on ``scene`` and in the preferences, to put back later."""
    snap = {"structs": {k: _struct_values(v) for k, v in _structs(scene).items()},
            "view_layers": {vl.name: _struct_values(vl) for vl in scene.view_layers},
            "aovs": {vl.name: len(vl.aovs) for vl in scene.view_layers},
            "pointers": {"world": scene.world, "camera": scene.camera}, "frame": scene.frame_current}
    prefs = cycles_preferences()
    snap["prefs"] = device_state(prefs) if prefs is not None else None
    return snap


def restore_settings(scene, snap: dict) -> None:
    """Put back what ``settings_snapshot`` saw; a GPU choice made meanwhile is forgotten with it."""
    structs = _structs(scene)
    stored_changed = False
    for k, values in snap["structs"].items():
        stored_changed |= _restore_values(structs[k], values)
    for vl in scene.view_layers:
        if vl.name in snap["view_layers"]:
            _restore_values(vl, snap["view_layers"][vl.name])
            while len(vl.aovs) > snap["aovs"][vl.name]:
                vl.aovs.remove(vl.aovs[-1])
        if stored_changed:  # what Cycles' enum callbacks do: the passes a denoiser choice implies
            vl.update_render_passes()
    scene.world, scene.camera = snap["pointers"]["world"], snap["pointers"]["camera"]
    if scene.frame_current != snap["frame"]:
        scene.frame_set(snap["frame"])
    prefs = cycles_preferences()
    if prefs is not None and snap["prefs"] is not None and device_state(prefs) != snap["prefs"]:
        set_device_state(prefs, snap["prefs"])
        forget_device_choice()


class settings_preserved:
    """``with settings_preserved(scene): render_photoreal(...)`` leaves the scene's render, Cycles,
    colour-management, view-layer and Cycles-preference settings as they were before (for renders in a
    scene the artist owns; the batch command's throw-away scene does not need it)."""

    def __init__(self, scene):
        self.scene = scene

    def __enter__(self):
        self.snap = settings_snapshot(self.scene)
        return self

    def __exit__(self, *exc):
        restore_settings(self.scene, self.snap)
        return False
