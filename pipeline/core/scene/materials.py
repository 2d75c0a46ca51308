"""Material looks as plain data: the core decides, the Blender layer builds the nodes.

A :class:`MaterialSpec` maps onto one Principled BSDF (base colour, metallic, roughness,
transmission, IOR), a printed :class:`LabelSpec` laid over it through the mesh's UVs (a
can's or bottle's label, a carton's print: :mod:`.labels`), and :class:`Band` regions
painted over both between two object-space z heights: a bottle's cap, a jar's lid (with
labels off, the label is a plain band too). Colours are linear RGB (what the BSDF takes),
drawn in sRGB-like HSV so that palettes read naturally.
"""

from __future__ import annotations

import colorsys
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..config.config import MATERIAL_KINDS
from .assets import print_surface, top_disc
from .labels import design_label

__all__ = ["Band", "LabelSpec", "MaterialSpec", "MATERIAL_SPEC_KINDS", "DENSITY_KG_M3", "sample_material",
           "sample_bin_material", "srgb_to_linear", "sample_density", "own_look", "model_label"]

MATERIAL_SPEC_KINDS = MATERIAL_KINDS + ("glass", "own")
# Effective density of a closed item of each material, kg/m^3: packaging is mostly air
# (a cereal box ~120), a food can or a bottle is full (~1100). ``own`` (a user mesh's own,
# non-metal look: material unknown) takes ``[physics] density_kg_m3`` instead.
DENSITY_KG_M3 = {"plastic": 650.0, "metal": 1100.0, "cardboard": 120.0, "wood": 600.0, "rubber": 1100.0,
                 "glass": 1250.0}


def srgb_to_linear(rgb) -> tuple[float, float, float]:
    """sRGB display values (0-1) to linear RGB, the IEC 61966-2-1 transfer function."""
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return tuple(float(x) for x in lin)


@dataclass(frozen=True)
class Band:
    """A printed region painted over the base material between two heights.

    Attributes:
        z_lo: lower edge, object-space z, metres.
        z_hi: upper edge, object-space z, metres (> z_lo).
        color: linear RGB, 0-1.
        metallic: 0-1.
        roughness: 0-1.
    """

    z_lo: float
    z_hi: float
    color: tuple
    metallic: float = 0.0
    roughness: float = 0.5


@dataclass(frozen=True)
class LabelSpec:
    """A model's printed label over the base material (alpha 0: the base shows).

    Attributes:
        seed: the model's print seed; equal seeds are the same design.
        metallic: 0-1, of the print.
        roughness: 0-1, of the print.
        rgba: (H, W, 4) uint8 sRGB label image, rows top-first (:class:`~.labels.Label`).
        uv: (F, 3, 2) float32 per-corner UVs of the model's mesh (:mod:`.unwrap`); the
            print covers v in [0, 1], u repeats.
        top: (S, S, 4) uint8 print of the lid or cap, or None: a disc laid flat over the
            upward faces (object-space normal z > 0.9) above ``top_z``, object x and y over
            ``[-top_radius, top_radius]`` mapped onto the image.
        top_radius: m, object coordinates.
        top_z: m, object coordinates.
    """

    seed: int
    metallic: float
    roughness: float
    rgba: np.ndarray = field(compare=False, repr=False)
    uv: np.ndarray = field(compare=False, repr=False)
    top: np.ndarray | None = field(default=None, compare=False, repr=False)
    top_radius: float = 0.0
    top_z: float = 0.0


@dataclass(frozen=True)
class MaterialSpec:
    """One object's or the bin's look.

    Attributes:
        kind: one of ``MATERIAL_SPEC_KINDS`` (``MATERIAL_KINDS`` plus ``"glass"``).
        base_color: linear RGB, 0-1.
        metallic: 0-1.
        roughness: 0-1.
        transmission: 0 (opaque) to 1 (clear glass or plastic).
        ior: index of refraction, used where ``transmission > 0``.
        bands: printed regions over the base, bottom to top.
        pattern_scale: frequency of a procedural noise print, 1/m in object coordinates
            (Blender's Noise Texture ``Scale`` on object coordinates in metres); it modulates
            every band's colour, and the base colour when ``kind`` is cardboard or wood or
            the spec is ``filled``. 0 = none.
        own: the mesh file's own :class:`~.looks.SurfaceLook` (kind ``own`` or ``metal``);
            the Blender layer then builds its textures, PBR factors or vertex colours
            instead of the fields above.
        label: the printed :class:`LabelSpec` over the base, under the bands; or None.
        filled: the base colour is an opaque content seen through a clear wall (a full jar
            or bottle: food or a drink under the glass's or PET's gloss); ``pattern_scale``
            then varies it too.
    """

    kind: str
    base_color: tuple
    metallic: float = 0.0
    roughness: float = 0.5
    transmission: float = 0.0
    ior: float = 1.45
    bands: tuple = ()
    pattern_scale: float = 0.0
    own: object = None
    label: LabelSpec | None = None
    filled: bool = False

    def __post_init__(self):
        if self.kind not in MATERIAL_SPEC_KINDS:
            raise ValueError(f"material kind {self.kind!r} is not one of {', '.join(MATERIAL_SPEC_KINDS)}")
        for name in ("metallic", "roughness", "transmission"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} {getattr(self, name)} is outside [0, 1]")
        for band in self.bands:
            if not band.z_lo < band.z_hi:
                raise ValueError(f"band z_lo {band.z_lo} is not below z_hi {band.z_hi}")


def _hsv(rng, h, s, v) -> tuple[float, float, float]:
    """A linear RGB colour drawn from (lo, hi) ranges of display-space hue, saturation, value."""
    draw = [float(rng.uniform(*x)) if isinstance(x, tuple) else float(x) for x in (h, s, v)]
    return srgb_to_linear(colorsys.hsv_to_rgb(draw[0] % 1.0, draw[1], draw[2]))


def _print_color(rng) -> tuple[float, float, float]:
    """A bright packaging-print colour, sometimes white or near-black."""
    u = rng.random()
    if u < 0.12:
        return _hsv(rng, 0.0, (0.0, 0.05), (0.85, 0.97))
    if u < 0.2:
        return _hsv(rng, (0.0, 1.0), (0.0, 0.3), (0.05, 0.18))
    return _hsv(rng, (0.0, 1.0), (0.55, 1.0), (0.55, 0.95))


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _span(asset, region: str, fallback: tuple[float, float]) -> tuple[float, float]:
    """A recorded part region of the mesh, else a fraction ``fallback`` of its height."""
    regions = asset.mesh.metadata.get("regions", {})
    if region in regions:
        return tuple(float(z) for z in regions[region])
    z0, z1 = (float(z) for z in asset.mesh.bounds[:, 2])
    return z0 + fallback[0] * (z1 - z0), z0 + fallback[1] * (z1 - z0)


def _label(rng, span, metallic=0.0, roughness=(0.35, 0.7)) -> Band:
    return Band(span[0], span[1], _print_color(rng), metallic, _u(rng, *roughness))


def _can(asset, rng) -> MaterialSpec:
    lo, hi = _span(asset, "label", (0.08, 0.9))
    # Printed metal inks keep some of the can's sheen; paper labels on food tins do not.
    ink_metal = _u(rng, 0.3, 0.8) if rng.random() < 0.7 else 0.0
    bands = (Band(lo, hi, _print_color(rng), ink_metal, _u(rng, 0.2, 0.45)),)
    return MaterialSpec("metal", _hsv(rng, (0.55, 0.65), (0.0, 0.06), (0.8, 0.92)), 1.0,
                        _u(rng, 0.15, 0.35), bands=bands, pattern_scale=_u(rng, 30.0, 150.0))


# What fills a jar or a PET bottle: (share, display-space HSV ranges, transmission), or None
# for a clear content (water, a clear soft drink, brine) that keeps the wall's own tint. An
# opaque content (transmission 0) shows as a diffuse colour under the wall's clear gloss; a
# coloured clear one (honey, oil, cola) tints the light through it.
_FOODS = ((0.25, ((0.99, 1.04), (0.7, 0.9), (0.4, 0.7)), 0.0),     # tomato sauce, salsa
          (0.15, ((0.9, 0.99), (0.6, 0.9), (0.2, 0.45)), 0.0),     # jam
          (0.15, ((0.05, 0.1), (0.5, 0.8), (0.25, 0.5)), 0.0),     # spread, peanut butter
          (0.1, ((0.1, 0.15), (0.08, 0.25), (0.85, 0.95)), 0.0),   # mayonnaise, yoghurt
          (0.15, ((0.15, 0.25), (0.4, 0.7), (0.3, 0.55)), 0.0),    # pickles, pesto
          (0.12, ((0.08, 0.14), (0.5, 0.95), (0.6, 0.9)), 1.0),    # honey, oil
          (0.08, None, 1.0))                                       # brine
_DRINKS = ((0.5, None, 1.0),                                       # water, a clear soft drink
           (0.18, ((0.05, 0.09), (0.6, 0.9), (0.12, 0.3)), 1.0),   # cola, iced tea
           (0.12, ((0.0, 1.0), (0.5, 0.9), (0.6, 0.9)), 1.0),      # sports drink, lemonade
           (0.12, ((0.06, 0.14), (0.6, 0.95), (0.7, 0.95)), 0.0),  # orange juice, smoothie
           (0.08, ((0.1, 0.15), (0.0, 0.08), (0.88, 0.97)), 0.0))  # milk, drinking yoghurt
_CONTENTS_STREAM = 2  # the contents' seed stream beside the model's print seed (labels use the seed itself)


def _filled(spec: MaterialSpec, asset, table) -> MaterialSpec:
    """``spec`` (a clear jar or bottle) full of its model's content from ``table``.

    Every instance of a model holds the same content, as products of one kind do. It is
    drawn from the model's print seed, not from the instance's stream, so the instance's
    other draws (its density among them) stay as they were.
    """
    if asset.print_seed is None:
        return spec
    rng = np.random.default_rng([asset.print_seed, _CONTENTS_STREAM])
    shares = np.array([row[0] for row in table])
    _, hsv, transmission = table[int(rng.choice(len(table), p=shares / shares.sum()))]
    if hsv is None:
        return spec
    return dataclasses.replace(spec, base_color=_hsv(rng, *hsv), transmission=transmission,
                               filled=transmission == 0.0)


def _bottle(asset, rng) -> MaterialSpec:
    bands = (_label(rng, _span(asset, "label", (0.1, 0.6))),
             _label(rng, _span(asset, "cap", (0.88, 1.0)), roughness=(0.3, 0.6)))
    u = rng.random()
    if u < 0.3:
        tint = [(0.0, 0.0, 0.97), (0.3, 0.45, 0.6), (0.08, 0.8, 0.5), (0.55, 0.5, 0.7)][rng.integers(4)]
        return MaterialSpec("glass", _hsv(rng, *tint), 0.0, _u(rng, 0.0, 0.05), 1.0, 1.5, bands,
                            _u(rng, 40.0, 160.0))
    if u < 0.7:
        # PET, full: water or a clear soft drink (clear or lightly tinted), or the model's drink
        # of its own colour seen through the clear wall.
        spec = MaterialSpec("plastic", _hsv(rng, (0.0, 1.0), (0.0, 0.25), (0.9, 1.0)), 0.0,
                            _u(rng, 0.02, 0.12), _u(rng, 0.85, 1.0), 1.57, bands, _u(rng, 40.0, 160.0))
        return _filled(spec, asset, _DRINKS)
    return MaterialSpec("plastic", _print_color(rng), 0.0, _u(rng, 0.25, 0.5), 0.0, 1.5, bands,
                        _u(rng, 40.0, 160.0))


def _box(asset, rng) -> MaterialSpec:
    kraft = _hsv(rng, (0.07, 0.1), (0.35, 0.55), (0.55, 0.75))
    if rng.random() < 0.35:
        return MaterialSpec("cardboard", kraft, 0.0, _u(rng, 0.8, 0.95), pattern_scale=_u(rng, 200.0, 600.0))
    # Printed carton: the print is the base colour (noise-modulated as cardboard), maybe a stripe.
    lo, hi = _span(asset, "print", (0.0, 1.0))
    bands = ()
    if rng.random() < 0.5:
        mid, half = _u(rng, lo + 0.3 * (hi - lo), lo + 0.7 * (hi - lo)), _u(rng, 0.08, 0.25) * (hi - lo)
        bands = (Band(mid - half, mid + half, _print_color(rng), 0.0, _u(rng, 0.3, 0.6)),)
    return MaterialSpec("cardboard", _print_color(rng), 0.0, _u(rng, 0.4, 0.7), bands=bands,
                        pattern_scale=_u(rng, 20.0, 120.0))


def _jar(asset, rng) -> MaterialSpec:
    if rng.random() < 0.4:  # a painted lid: coloured, half the metal's sheen
        lid_color, lid_metal = _hsv(rng, (0.0, 1.0), (0.6, 0.9), (0.4, 0.8)), 0.5
    else:  # bare gold, tin or copper-tone steel
        hsv = [(0.12, 0.5, 0.8), (0.58, 0.03, 0.85), (0.06, 0.6, 0.7)][rng.integers(3)]
        lid_color, lid_metal = _hsv(rng, *hsv), 1.0
    lid = Band(*_span(asset, "lid", (0.85, 1.0)), lid_color, lid_metal, _u(rng, 0.2, 0.4))
    bands = (_label(rng, _span(asset, "label", (0.15, 0.7))), lid)
    spec = MaterialSpec("glass", _hsv(rng, (0.2, 0.5), (0.0, 0.08), (0.92, 1.0)), 0.0,
                        _u(rng, 0.0, 0.04), 1.0, 1.5, bands, _u(rng, 40.0, 160.0))
    return _filled(spec, asset, _FOODS)


def _ceramic(asset, rng) -> MaterialSpec:
    color = (_hsv(rng, 0.1, (0.0, 0.08), (0.85, 0.97)) if rng.random() < 0.3
             else _hsv(rng, (0.0, 1.0), (0.2, 0.85), (0.3, 0.9)))
    return MaterialSpec("plastic", color, 0.0, _u(rng, 0.05, 0.2), ior=1.5)


def _tube(asset, rng) -> MaterialSpec:
    bands = (_label(rng, _span(asset, "cap", (0.0, 0.12)), roughness=(0.25, 0.5)),)
    if rng.random() < 0.6:
        lo, hi = _span(asset, "body", (0.2, 0.9))
        mid, half = _u(rng, lo + 0.3 * (hi - lo), lo + 0.7 * (hi - lo)), _u(rng, 0.1, 0.3) * (hi - lo)
        bands += (Band(mid - half, mid + half, _print_color(rng), 0.0, _u(rng, 0.25, 0.45)),)
    base = _hsv(rng, 0.0, (0.0, 0.05), (0.88, 0.97)) if rng.random() < 0.5 else _print_color(rng)
    return MaterialSpec("plastic", base, 0.0, _u(rng, 0.25, 0.45), bands=bands,
                        pattern_scale=_u(rng, 40.0, 160.0))


def _pouch(asset, rng) -> MaterialSpec:
    # Foil-lined snack bags keep a metallic sheen under the print.
    metal = _u(rng, 0.3, 0.7) if rng.random() < 0.4 else 0.0
    bands = (Band(*_span(asset, "print", (0.0, 1.0)), _print_color(rng), metal, _u(rng, 0.1, 0.25)),)
    return MaterialSpec("plastic", _print_color(rng), metal, _u(rng, 0.1, 0.25), bands=bands,
                        pattern_scale=_u(rng, 20.0, 100.0))


def _user(asset, rng) -> MaterialSpec:
    kind = ("plastic", "metal", "rubber")[rng.integers(3)]
    if kind == "metal":
        return MaterialSpec("metal", _hsv(rng, (0.05, 0.15), (0.0, 0.4), (0.6, 0.95)), 1.0, _u(rng, 0.15, 0.5))
    if kind == "rubber":
        return MaterialSpec("rubber", _hsv(rng, (0.0, 1.0), (0.0, 0.6), (0.05, 0.5)), 0.0, _u(rng, 0.75, 0.95))
    return MaterialSpec("plastic", _print_color(rng), 0.0, _u(rng, 0.2, 0.6))


_SAMPLERS = {"can": _can, "bottle": _bottle, "box": _box, "jar": _jar, "mug": _ceramic,
             "cup": _ceramic, "tube": _tube, "pouch": _pouch, "carton": _box, "tall_bottle": _bottle,
             "canister": _can, "slim_box": _box, "user": _user}


def own_look(look) -> MaterialSpec:
    """The MaterialSpec that renders a file's own look."""
    return MaterialSpec(look.kind, tuple(look.base_color[:3]), look.metallic, look.roughness, own=look)


# Which of a family's bands stay when its label is printed (the others are what the print replaces).
_BANDS_WITH_LABEL = {"can": slice(0, 0), "canister": slice(0, 0), "bottle": slice(1, None),
                     "tall_bottle": slice(1, None), "jar": slice(1, None), "tube": slice(0, 1),
                     "box": slice(0, 0), "carton": slice(0, 0), "slim_box": slice(0, 0), "pouch": slice(0, 0)}
_LABELS: dict = {}  # (family, print_seed) -> labels.Label


def model_label(asset):
    """The :class:`~.labels.Label` of ``asset``'s model (drawn once per process), or None."""
    surface = print_surface(asset)
    if surface is None:
        return None
    key = (asset.family, asset.print_seed)
    if key not in _LABELS:
        if len(_LABELS) > 256:
            _LABELS.clear()
        disc = top_disc(asset)
        # The model's own top at scale 1 (rounded to 10 um), so a scaled variant draws its model's design.
        radius = None if disc is None else round(disc[0] / asset.scale, 5)
        _LABELS[key] = design_label(surface, asset.family, asset.print_seed, radius)
    return _LABELS[key]


def _with_label(spec: MaterialSpec, asset) -> MaterialSpec:
    """The spec with the model's printed label in place of the plain band(s) it replaces."""
    label = model_label(asset)
    if label is None or spec.own is not None:
        return spec
    base = srgb_to_linear(label.bare) if label.bare is not None else spec.base_color
    disc = top_disc(asset) if label.top is not None else None
    top = {} if disc is None else {"top": label.top, "top_radius": disc[0], "top_z": disc[1]}
    return dataclasses.replace(spec, base_color=base, bands=spec.bands[_BANDS_WITH_LABEL[asset.family]],
                               label=LabelSpec(asset.print_seed, label.metallic, label.roughness, label.rgba,
                                               print_surface(asset).uv, **top))


def sample_material(asset, rng: np.random.Generator, looks: str = "own", own_share: float = 0.5,
                    labels: bool = True) -> MaterialSpec:
    """A fitting look for one object instance; ``rng`` is per instance, so copies differ.

    Args:
        asset: an :class:`~.assets.Asset`; its family picks the palette and its mesh's
            ``metadata["regions"]`` place the bands (fractions of the height otherwise).
        looks: for an asset with its own look (``asset.look``): ``own`` keeps it,
            ``random`` draws a procedural one, ``mix`` keeps it with probability ``own_share``.
        labels: print the model's label (``objects.labels``). It takes no draws from
            ``rng``: turning labels off leaves every other choice of the scene as it was.
    """
    look = getattr(asset, "look", None)
    if look is not None and looks != "random":
        keep = looks == "own" or rng.random() < own_share
        if keep:
            return own_look(look)
    spec = _SAMPLERS.get(asset.family, _user)(asset, rng)
    return _with_label(spec, asset) if labels else spec


def sample_density(spec: MaterialSpec, own_density, rng: np.random.Generator) -> float:
    """An instance's density, kg/m^3: its material's (+-15 %), or ``own_density`` (a Range) for ``own``."""
    if spec.kind == "own":
        return own_density.sample(rng)
    return DENSITY_KG_M3[spec.kind] * float(rng.uniform(0.85, 1.15))


def sample_bin_material(kind: str, rng: np.random.Generator) -> MaterialSpec:
    """The bin's look for one of ``MATERIAL_KINDS``: crate plastic, cardboard, brushed metal, wood, rubber."""
    if kind == "plastic":
        crate = [(0.6, 0.75, 0.55), (0.0, 0.0, 0.35), (0.0, 0.0, 0.12), (0.33, 0.7, 0.45),
                 (0.0, 0.8, 0.6), (0.13, 0.85, 0.85), (0.07, 0.85, 0.85)][rng.integers(7)]
        h, s, v = crate
        return MaterialSpec("plastic", _hsv(rng, (h - 0.02, h + 0.02), (max(0.0, s - 0.1), s),
                                            (max(0.05, v - 0.1), v)), 0.0, _u(rng, 0.4, 0.7))
    if kind == "cardboard":
        return MaterialSpec("cardboard", _hsv(rng, (0.07, 0.1), (0.35, 0.55), (0.5, 0.72)), 0.0,
                            _u(rng, 0.8, 0.95), pattern_scale=_u(rng, 100.0, 400.0))
    if kind == "metal":
        return MaterialSpec("metal", _hsv(rng, (0.55, 0.62), (0.0, 0.05), (0.6, 0.8)), 1.0, _u(rng, 0.3, 0.5))
    if kind == "wood":
        return MaterialSpec("wood", _hsv(rng, (0.06, 0.1), (0.35, 0.6), (0.45, 0.8)), 0.0,
                            _u(rng, 0.55, 0.8), pattern_scale=_u(rng, 20.0, 60.0))
    if kind == "rubber":
        return MaterialSpec("rubber", _hsv(rng, (0.0, 1.0), (0.0, 0.2), (0.05, 0.2)), 0.0, _u(rng, 0.8, 0.95))
    raise ValueError(f"bin material kind {kind!r} is not one of {', '.join(MATERIAL_KINDS)}")
