"""User meshes: a folder of OBJ/STL/PLY/GLB/GLTF/OFF files and BOP model folders.

Each file keeps its own size in the stated unit (``mesh_units`` m / cm / mm; a BOP model
folder, one holding ``models_info.json``, is always mm) or, with ``mesh_units = "fit"``, is
scaled so its longest side is drawn from a size range (a seed derived from the file's
path, so a file gets the same size in every process). Every mesh is centred at its centre
of mass and keeps its vertex order, so its own look (texture coordinates, vertex colours,
see :mod:`.looks`) stays aligned with it.

Files are read raw (``process=False``) and validated before anything repairs them: a NaN
or infinite coordinate, a face index out of range or a mesh without volume is named as
such. A mesh over the face budget is decimated (vertex clustering) with a warning. Broken
files are skipped with a :class:`MeshSkippedWarning` naming the file; a folder with
nothing usable is a :class:`ConfigError` naming the folder. Sub-folders are read too.
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zlib
from dataclasses import dataclass

import numpy as np
import trimesh

from ..config.config import ConfigError, Range
from .looks import SurfaceLook, extract_look, missing_material_files, undecodable_gltf_texture

__all__ = ["MESH_EXTENSIONS", "UNITS_M", "MeshWarning", "MeshSkippedWarning", "MeshLookWarning", "UserMesh",
           "load_user_meshes", "split_user_meshes", "prepare_mesh", "geometry_signature", "same_geometry",
           "decimate", "BOP_INFO", "show_mesh_warnings_plainly"]

MESH_EXTENSIONS = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
BOP_INFO = "models_info.json"
_BOP_NAME = re.compile(r"^obj_(\d+)\.ply$", re.I)
# glTF is +y up by specification; rotate it to our +z up, as Blender's importer does.
_GLTF_TO_Z_UP = trimesh.transformations.rotation_matrix(np.pi / 2, [1.0, 0.0, 0.0])
# Thinner than this fraction of the longest side is a flat sheet: no volume, no collision hull.
_MIN_THICKNESS = 1e-3
# A kept-size mesh outside these longest sides is almost surely in another unit.
_PLAUSIBLE_M = (0.003, 2.0)
# Stream tags so a file's size draw and its split draw are independent.
_SIZE_STREAM, _SPLIT_STREAM = 1, 2
# Relative tolerance of two geometry signatures that count as the same shape (float32
# files, reordered vertices and duplicated seams move the features by ~1e-6).
_SIGNATURE_RTOL = 1e-4


class MeshWarning(UserWarning):
    """Something about a user mesh file the user should know; the message names the file."""


class MeshSkippedWarning(MeshWarning):
    """A user mesh file was left out; the message names the file and the reason."""


class MeshLookWarning(MeshWarning):
    """A user mesh's own look is incomplete (missing .mtl or texture); it gets a random look."""


@dataclass(frozen=True, eq=False)
class UserMesh:
    """One usable mesh file.

    Attributes:
        path: absolute file path.
        rel: path relative to the mesh folder, ``/``-separated.
        mesh: metres, origin at the centre of mass, the file's vertex order (process=False).
        look: the file's own appearance, aligned with ``mesh.vertices``, or None.
        volume_m3: enclosed volume (the convex hull's where the surface is open).
        concave: fills less than ``assets.CONCAVE_FILL_RATIO`` of its convex hull.
        signature: :func:`geometry_signature` of the mesh.
        bop_obj_id: the BOP object id (``obj_000007.ply`` -> 7) in a BOP folder, else None.
        normals: (V, 3) unit vertex normals the file carries, aligned with ``mesh.vertices``,
            or None (the renderer shades it by ``render.sharp_edge_deg``).
    """

    path: str
    rel: str
    mesh: trimesh.Trimesh
    look: SurfaceLook | None
    volume_m3: float
    concave: bool
    signature: np.ndarray
    bop_obj_id: int | None = None
    normals: np.ndarray | None = None


def show_mesh_warnings_plainly(stream=None) -> None:
    """Print every :class:`MeshWarning` as one ``warning: <message>`` line, without Python's
    source line (the command line installs this; other warnings print as before)."""
    import sys

    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, MeshWarning):
            print(f"warning: {message}", file=stream or sys.stderr, flush=True)
        else:
            previous(message, category, filename, lineno, file, line)

    if getattr(previous, "_amodal_plain", False):
        return
    show._amodal_plain = True
    warnings.showwarning = show


def _file_key(rel: str) -> int:
    return zlib.crc32(rel.encode("utf-8"))


def _base_seed(rng_or_seed) -> int:
    if isinstance(rng_or_seed, np.random.Generator):
        return int(rng_or_seed.integers(2**63))
    return int(rng_or_seed)


def _warn(message: str, category=MeshWarning) -> None:
    warnings.warn(message, category, stacklevel=3)


def _file_normals(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """The (V, 3) vertex normals the file itself carried, or None (trimesh would make them up)."""
    return np.asarray(mesh.vertex_normals, np.float64) if "vertex_normals" in mesh._cache else None


def _moved_normals(normals: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Normals of a mesh moved by 4x4 ``transform`` (its linear part's inverse transpose)."""
    out = normals @ np.linalg.inv(np.asarray(transform, np.float64)[:3, :3])
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(length > 0, length, 1.0)


def _read(path: str) -> tuple[trimesh.Trimesh, np.ndarray | None]:
    """One triangle mesh from a file as stored (no merging or repair), scenes flattened, and
    the (V, 3) vertex normals the file carries (OBJ ``vn``, PLY ``nx ny nz``, glTF ``NORMAL``;
    None where it carries none)."""
    loaded = trimesh.load(path, process=False)
    normals = None
    if isinstance(loaded, trimesh.Scene):
        if not loaded.geometry:
            raise ValueError("the file holds no geometry")
        # Scene.to_mesh bakes each instance's transform but drops the normals: move them alike.
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name]
            if isinstance(geometry, trimesh.Trimesh):
                own = _file_normals(geometry)
                parts.append(None if own is None else _moved_normals(own, transform))
        loaded = loaded.to_mesh()
        if parts and all(p is not None for p in parts):
            normals = np.concatenate(parts)
    elif isinstance(loaded, trimesh.Trimesh):
        normals = _file_normals(loaded)
    if not isinstance(loaded, trimesh.Trimesh):
        raise ValueError(f"not a triangle mesh ({type(loaded).__name__})")
    if normals is not None and normals.shape != loaded.vertices.shape:
        normals = None
    if path.lower().endswith((".glb", ".gltf")):
        loaded.apply_transform(_GLTF_TO_Z_UP)
        normals = None if normals is None else _moved_normals(normals, _GLTF_TO_Z_UP)
    return loaded, normals


def _validate_raw(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Refuse what trimesh would otherwise silently drop or repair."""
    if len(faces) == 0:
        raise ValueError("no faces")
    bad = ~np.isfinite(vertices)
    if bad.any():
        n_nan, n_inf = int(np.isnan(vertices).any(1).sum()), int(np.isinf(vertices).any(1).sum())
        what = " and ".join(s for s in (f"{n_nan} NaN" if n_nan else "", f"{n_inf} infinite" if n_inf else "") if s)
        raise ValueError(f"non-finite vertex coordinates ({what} of {len(vertices)} vertices)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"face indices outside 0..{len(vertices) - 1}")


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int):
    """Vertex clustering down to at most ``max_faces`` faces.

    Vertices snap to a grid whose cell grows until few enough faces survive; each cell keeps
    its first vertex (so per-vertex looks can follow via the returned index).

    Returns:
        (vertices, faces, keep): ``keep[i]`` is the input vertex that output vertex i is.
    """
    lo = vertices.min(0)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    # A surface of area A on a grid of cell c occupies about A / c^2 cells, each a vertex with
    # about two faces: start there and grow the cell until few enough faces survive.
    cell = max(float(np.sqrt(2.0 * area / max_faces)), 1e-12)
    while True:
        key = np.floor((vertices - lo) / cell).astype(np.int64)
        span = key.max(0) + 1
        flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
        _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        f = inverse[faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        ordered = np.sort(f, axis=1)
        if len(first) < 2_000_000:  # n^3 still fits in int64
            flat_f = (ordered[:, 0] * len(first) + ordered[:, 1]) * len(first) + ordered[:, 2]
            f = f[np.sort(np.unique(flat_f, return_index=True)[1])]
        else:
            f = f[np.sort(np.unique(ordered, axis=0, return_index=True)[1])]
        if len(f) <= max_faces:
            break
        cell *= 1.15
    used = np.unique(f)
    remap = np.full(len(first), -1, np.int64)
    remap[used] = np.arange(len(used))
    keep = first[used]
    return vertices[keep], remap[f], keep


def geometry_signature(vertices, faces) -> np.ndarray:
    """Features of a surface that survive moving, rotating, scaling and re-saving it.

    Exact surface moments over the triangles (not sampling), normalised by the surface's
    own spread: sorted principal second moments, the area, radial moments and the enclosed
    volume. Vertex order, duplicated seam vertices, file format and unit do not change them;
    another shape does. Compare two with :func:`same_geometry`.

    Returns:
        (8,) float64.
    """
    tri = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if total <= 0:
        return np.zeros(8)
    centre = (area[:, None] * tri.mean(1)).sum(0) / total
    t = tri - centre
    s = t.sum(1)
    second = (np.einsum("f,fvi,fvj->ij", area, t, t) + np.einsum("f,fi,fj->ij", area, s, s)) / (12.0 * total)
    eig = np.sort(np.linalg.eigvalsh(second))[::-1]
    spread = eig.sum()
    unit = np.sqrt(spread)
    r = np.linalg.norm(t.mean(1), axis=1) / unit
    volume = abs(np.einsum("fi,fi->f", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()) / 6.0
    return np.array([eig[0] / spread, eig[1] / spread, eig[2] / spread, total / spread,
                     (area * r).sum() / total, (area * r ** 3).sum() / total,
                     (area * r ** 4).sum() / total, volume / unit ** 3])


def same_geometry(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two :func:`geometry_signature` vectors describe the same shape."""
    return bool(np.allclose(a, b, rtol=_SIGNATURE_RTOL, atol=_SIGNATURE_RTOL * 1e-2))


def prepare_mesh(mesh: trimesh.Trimesh, scale: float | None = None, longest_side_m: float | None = None):
    """Check, scale and centre one mesh as stored; raises ValueError saying why it is unusable.

    Args:
        mesh: as read (``process=False``); its vertex order is kept.
        scale: metres per file unit; or
        longest_side_m: scale so the longest bounding-box side is this long (``fit``).

    Returns:
        (mesh, volume_m3, watertight, kept): a new mesh in metres with its origin at the
        centre of mass (the area centroid when the surface is open), vertices in the input
        order less unused ones; ``kept`` indexes the input vertices that remain.
    """
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    _validate_raw(verts, faces)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    # The same surface with coincident vertices merged: the one to judge closed-ness and volume by.
    solid = trimesh.Trimesh(verts, faces, process=True)
    if len(solid.faces) == 0 or solid.area <= 0:
        raise ValueError("all faces are degenerate (zero area)")
    extents = solid.extents
    if extents.max() <= 0:
        raise ValueError("zero extent")
    if extents.min() < _MIN_THICKNESS * extents.max():
        raise ValueError(f"flat: extents {np.round(extents, 6).tolist()} have no thickness")
    watertight = bool(solid.is_watertight)
    if watertight:
        if solid.volume < 0:
            solid.invert()
            faces = faces[:, ::-1]
        if solid.volume <= (_MIN_THICKNESS * extents.max()) ** 3:
            raise ValueError("zero volume")
    factor = float(longest_side_m / extents.max()) if longest_side_m is not None else float(scale)
    centre = np.asarray(solid.center_mass if watertight else solid.centroid, dtype=np.float64)
    kept = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[kept] = np.arange(len(kept))
    out = trimesh.Trimesh((verts[kept] - centre) * factor, remap[faces], process=False)
    volume = (abs(solid.volume) if watertight else solid.convex_hull.volume) * factor ** 3
    return out, float(volume), watertight, kept


def _mesh_files(folder: str) -> list[tuple[str, str, int | None]]:
    """(absolute path, relative path, BOP id or None) of every mesh file, sorted, recursively.

    A folder holding ``models_info.json`` is a BOP model folder: only its ``obj_NNNNNN.ply``
    are read, and its sub-folders are not.
    """
    out = []
    for dirpath, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if BOP_INFO in files:
            dirs[:] = []
            info = _bop_ids(os.path.join(dirpath, BOP_INFO))
            for name in sorted(files):
                m = _BOP_NAME.match(name)
                if m:
                    obj_id = int(m.group(1))
                    if info is not None and str(obj_id) not in info:
                        _warn(f"{os.path.join(dirpath, name)}: object id {obj_id} is not listed in "
                              f"{os.path.join(dirpath, BOP_INFO)}; loaded anyway")
                    out.append((dirpath, name, obj_id))
            continue
        for name in sorted(files):
            if name.lower().endswith(MESH_EXTENSIONS) and not name.startswith("."):
                out.append((dirpath, name, None))
    result = []
    for dirpath, name, obj_id in out:
        path = os.path.join(dirpath, name)
        result.append((path, os.path.relpath(path, folder).replace(os.sep, "/"), obj_id))
    return sorted(result, key=lambda x: x[1])


def _bop_ids(path: str):
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
        return data if isinstance(data, dict) else None
    except (OSError, ValueError) as exc:
        _warn(f"{path}: cannot be read ({exc}); the BOP models beside it load without it")
        return None


_CACHE: dict = {}


def _stamp(path: str):
    st = os.stat(path)
    return (path, st.st_size, st.st_mtime_ns)


def load_user_meshes(folder: str, units: str = "m", size_range: Range | None = None, rng_or_seed=0,
                     max_faces: int = 200_000, looks: bool = True) -> list[UserMesh]:
    """Every usable mesh under ``folder``, sorted by relative path.

    Args:
        folder: a folder of mesh files; other files (``.mtl``, textures) are read by them.
        units: ``m``, ``cm`` or ``mm`` to keep each file's own size in that unit, or ``fit``
            to scale each into ``size_range``. BOP model folders are mm unless ``fit``.
        size_range: longest-side range for ``fit``, metres.
        rng_or_seed: an int seed, or a Generator from which one seed is drawn; with ``fit``
            each file's size comes from ``SeedSequence([seed, crc32(relative path), 1])``.
        max_faces: meshes with more faces are decimated to this many, with a warning.
        looks: read and check the files' own looks (False: geometry only, no look warnings).

    Raises:
        ConfigError: the folder is missing or holds no usable mesh.

    Each warning is given once per process for the same file contents and arguments (both
    splits' libraries load the same folder).
    """
    folder = os.path.abspath(folder)
    if not os.path.isdir(folder):
        raise ConfigError(f"{folder}: mesh folder does not exist")
    if units not in (*UNITS_M, "fit"):
        raise ValueError(f"units must be one of m, cm, mm, fit; got {units!r}")
    if units == "fit" and size_range is None:
        raise ValueError("units 'fit' needs a size_range")
    seed = _base_seed(rng_or_seed)
    files = _mesh_files(folder)
    key = (folder, units, size_range, seed if units == "fit" else None, max_faces, looks,
           tuple(_stamp(p) for p, _, _ in files))
    if key in _CACHE:
        return list(_CACHE[key])
    out = []
    for path, rel, bop_id in files:
        try:
            item = _load_one(path, rel, bop_id, units, size_range, seed, max_faces, looks)
        except Exception as exc:  # trimesh raises many types for malformed files
            _warn(f"{path}: skipped: {exc}", MeshSkippedWarning)
            continue
        out.append(item)
    if not out:
        why = "no mesh files" if not files else f"none of its {len(files)} mesh files is usable"
        raise ConfigError(f"{folder}: {why} ({', '.join(e.lstrip('.') for e in MESH_EXTENSIONS)})")
    _CACHE.clear()  # one folder at a time is enough, and keeps memory bounded
    _CACHE[key] = tuple(out)
    return out


# What trimesh drops without a word, checked in the file itself: an OBJ's .mtl and maps, a
# glTF's texture images.
_LOOK_FILE_CHECKS = {".obj": missing_material_files, ".glb": undecodable_gltf_texture,
                     ".gltf": undecodable_gltf_texture}


def _load_one(path, rel, bop_id, units, size_range, seed, max_faces, looks) -> UserMesh:
    if os.path.getsize(path) == 0:
        raise ValueError("empty file")
    raw, normals = _read(path)
    look, note = extract_look(raw, path) if looks else (None, "")
    check = _LOOK_FILE_CHECKS.get(os.path.splitext(path)[1].lower()) if looks else None
    missing = check(path) if check else ""
    if missing:
        _warn(f"{path}: {missing}; it gets a random look", MeshLookWarning)
        look = None if look is None or look.vertex_colors is None else look
    if note and not missing:  # one warning per file: the .mtl's own account names the texture
        _warn(f"{path}: {note}", MeshLookWarning)
    verts = np.asarray(raw.vertices, np.float64)
    faces = np.asarray(raw.faces, np.int64)
    _validate_raw(verts, faces)
    if len(faces) > max_faces:
        n = len(faces)
        verts, faces, keep = decimate(verts, faces, max_faces)
        look = look.subset(keep) if look is not None else None
        normals = None if normals is None else normals[keep]
        _warn(f"{path}: {n} faces is over the budget of {max_faces} (objects.max_faces); "
              f"decimated to {len(faces)} faces")
    raw = trimesh.Trimesh(verts, faces, process=False)
    unit = "mm" if bop_id is not None and units != "fit" else units
    if unit == "fit":
        rng = np.random.default_rng(np.random.SeedSequence([seed, _file_key(rel), _SIZE_STREAM]))
        mesh, volume, watertight, kept = prepare_mesh(raw, longest_side_m=size_range.sample(rng))
    else:
        mesh, volume, watertight, kept = prepare_mesh(raw, scale=UNITS_M[unit])
        longest = float(mesh.extents.max())
        if not _PLAUSIBLE_M[0] <= longest <= _PLAUSIBLE_M[1]:
            _warn(f"{path}: {longest:.4g} m long read in {unit}; if the file is in another unit set "
                  f"objects.mesh_units (m, cm, mm, or fit to scale it into objects.mesh_size_m)")
    if look is not None:
        look = look.subset(kept)
    if normals is not None:
        normals = normals[kept]
        # Normals that face into the surface prepare_mesh turned outwards face out with it.
        if np.einsum("ij,ij->", normals[mesh.faces].mean(axis=1), mesh.face_normals * mesh.area_faces[:, None]) < 0:
            normals = -normals
    hull = mesh.convex_hull.volume if watertight else 0.0
    concave = bool(watertight and volume < 0.7 * hull)
    return UserMesh(path=path, rel=rel, mesh=mesh, look=look, volume_m3=volume, concave=concave,
                    signature=geometry_signature(mesh.vertices, mesh.faces), bop_obj_id=bop_id, normals=normals)


def split_user_meshes(loaded: list, val_fraction: float, seed: int) -> dict:
    """Assign loaded meshes to ``{"train": [...], "val": [...]}``, each sorted by path.

    Files with the same geometry (:func:`same_geometry`: the same shape re-saved under
    another name, format or unit) form one group, and a group goes to one split whole.
    Each group gets a score from its first file's relative path and ``seed``; the lowest go
    to val until ``round(val_fraction * n)`` files are there. With two or more groups and
    ``val_fraction > 0`` each split gets at least one; ``val_fraction == 0`` keeps every file
    in train.
    """
    n = len(loaded)
    group = list(range(n))
    for i in range(n):
        for j in range(i):
            if group[j] == j and same_geometry(loaded[i].signature, loaded[j].signature):
                group[i] = j
                break
    heads = sorted(set(group))
    members = {h: [i for i in range(n) if group[i] == h] for h in heads}
    n_val = int(round(val_fraction * n))
    if len(heads) >= 2 and val_fraction > 0:
        n_val = max(n_val, 1)
    else:
        n_val = 0
    score = {h: np.random.default_rng(np.random.SeedSequence([int(seed), _file_key(loaded[h].rel),
                                                              _SPLIT_STREAM])).random() for h in heads}
    val = set()
    order = sorted(heads, key=lambda h: (score[h], h))
    for h in order[:-1]:  # the last group always stays in train
        if len(val) >= n_val:
            break
        val |= set(members[h])
    return {"train": [m for i, m in enumerate(loaded) if i not in val],
            "val": [m for i, m in enumerate(loaded) if i in val]}
