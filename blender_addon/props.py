"""The panel's settings: one Blender property per preset field, generated from the schema.

``AMODAL_PG_settings`` has one sub-group per config section (``settings.bin``,
``settings.objects``, ...) and, in each, one property per field of that section's
dataclass, named like the TOML key, with the field's doc as its tooltip and its bounds as
the property's limits. ``to_config()`` and ``from_config()`` convert losslessly:

- Blender stores float properties as 32-bit floats, so floats and ranges keep their exact
  64-bit value in an ID property beside the widget; a value typed into the widget is read
  back as the shortest decimal with the same float32 (typing 0.42 gives 0.42, not
  0.41999998688697815).
- Lists of choices (families, HDRIs, bin materials) are drawn as toggles but keep their
  order, since the sampler draws from them by position.
- The seed can exceed Blender's 32-bit integers, so it is a text field.
"""

from __future__ import annotations

import dataclasses
import os
import typing

import bpy
import numpy as np
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       IntVectorProperty, PointerProperty, StringProperty)

from . import browser_state
from ._pipeline import pipeline, presets_dir

config = pipeline("core.config.config")

__all__ = ["Field", "FIELDS", "SECTIONS", "CLASSES", "AMODAL_PG_settings", "AMODAL_PG_session",
           "AMODAL_PG_job", "bundled_presets", "show_preset"]

INT_MAX = 2**31 - 1
SOURCE = "Amodal Studio panel"
_UNITS = (("_kg_m3", "kg/m³"), ("_m_s", "m/s"), ("_rad_s", "rad/s"), ("_mm", "mm"), ("_deg", "°"),
          ("_px", "px"), ("_m", "m"), ("_w", "W"), ("_k", "K"))
_WORDS = {"xy": "XY", "hdri": "HDRI", "hdris": "HDRIs", "cpu": "CPU", "gpu": "GPU", "sobol": "Sobol"}
# Where the key alone reads badly: (section, key) -> label, unit included.
_LABELS = {
    ("objects", "count"): "Objects per bin",
    ("objects", "mesh_dir"): "Mesh folder",
    ("objects", "min_visible_px"): "Min visible area (px)",
    ("objects", "val_fraction"): "Val mesh share",
    ("physics", "fps"): "Frame rate (fps)",
    ("physics", "substeps"): "Substeps per frame",
    ("physics", "solver_iterations"): "Solver iterations per substep",
    ("physics", "max_frames"): "Frame limit (frames)",
    ("physics", "settle_frames"): "Settle window (frames)",
    ("physics", "linear_damping"): "Linear damping (per s)",
    ("physics", "angular_damping"): "Angular damping (per s)",
    ("lighting", "area_lights"): "Area lights per image",
    ("render", "samples"): "Samples per pixel",
    ("render", "threads"): "Threads (0 = all cores)",
    ("render", "adaptive_threshold"): "Adaptive threshold (0 = off)",
    ("output", "num_train"): "Train images",
    ("output", "num_val"): "Val images",
    ("output", "depth_scale_mm"): "Depth PNG unit (mm)",
}


# Choices whose identifier is a unit, so that capitalising it would misname it: (section, key) ->
# {choice: (label, description)}.
_CHOICES = {
    ("objects", "mesh_units"): {
        "m": ("m", "Metres: the mesh files' numbers are metres, each mesh keeps its real size"),
        "cm": ("cm", "Centimetres: the mesh files' numbers are centimetres, each mesh keeps its real size"),
        "mm": ("mm", "Millimetres: the mesh files' numbers are millimetres (as in BOP model folders), each mesh "
                     "keeps its real size"),
        "fit": ("fit", "Scale each mesh so that its longest side is drawn from Mesh size (m)"),
    },
}


def _words(text: str) -> str:
    words = [_WORDS.get(w, w) for w in text.split("_")]
    first = words[0] if words[0] in _WORDS.values() else words[0].capitalize()
    return " ".join([first, *words[1:]])


def tooltip(doc: str) -> str:
    """A field's doc as a Blender tooltip: starts with a capital letter."""
    return doc[:1].upper() + doc[1:]


@dataclasses.dataclass(frozen=True)
class Field:
    """One preset key and the widget that edits it.

    ``kind`` is one of range, int_range, float, int, big_int, bool, choice, path, set, shares, weights.
    """

    section: str
    key: str
    kind: str
    default: object
    doc: str
    lo: object
    hi: object
    choices: tuple | None

    @property
    def label(self) -> str:
        """What the panel shows: readable words, the unit in brackets."""
        if (self.section, self.key) in _LABELS:
            return _LABELS[(self.section, self.key)]
        for suffix, unit in _UNITS:
            if self.key.endswith(suffix):
                return f"{_words(self.key[:-len(suffix)])} ({unit})"
        return _words(self.key)

    @property
    def store(self) -> str:
        """ID-property name holding the exact value of float, range and set fields."""
        return "exact_" + self.key


def _kind(hint, meta) -> str:
    if hint is config.Range:
        return "range"
    if hint is config.IntRange:
        return "int_range"
    if hint is bool:
        return "bool"
    if hint is float:
        return "float"
    if hint is int:
        return "big_int" if meta["hi"] is not None and meta["hi"] > INT_MAX else "int"
    if hint is str:
        return "choice" if meta["choices"] else ("file" if meta.get("path") == "file" else "path")
    if hint is tuple:
        return "set"
    if hint is config.Shares:
        return "shares"
    if hint is config.Weights:
        return "weights"
    raise TypeError(f"no widget for config type {hint!r}")


def _schema() -> tuple:
    fields = []
    for sec in dataclasses.fields(config.SceneConfig):
        cls = typing.get_type_hints(config.SceneConfig)[sec.name]
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            m = f.metadata
            fields.append(Field(sec.name, f.name, _kind(hints[f.name], m), f.default, m["doc"], m["lo"], m["hi"],
                                m["choices"] or m["each"]))
    return tuple(fields)


FIELDS = _schema()
SECTIONS = tuple(dict.fromkeys(f.section for f in FIELDS))


def _shortest_float32(value: float) -> float:
    """What the user typed: the shortest decimal that rounds to the same float32 as ``value``."""
    return float(str(np.float32(value)))


def _choice_items(f: Field) -> list:
    """(identifier, label, description) of each choice of ``f``."""
    named = _CHOICES.get((f.section, f.key), {})
    return [(c, *named.get(c, (_words(c), f"{tooltip(f.doc)}: {c}"))) for c in f.choices]


def _limits(f: Field, cast) -> dict:
    out = {}
    if f.lo is not None:
        out["min"] = cast(f.lo)
    if f.hi is not None:
        out["max"] = cast(min(f.hi, INT_MAX) if cast is int else f.hi)
    return out


def _ordered(pg, f: Field) -> tuple:
    text = pg.get(f.store)
    if text is None:
        return tuple(f.default)
    return tuple(text.split(",")) if text else ()


def _weights_text(weights) -> str:
    """A weights field as typed: ``2, 3, 3, 2``, each number in its shortest exact form."""
    return ", ".join(f"{w:g}" if float(f"{w:g}") == w else repr(float(w)) for w in weights)


def _calibration_picked(self, context) -> None:
    """Show the picked calibration's image size: the file sets it, and to_config() refuses another."""
    path = self.calibration
    if path.startswith("//"):
        if not bpy.data.filepath:
            return  # to_config() names the problem
        path = bpy.path.abspath(path)
    try:
        cal = pipeline("core.config.calibration").load_calibration(path)
    except config.ConfigError:
        return  # to_config() names the file and what is wrong with it
    if (self.width_px, self.height_px) != (cal.width, cal.height):
        self.width_px, self.height_px = cal.width, cal.height


# File fields whose choice changes other fields: (section, key) -> update callback.
_FILE_PICKED = {("camera", "calibration"): _calibration_picked}


def _property(f: Field):
    common = {"name": f.label, "description": tooltip(f.doc)}
    if f.kind == "float":
        def getter(self):
            return float(self.get(f.store, f.default))

        def setter(self, value):
            self[f.store] = _shortest_float32(value)
        return FloatProperty(**common, default=f.default, precision=4, get=getter, set=setter, **_limits(f, float))
    if f.kind == "range":
        def getter(self):
            v = self.get(f.store)
            return (f.default.lo, f.default.hi) if v is None else (float(v[0]), float(v[1]))

        def setter(self, value):
            self[f.store] = [_shortest_float32(value[0]), _shortest_float32(value[1])]
        return FloatVectorProperty(**common, size=2, default=(f.default.lo, f.default.hi), precision=4,
                                   get=getter, set=setter, **_limits(f, float))
    if f.kind == "shares":
        # Three percentages; all zero (no valid target sums to 0) is the preset's [] (no target).
        def getter(self):
            v = self.get(f.store)
            return (0.0, 0.0, 0.0) if not v else tuple(float(x) for x in v)

        def setter(self, value):
            self[f.store] = [_shortest_float32(x) for x in value]
        return FloatVectorProperty(**common, size=3, default=(0.0, 0.0, 0.0), precision=2, get=getter, set=setter,
                                   **_limits(f, float))
    if f.kind == "int_range":
        return IntVectorProperty(**common, size=2, default=(f.default.lo, f.default.hi), **_limits(f, int))
    if f.kind == "int":
        return IntProperty(**common, default=f.default, **_limits(f, int))
    if f.kind == "big_int":
        return StringProperty(**common, default=str(f.default))
    if f.kind == "weights":
        # Typed as the TOML list's numbers, comma-separated ("2, 3, 3, 2"); empty is [].
        return StringProperty(**common, default=_weights_text(f.default))
    if f.kind == "bool":
        return BoolProperty(**common, default=f.default)
    if f.kind == "choice":
        return EnumProperty(**common, items=_choice_items(f), default=f.default)
    if f.kind == "path":
        return StringProperty(**common, default=f.default, subtype="DIR_PATH")
    if f.kind == "file":
        return StringProperty(**common, default=f.default, subtype="FILE_PATH", update=_FILE_PICKED.get((f.section, f.key)))
    if f.kind == "set":
        items = [(*item, 1 << i) for i, item in enumerate(_choice_items(f))]

        def getter(self):
            return sum(1 << f.choices.index(c) for c in _ordered(self, f))

        def setter(self, mask):
            chosen = {c for i, c in enumerate(f.choices) if mask & (1 << i)}
            old = _ordered(self, f)
            order = [c for c in old if c in chosen] + [c for c in f.choices if c in chosen and c not in old]
            self[f.store] = ",".join(order)
        return EnumProperty(**common, items=items, options={"ENUM_FLAG"}, default=set(f.default),
                            get=getter, set=setter)
    raise TypeError(f.kind)


def _read(pg, f: Field):
    """The TOML value of one field as the panel holds it."""
    if f.kind == "shares":
        v = [float(x) for x in (pg.get(f.store) or ())]
        return [] if not any(v) else v
    if f.kind in ("float", "range"):
        v = pg.get(f.store)
        if f.kind == "float":
            return float(f.default if v is None else v)
        return [f.default.lo, f.default.hi] if v is None else [float(v[0]), float(v[1])]
    if f.kind == "set":
        return list(_ordered(pg, f))
    v = getattr(pg, f.key)
    if f.kind == "int_range":
        return [int(v[0]), int(v[1])]
    if f.kind == "big_int":
        try:
            return int(v.strip())
        except ValueError:
            raise config.ConfigError(f"{SOURCE}: {f.section}.{f.key}: expected an integer, got {v!r}") from None
    if f.kind == "weights":
        try:
            return [float(x) for x in v.replace(",", " ").split()]
        except ValueError:
            raise config.ConfigError(f"{SOURCE}: {f.section}.{f.key}: expected numbers separated by commas, "
                                     f"got {v!r}") from None
    if f.kind in ("path", "file") and v.startswith("//"):
        if not bpy.data.filepath:
            raise config.ConfigError(f"{SOURCE}: {f.section}.{f.key}: {v!r} is relative to the .blend file, "
                                     "which is not saved yet; save it or choose an absolute folder")
        v = os.path.normpath(bpy.path.abspath(v))
    return v


def _write(pg, f: Field, value) -> None:
    if f.kind == "float":
        pg[f.store] = float(value)
    elif f.kind == "range":
        pg[f.store] = [float(value.lo), float(value.hi)]
    elif f.kind == "set":
        pg[f.store] = ",".join(value)
    elif f.kind == "shares":
        pg[f.store] = [float(x) for x in value]
    elif f.kind == "int_range":
        setattr(pg, f.key, (value.lo, value.hi))
    elif f.kind == "big_int":
        setattr(pg, f.key, str(value))
    elif f.kind == "weights":
        setattr(pg, f.key, _weights_text(value))
    else:
        setattr(pg, f.key, value)


def _section_class(section: str) -> type:
    fields = tuple(f for f in FIELDS if f.section == section)
    return type(f"AMODAL_PG_{section}", (bpy.types.PropertyGroup,), {
        "__module__": __name__,
        "__doc__": f"The [{section}] section of a preset",
        "__annotations__": {f.key: _property(f) for f in fields},
        "amodal_fields": fields,
    })


SECTION_CLASSES = tuple(_section_class(s) for s in SECTIONS)


class AMODAL_PG_settings(bpy.types.PropertyGroup):
    """Every preset value, one property per key (see pipeline/core/config/config.py)"""

    __annotations__ = {cls.__name__[len("AMODAL_PG_"):]: PointerProperty(type=cls) for cls in SECTION_CLASSES}

    def to_config(self):
        """The settings as a validated SceneConfig; ConfigError names the key that is wrong."""
        data = {s: {f.key: _read(getattr(self, s), f) for f in FIELDS if f.section == s} for s in SECTIONS}
        return config.config_from_dict(data, source=SOURCE)

    def from_config(self, cfg) -> None:
        """Show ``cfg`` (a SceneConfig) in the panel; ``to_config()`` gives it back unchanged."""
        for f in FIELDS:
            _write(getattr(self, f.section), f, getattr(getattr(cfg, f.section), f.key))


_PRESET_ITEMS = []  # Blender keeps pointers into the strings of an items callback: hold them here


def bundled_presets() -> list:
    """Paths of the presets shipped with the add-on, sorted by name."""
    folder = presets_dir()
    names = sorted(n for n in os.listdir(folder) if n.endswith(".toml")) if os.path.isdir(folder) else []
    return [os.path.join(folder, n) for n in names]


def _preset_items(self, context):
    """The shipped presets, and the preset file last loaded or saved when it is not one of them."""
    bundled = bundled_presets()
    items = [(p, os.path.splitext(os.path.basename(p))[0], f"Preset {p}", i) for i, p in enumerate(bundled)]
    if self.preset_file and self.preset_file not in bundled:
        name = os.path.splitext(os.path.basename(self.preset_file))[0]
        items.append((self.preset_file, f"{name} (file)", f"Preset file {self.preset_file}", len(bundled)))
    _PRESET_ITEMS[:] = items or [("", "(none shipped)", "No presets folder found", 0)]
    return _PRESET_ITEMS


def show_preset(session, path: str) -> None:
    """Make the preset dropdown of ``session`` show the preset file ``path`` (just loaded or saved)."""
    session.preset_file = path
    session.preset = path


def _browser_changed(self, context):
    browser_state.show_image(context)


class AMODAL_PG_session(bpy.types.PropertyGroup):
    """Panel state that is not part of a preset: which preset, which image, where to write"""

    preset: EnumProperty(name="Preset", description="A preset shipped with Amodal Studio, or the preset file "
                         "loaded or saved last; Load copies it into the settings below", items=_preset_items)
    preset_file: StringProperty(name="Preset file", subtype="FILE_PATH", default="",
                                description="The preset file loaded or saved last")
    preview_image: IntProperty(name="Image", min=1, default=1,
                               description="Which image of the dataset Build Scene makes: ids 1..num_train are "
                                           "the train images, the next num_val the val images, as in the batch "
                                           "output")
    output_dir: StringProperty(name="Output folder", subtype="DIR_PATH", default="",
                               description="Dataset folder Generate Dataset creates or resumes (the --out of "
                                           "the batch command)")
    browse_dir: StringProperty(name="Dataset folder", subtype="DIR_PATH", default="",
                               description="Exported dataset folder the browser shows")
    browse_index: IntProperty(name="Image", min=1, default=1, update=_browser_changed,
                              description="Which image of the open dataset the browser shows (train, then val)")
    browse_layers: EnumProperty(name="Show", options={"ENUM_FLAG"}, update=_browser_changed,
                                default={"visible", "occluded", "amodal"},
                                items=[("visible", "Visible", "Tint each object's visible pixels", 1),
                                       ("occluded", "Occluded", "Hatch each object's hidden part, drawn over "
                                                                "what hides it", 2),
                                       ("amodal", "Amodal", "Outline each object's whole (amodal) shape", 4)])


class AMODAL_PG_job(bpy.types.PropertyGroup):
    """State of the background dataset render (not saved in the .blend file)"""

    running: BoolProperty(name="Running", default=False)
    progress: FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR", default=0.0)
    done: IntProperty(name="Done", default=0)
    total: IntProperty(name="Total", default=0)
    status: StringProperty(name="Status", default="")
    failed: BoolProperty(name="Failed", default=False)
    command: StringProperty(name="Command", default="", description="The command line the job runs")


CLASSES = (*SECTION_CLASSES, AMODAL_PG_settings, AMODAL_PG_session, AMODAL_PG_job)
