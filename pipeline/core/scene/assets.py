"""The object library: procedural everyday items made with trimesh, plus user meshes.

Every mesh is in object coordinates: metres, origin at the centre of mass, +z the item's
"up" axis. A model is regenerated from its seed alone (``build_library``), so any process
(the Blender layer, a test, a later pose-reuse script) gets the identical vertices.

Generators record the z ranges of their printable parts (label, cap, lid) in
``mesh.metadata["regions"]`` as ``{name: (z_lo, z_hi)}`` in object coordinates, metres;
:mod:`.materials` paints its bands there.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass

import numpy as np
import trimesh

from ..config.config import FAMILIES, ObjectsConfig
from .hull import convex_hull, hull_volume
from .unwrap import PrintSurface, box_surface, pouch_surface, tube_surface, wrap_surface
from .user_meshes import load_user_meshes, split_user_meshes

__all__ = ["Asset", "build_library", "GENERATORS", "CONCAVE_FAMILIES", "SPLITS",
           "make_can", "make_bottle", "make_box", "make_jar", "make_mug", "make_cup",
           "make_tube", "make_pouch", "is_concave", "category_names", "scaled_variant", "print_surface",
           "top_disc", "PRINTED_FAMILIES", "PRINTED_TOPS"]

SPLITS = ("train", "val")
CONCAVE_FAMILIES = frozenset({"mug", "cup"})
# A user mesh filling less of its convex hull than this counts as concave (a bowl, a
# mug); a convex hull collision shape would leave its neighbours floating in the cavity.
CONCAVE_FILL_RATIO = 0.7
# Ring resolution of revolved bodies: smooth enough for a 640 px top view, cheap for physics.
SECTIONS = 40


@dataclass(frozen=True, eq=False)
class Asset:
    """One object model; equal and hashed by ``name``, which is unique in a library.

    Attributes:
        name: unique model name, ``"<family>_<split>_<index:02d>"`` or ``"user_<file stem>"``.
        family: one of ``FAMILIES`` or ``"user"``.
        split: ``"train"`` or ``"val"``; no model is in both.
        mesh: object coordinates in metres, origin at the centre of mass, +z up.
        concave: True when a convex hull collision shape would be badly wrong (mugs, cups,
            hollow user meshes); the scene then applies ``concave_collision``.
        source: the user mesh file, or ``""`` for a procedural model.
        look: the file's own :class:`~.looks.SurfaceLook` (aligned with ``mesh.vertices``), or None.
        volume_m3: enclosed volume, m^3 (the convex hull's for an open surface).
        category: COCO category name (``[objects] categories``).
        category_id: its COCO id, the same in both splits.
        bop_obj_id: the BOP object id of a model from a BOP folder, else None.
        signature: ``user_meshes.geometry_signature`` of the mesh (user meshes), else None.
        scale: factor this instance variant was scaled by (``scale_jitter``); 1 for the model.
        normals: (V, 3) vertex normals from the user mesh file, aligned with ``mesh.vertices``,
            or None (shaded by ``render.sharp_edge_deg``, pipeline/core/scene/shading.py).
        print_seed: seed of the model's printed label (:mod:`.labels`), from its own seed
            stream; None for models that carry no print (mugs, cups, user meshes).
    """

    name: str
    family: str
    split: str
    mesh: trimesh.Trimesh
    concave: bool
    source: str = ""
    look: object = None
    volume_m3: float = 0.0
    category: str = "object"
    category_id: int = 1
    bop_obj_id: int | None = None
    signature: object = None
    scale: float = 1.0
    normals: object = None
    print_seed: int | None = None

    def __eq__(self, other):
        return isinstance(other, Asset) and other.name == self.name

    def __hash__(self):
        return hash(self.name)


def _revolve(profile, sections: int = SECTIONS) -> trimesh.Trimesh:
    """Revolve an (r, z) profile about +z; a profile from axis to axis gives a closed solid."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _ring_mesh(rings: np.ndarray) -> trimesh.Trimesh:
    """Close a stack of rings into a watertight tube with fan caps at both ends.

    Args:
        rings: (S, N, 3) float, S >= 2 rings of N points each, all with the same winding.
    """
    s, n = rings.shape[:2]
    verts = np.concatenate([rings.reshape(-1, 3), rings[0].mean(0)[None], rings[-1].mean(0)[None]])
    idx = np.arange(s * n).reshape(s, n)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    side = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    first, last = s * n, s * n + 1
    cap0 = np.stack([np.full(n, first), np.roll(idx[0], -1), idx[0]], -1)
    cap1 = np.stack([np.full(n, last), idx[-1], np.roll(idx[-1], -1)], -1)
    mesh = trimesh.Trimesh(verts, np.concatenate([side, cap0, cap1]), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _loft(sections, n: int = 28) -> trimesh.Trimesh:
    """A closed solid through elliptical cross sections ``(z, a, b)`` (semi-axes along x, y)."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rings = np.array([np.stack([a * np.cos(phi), b * np.sin(phi), np.full(n, z)], -1)
                      for z, a, b in sections])
    return _ring_mesh(rings)


def _sweep_circle(path: np.ndarray, radius: float, n: int = 12) -> trimesh.Trimesh:
    """A capped circular tube along a path in the xz-plane (the binormal is always +y)."""
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    y = np.array([0.0, 1.0, 0.0])
    normal = np.cross(y, tangent)
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rings = (path[:, None, :] + radius * (np.cos(phi)[None, :, None] * normal[:, None, :]
                                          + np.sin(phi)[None, :, None] * y))
    return _ring_mesh(rings)


def _finish(mesh: trimesh.Trimesh, regions: dict | None = None) -> trimesh.Trimesh:
    """Move the origin to the centre of mass and shift the recorded part regions with it."""
    centre = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.centroid, dtype=np.float64)
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64) - centre,
                           np.asarray(mesh.faces), process=False)
    mesh.metadata["regions"] = {k: (float(lo - centre[2]), float(hi - centre[2]))
                                for k, (lo, hi) in (regions or {}).items()}
    return mesh


def make_can(rng: np.random.Generator, radius=(0.026, 0.042), height=(0.07, 0.16)) -> trimesh.Trimesh:
    """A beverage or food can: a cylinder with a rolled top rim and a domed base."""
    r = rng.uniform(*radius)
    h = rng.uniform(*height)
    neck = rng.uniform(0.008, 0.014)
    profile = [(0.0, 0.004), (0.8 * r, 0.0), (0.92 * r, 0.0), (r, 0.007), (r, h - neck),
               (0.9 * r, h - 0.003), (0.91 * r, h), (0.86 * r, h), (0.85 * r, h - 0.004),
               (0.0, h - 0.004)]
    return _finish(_revolve(profile), {"label": (0.009, h - neck - 0.002), "lid": (h - neck, h)})


def make_bottle(rng: np.random.Generator, radius=(0.025, 0.04), height=(0.12, 0.18)) -> trimesh.Trimesh:
    """A drinks or shampoo bottle: body, curved shoulder, neck and screw cap (solid)."""
    r = rng.uniform(*radius)
    h = rng.uniform(*height)
    rn = max(0.011, rng.uniform(0.35, 0.5) * r)
    rc = rn + rng.uniform(0.001, 0.003)
    hc = rng.uniform(0.012, 0.022)
    neck = rng.uniform(0.008, 0.025)
    z_cap = h - hc
    z_neck = z_cap - neck
    z_sh = z_neck - rng.uniform(0.2, 0.35) * z_neck
    t = np.linspace(0.0, 1.0, 7)[1:-1]
    shoulder = [(rn + (r - rn) * 0.5 * (1 + np.cos(np.pi * u)), z_sh + (z_neck - z_sh) * u) for u in t]
    profile = ([(0.0, 0.003), (0.85 * r, 0.0), (r, 0.006), (r, z_sh)] + shoulder
               + [(rn, z_neck), (rn, z_cap), (rc, z_cap), (rc, h - 0.002), (rc - 0.002, h), (0.0, h)])
    label = (rng.uniform(0.12, 0.25) * z_sh, rng.uniform(0.8, 0.95) * z_sh)
    return _finish(_revolve(profile), {"label": label, "cap": (z_cap, h)})


def make_box(rng: np.random.Generator, length=(0.06, 0.16), width=(0.4, 0.9), depth=(0.2, 0.7)) -> trimesh.Trimesh:
    """A product carton lying on its largest face, edges sometimes chamfered (``width`` and
    ``depth`` are fractions of the drawn length)."""
    a = rng.uniform(*length)
    b = rng.uniform(*width) * a
    c = max(0.02, rng.uniform(*depth) * a)
    half = np.array([a, b, c]) / 2.0
    bevel = rng.uniform(0.0, 0.004)
    if bevel < 0.0008:
        mesh = trimesh.creation.box(extents=2.0 * half)
    else:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        inset = np.array([[bevel, bevel, 0.0], [bevel, 0.0, bevel], [0.0, bevel, bevel]])
        pts = np.concatenate([signs * (half - d) for d in inset])
        mesh = trimesh.Trimesh(*convex_hull(pts))  # plain numpy: no scipy in the Blender extension
    return _finish(mesh, {"print": (-half[2], half[2])})


def make_jar(rng: np.random.Generator) -> trimesh.Trimesh:
    """A wide-mouth jar with a short shoulder and a screw lid."""
    r = rng.uniform(0.035, 0.055)
    h = rng.uniform(0.07, 0.13)
    hl = rng.uniform(0.012, 0.02)
    rm = rng.uniform(0.85, 0.93) * r
    rl = rm + rng.uniform(0.002, 0.004)
    zb = h - hl
    profile = [(0.0, 0.002), (0.92 * r, 0.0), (r, 0.005), (r, zb - 0.012), (0.97 * r, zb - 0.006),
               (rm, zb - 0.002), (rm, zb), (rl, zb), (rl, h - 0.002), (rl - 0.002, h), (0.0, h)]
    label = (rng.uniform(0.12, 0.25) * zb, rng.uniform(0.7, 0.8) * zb)
    return _finish(_revolve(profile), {"label": label, "lid": (zb, h)})


def make_mug(rng: np.random.Generator) -> trimesh.Trimesh:
    """A mug: a hollow cylinder with a thick bottom and a D-shaped handle on +x (concave).

    The body is one revolved closed wall profile (watertight); the handle is a swept tube
    whose ends sit inside the wall, joined by concatenation, which renders and collides
    correctly and keeps every edge manifold.
    """
    r = rng.uniform(0.035, 0.047)
    h = rng.uniform(0.08, 0.105)
    t = rng.uniform(0.003, 0.005)
    b = rng.uniform(0.005, 0.008)
    body = _revolve([(0.0, 0.0), (r - 0.003, 0.0), (r, 0.003), (r, h), (r - t, h),
                     (r - t, b), (0.0, b)])
    rh = rng.uniform(0.004, 0.006)
    reach = rng.uniform(0.02, 0.03)
    z1, z2 = rng.uniform(0.2, 0.3) * h, rng.uniform(0.75, 0.85) * h
    zm, half = (z1 + z2) / 2.0, (z2 - z1) / 2.0
    theta = np.linspace(np.pi / 2, -np.pi / 2, 15)
    arc = np.stack([r + 0.003 + (reach - 0.003) * np.cos(theta), np.zeros_like(theta),
                    zm + half * np.sin(theta)], -1)
    root = r - 0.6 * t
    path = np.concatenate([[[root, 0.0, z2]], arc, [[root, 0.0, z1]]])
    handle = _sweep_circle(path, rh)
    return _finish(trimesh.util.concatenate([body, handle]))


def make_cup(rng: np.random.Generator) -> trimesh.Trimesh:
    """A tapered drinking cup or tumbler, open at the top (concave)."""
    rt = rng.uniform(0.032, 0.045)
    rb = rng.uniform(0.65, 0.85) * rt
    h = rng.uniform(0.07, 0.11)
    t = rng.uniform(0.002, 0.003)
    b = rng.uniform(0.003, 0.005)
    lip = rng.uniform(0.0, 0.0015)
    profile = [(0.0, 0.0), (rb, 0.0), (rt, h - 0.002), (rt + lip, h - 0.001), (rt + lip, h),
               (rt - t, h), (rb - t + (rt - rb) * b / h, b), (0.0, b)]
    return _finish(_revolve(profile))


def make_tube(rng: np.random.Generator) -> trimesh.Trimesh:
    """A toothpaste-like tube standing on its cap, round at the cap and crimped flat at the end."""
    r = rng.uniform(0.012, 0.02)
    length = rng.uniform(0.10, 0.18)
    rc = rng.uniform(0.55, 0.9) * r
    hc = rng.uniform(0.01, 0.018)
    seal = rng.uniform(0.006, 0.012)
    flat = 0.0008
    z0 = hc + 0.006
    zs = np.linspace(z0, length - seal, 10)
    f = ((zs - z0) / (length - seal - z0)) ** 1.3
    # Flattening keeps the perimeter: a circle of radius r becomes a strip ~pi r / 2 wide.
    body = [(z, r * (1 + (np.pi / 2 - 1) * u), r * (1 - u) + flat * u) for z, u in zip(zs, f)]
    a_end = body[-1][1]
    sections = ([(0.0, rc, rc), (hc, rc, rc), (hc, 0.5 * r, 0.5 * r), (hc + 0.002, 0.85 * r, 0.85 * r)]
                + body + [(length, a_end * 1.02, flat)])
    return _finish(_loft(sections), {"cap": (0.0, hc), "body": (z0, length - seal)})


def _slab(x: np.ndarray, y: np.ndarray, half_thickness: np.ndarray) -> trimesh.Trimesh:
    """A closed slab over an (x, y) grid with top at +h(x, y) and bottom at -h(x, y)."""
    nx, ny = len(x), len(y)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    top = np.stack([gx, gy, half_thickness], -1).reshape(-1, 3)
    bottom = top * np.array([1.0, 1.0, -1.0])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    off = nx * ny
    loop = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    nxt = np.roll(loop, -1)
    sides = np.concatenate([np.stack([loop, loop + off, nxt], -1), np.stack([nxt, loop + off, nxt + off], -1)])
    faces = np.concatenate([quads, quads[:, ::-1] + off, sides])
    mesh = trimesh.Trimesh(np.concatenate([top, bottom]), faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def make_pouch(rng: np.random.Generator) -> trimesh.Trimesh:
    """A pillow-shaped soft packet lying flat: sealed flat ends along x, rounded folds along y."""
    length = rng.uniform(0.10, 0.18)
    width = rng.uniform(0.07, 0.13)
    thick = rng.uniform(0.012, 0.035)
    seal = rng.uniform(0.006, 0.012)
    flat = 0.0006
    x = np.linspace(-length / 2, length / 2, 29)
    y = np.linspace(-width / 2, width / 2, 19)
    u = np.clip(np.abs(x) / (length / 2 - seal), 0.0, 1.0)
    v = np.abs(y) / (width / 2)
    gx = (1.0 - u ** 2) ** 0.7
    gy = (1.0 - v ** 2) ** 0.5
    h = flat + (thick / 2 - flat) * gx[:, None] * gy[None, :]
    return _finish(_slab(x, y, h), {"print": (-h.max(), h.max())})


def make_carton(rng: np.random.Generator) -> trimesh.Trimesh:
    """A long, slim carton (pasta, cereal, toothpaste or tea box), 16-30 cm long."""
    return make_box(rng, length=(0.16, 0.30), width=(0.2, 0.45), depth=(0.08, 0.25))


def make_tall_bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    """A wine, water or oil bottle, 22-32 cm tall."""
    return make_bottle(rng, radius=(0.03, 0.042), height=(0.22, 0.32))


def make_canister(rng: np.random.Generator) -> trimesh.Trimesh:
    """A chips or snack canister: a tall can, 18-26 cm."""
    return make_can(rng, radius=(0.035, 0.042), height=(0.18, 0.26))


def make_slim_box(rng: np.random.Generator) -> trimesh.Trimesh:
    """A slender box (cling-film, foil or spaghetti box), 20-33 cm long, 12-22 % as wide and 14-22 % as deep."""
    return make_box(rng, length=(0.20, 0.33), width=(0.12, 0.22), depth=(0.14, 0.22))


# Appended families keep the earlier ones' seeds (FAMILIES.index is part of each model's seed).
GENERATORS = {"can": make_can, "bottle": make_bottle, "box": make_box, "jar": make_jar,
              "mug": make_mug, "cup": make_cup, "tube": make_tube, "pouch": make_pouch,
              "carton": make_carton, "tall_bottle": make_tall_bottle, "canister": make_canister,
              "slim_box": make_slim_box}
assert tuple(GENERATORS) == FAMILIES

# Families that carry a printed label, and the mesh region it wraps (None: the whole surface).
PRINTED_FAMILIES = {"can": "label", "bottle": "label", "box": None, "jar": "label", "tube": "body",
                    "pouch": None, "carton": None, "tall_bottle": "label", "canister": "label",
                    "slim_box": None}
# Families whose top (a lid or cap, facing +z) may carry a printed disc, and the region it is on.
PRINTED_TOPS = {"can": "lid", "canister": "lid", "jar": "lid", "bottle": "cap", "tall_bottle": "cap"}
TOP_DEPTH_M = 0.006  # the top print covers the upward faces within this depth of the top
_BOX_LIKE = frozenset({"box", "carton", "slim_box"})
_SURFACES: dict = {}  # (family, print_seed) -> PrintSurface: the conformal maps take a moment


def top_disc(asset: Asset) -> tuple[float, float] | None:
    """(radius, lowest z) of the disc a top print covers on ``asset``'s lid or cap, object
    coordinates, metres: the widest point within ``TOP_DEPTH_M`` of the top; or None."""
    if asset.print_seed is None or asset.family not in PRINTED_TOPS:
        return None
    v = np.asarray(asset.mesh.vertices)
    z0 = float(v[:, 2].max()) - TOP_DEPTH_M * asset.scale
    top = v[v[:, 2] >= z0]
    return float(np.hypot(top[:, 0], top[:, 1]).max()), z0


def print_surface(asset: Asset) -> PrintSurface | None:
    """Where ``asset``'s print goes and its per-corner UVs (:mod:`.unwrap`), or None.

    Computed on first use and kept per model. ``size_m`` and the panels are the model's at
    scale 1 (rounded to 10 um), also for a scaled variant, so its label is its model's.
    """
    if asset.print_seed is None or asset.family not in PRINTED_FAMILIES:
        return None
    key = (asset.family, asset.print_seed, asset.scale)
    if key not in _SURFACES:
        if len(_SURFACES) > 512:
            _SURFACES.clear()
        mesh, region = asset.mesh, PRINTED_FAMILIES[asset.family]
        if asset.family in _BOX_LIKE:
            surface = box_surface(mesh)
        elif asset.family == "pouch":
            surface = pouch_surface(mesh)
        elif asset.family == "tube":
            surface = tube_surface(mesh, mesh.metadata["regions"][region])
        else:
            surface = wrap_surface(mesh, mesh.metadata["regions"][region])
        k = 1.0 / asset.scale
        panels = tuple(dataclasses.replace(p, x=round(p.x * k, 5), y=round(p.y * k, 5), w=round(p.w * k, 5),
                                           h=round(p.h * k, 5)) for p in surface.panels)
        _SURFACES[key] = dataclasses.replace(surface, size_m=tuple(round(x * k, 5) for x in surface.size_m),
                                             panels=panels)
    return _SURFACES[key]


def is_concave(mesh: trimesh.Trimesh) -> bool:
    """True when a watertight mesh fills less than ``CONCAVE_FILL_RATIO`` of its convex hull."""
    if not mesh.is_watertight or mesh.volume <= 0:
        return False
    return bool(mesh.volume < CONCAVE_FILL_RATIO * hull_volume(mesh.vertices))


def _user_name(rel: str, stems: dict) -> str:
    stem, ext = os.path.splitext(rel)
    name = stem if stems[stem] == 1 else f"{stem}_{ext.lstrip('.').lower()}"
    return "user_" + re.sub(r"[^A-Za-z0-9_-]", "_", name)


def _user_folder(rel: str, mesh_dir: str) -> str:
    """A user mesh's sub-folder of ``mesh_dir`` (``a/b`` for ``a/b/x.obj``), or the folder's own name."""
    parent = os.path.dirname(rel)
    return parent if parent else os.path.basename(os.path.normpath(mesh_dir))


def _procedural_category(cfg: ObjectsConfig, family: str, name: str) -> str:
    return {"object": "object", "family": family, "folder": family, "model": name}[cfg.categories]


def _load_user(cfg: ObjectsConfig, seed: int) -> list:
    return load_user_meshes(cfg.mesh_dir, cfg.mesh_units, cfg.mesh_size_m, seed, cfg.max_faces,
                            looks=cfg.looks != "random")


def _user_entries(cfg: ObjectsConfig, loaded: list) -> list:
    """[(UserMesh, asset name, category)] for every loaded user mesh."""
    stems = {}
    for item in loaded:
        stem = os.path.splitext(item.rel)[0]
        stems[stem] = stems.get(stem, 0) + 1
    out = []
    for item in loaded:
        name = _user_name(item.rel, stems)
        category = {"object": "object", "family": "user", "folder": _user_folder(item.rel, cfg.mesh_dir),
                    "model": name}[cfg.categories]
        out.append((item, name, category))
    return out


def category_names(cfg: ObjectsConfig, seed: int) -> list[str]:
    """Every category name either split can use, sorted; ``category_id`` is the index + 1."""
    names = set()
    for family in cfg.families:
        for split in SPLITS:
            for i in range(cfg.models_per_family):
                names.add(_procedural_category(cfg, family, f"{family}_{split}_{i:02d}"))
    if cfg.mesh_dir:
        names |= {c for _, _, c in _user_entries(cfg, _load_user(cfg, seed))}
    return ["object"] if cfg.categories == "object" else sorted(names)


def build_library(cfg: ObjectsConfig, seed: int, split: str) -> list[Asset]:
    """All models of one split, deterministic for ``(cfg, seed, split)``.

    Procedural model ``i`` of family ``f`` is made from
    ``default_rng(SeedSequence([seed, FAMILIES.index(f), SPLITS.index(split), i]))``, so
    train and val never share a seed and dropping a family from the preset leaves the
    others unchanged. User meshes from ``cfg.mesh_dir`` are split by ``split_user_meshes``
    (by geometry: one shape is never in both splits, whatever its file names).

    Returns:
        Procedural assets in ``cfg.families`` order and model index, then user meshes by path.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    split_index = SPLITS.index(split)
    ids = {c: i + 1 for i, c in enumerate(category_names(cfg, seed))}
    assets = []
    for family in cfg.families:
        fi = FAMILIES.index(family)
        for i in range(cfg.models_per_family):
            rng = np.random.default_rng(np.random.SeedSequence([seed, fi, split_index, i]))
            name = f"{family}_{split}_{i:02d}"
            mesh = GENERATORS[family](rng)
            category = _procedural_category(cfg, family, name)
            # The label's own stream: a longer entropy list than any model's, so no two
            # models (and no train and val model) share a design.
            print_seed = (int(np.random.SeedSequence([seed, fi, split_index, i, 1]).generate_state(1, np.uint64)[0]
                              >> np.uint64(1)) if family in PRINTED_FAMILIES else None)
            assets.append(Asset(name=name, family=family, split=split, mesh=mesh,
                                concave=family in CONCAVE_FAMILIES, volume_m3=float(abs(mesh.volume)),
                                category=category, category_id=ids[category], print_seed=print_seed))
    if cfg.mesh_dir:
        entries = _user_entries(cfg, _load_user(cfg, seed))
        by_path = {item.path: (name, category) for item, name, category in entries}
        for item in split_user_meshes([e[0] for e in entries], cfg.val_fraction, seed)[split]:
            name, category = by_path[item.path]
            assets.append(Asset(name=name, family="user", split=split, mesh=item.mesh, concave=item.concave,
                                source=item.path, look=item.look, volume_m3=item.volume_m3,
                                category=category, category_id=ids[category], bop_obj_id=item.bop_obj_id,
                                signature=item.signature, normals=item.normals))
    return assets


def scaled_variant(asset: Asset, scale: float) -> Asset:
    """The asset scaled about its centre of mass, as its own model (own name, own mesh file).

    ``scale`` is rounded to 1/1000 so instances share variants; the exported mesh of a
    variant is exactly what was rendered, so poses stay exact. It keeps its model's print.
    """
    q = int(round(scale * 1000))
    if q == 1000:
        return asset
    mesh = trimesh.Trimesh(np.asarray(asset.mesh.vertices) * (q / 1000.0), np.asarray(asset.mesh.faces),
                           process=False)
    mesh.metadata["regions"] = {k: (lo * q / 1000.0, hi * q / 1000.0)
                                for k, (lo, hi) in asset.mesh.metadata.get("regions", {}).items()}
    return dataclasses.replace(asset, name=f"{asset.name}_s{q:04d}", mesh=mesh,
                               volume_m3=asset.volume_m3 * (q / 1000.0) ** 3, scale=q / 1000.0)
