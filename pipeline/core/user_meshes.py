"""User meshes: a folder of OBJ/STL/PLY/GLB/GLTF/OFF files read with trimesh.

Each file is scaled so its longest side is drawn from a size range and centred at its
centre of mass. The draw comes from a seed derived from the file name, so a file gets
the same size in every process and whatever else is in the folder. Broken files are
skipped with a :class:`MeshSkippedWarning` naming the file; a folder with nothing usable
is a :class:`ConfigError` naming the folder.
"""

from __future__ import annotations

import os
import warnings
import zlib

import numpy as np
import trimesh

from .config import ConfigError, Range

__all__ = ["MESH_EXTENSIONS", "MeshSkippedWarning", "load_user_meshes", "split_user_meshes",
           "prepare_mesh"]

MESH_EXTENSIONS = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
# glTF is +y up by specification; rotate it to our +z up, as Blender's importer does.
_GLTF_TO_Z_UP = trimesh.transformations.rotation_matrix(np.pi / 2, [1.0, 0.0, 0.0])
# Thinner than this fraction of the longest side is a flat sheet: no volume, no collision hull.
_MIN_THICKNESS = 1e-3
# Stream tags so a file's size draw and its split draw are independent.
_SIZE_STREAM, _SPLIT_STREAM = 1, 2


class MeshSkippedWarning(UserWarning):
    """A user mesh file was left out; the message names the file and the reason."""


def _file_key(path: str) -> int:
    return zlib.crc32(os.path.basename(path).encode("utf-8"))


def _base_seed(rng_or_seed) -> int:
    if isinstance(rng_or_seed, np.random.Generator):
        return int(rng_or_seed.integers(2**63))
    return int(rng_or_seed)


def _read(path: str) -> trimesh.Trimesh:
    """One triangle mesh from a file, scenes flattened with their node transforms."""
    loaded = trimesh.load(path)
    if isinstance(loaded, trimesh.Scene):
        if not loaded.geometry:
            raise ValueError("the file holds no geometry")
        loaded = loaded.to_mesh()
    if not isinstance(loaded, trimesh.Trimesh):
        raise ValueError(f"not a triangle mesh ({type(loaded).__name__})")
    if path.lower().endswith((".glb", ".gltf")):
        loaded.apply_transform(_GLTF_TO_Z_UP)
    return loaded


def prepare_mesh(mesh: trimesh.Trimesh, longest_side_m: float) -> trimesh.Trimesh:
    """Check, scale and centre one mesh; raises ValueError saying why it is unusable.

    Returns:
        A new mesh whose longest bounding-box side is ``longest_side_m`` metres, origin at
        the centre of mass (the area centroid when the mesh is not watertight).
    """
    if len(mesh.faces) == 0:
        raise ValueError("no faces")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.all(np.isfinite(verts)):
        raise ValueError("non-finite (NaN or infinite) vertex coordinates")
    mesh = trimesh.Trimesh(verts, np.asarray(mesh.faces), process=True)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise ValueError("all faces are degenerate (zero area)")
    extents = mesh.extents
    if extents.max() <= 0:
        raise ValueError("zero extent")
    if extents.min() < _MIN_THICKNESS * extents.max():
        raise ValueError(f"flat: extents {np.round(extents, 6).tolist()} have no thickness")
    if mesh.is_watertight:
        if mesh.volume < 0:
            mesh.invert()
        if mesh.volume <= (_MIN_THICKNESS * extents.max()) ** 3:
            raise ValueError("zero volume")
    mesh.apply_scale(longest_side_m / extents.max())
    centre = mesh.center_mass if mesh.is_watertight else mesh.centroid
    mesh.apply_translation(-np.asarray(centre))
    return mesh


def load_user_meshes(folder: str, size_range: Range, rng_or_seed) -> list[tuple[str, trimesh.Trimesh]]:
    """Every usable mesh in ``folder`` (not recursive), sorted by file name.

    Args:
        folder: a folder of mesh files; other files (``.mtl``, textures) are ignored.
        size_range: the longest side of each mesh is drawn from this range, metres.
        rng_or_seed: an int seed, or a Generator from which one seed is drawn; each file's
            size comes from ``SeedSequence([seed, crc32(file name), 1])``.

    Returns:
        ``[(path, mesh)]`` with ``path`` absolute.

    Raises:
        ConfigError: the folder is missing or holds no usable mesh.
    """
    folder = os.path.abspath(folder)
    if not os.path.isdir(folder):
        raise ConfigError(f"{folder}: mesh folder does not exist")
    seed = _base_seed(rng_or_seed)
    names = sorted(n for n in os.listdir(folder)
                   if n.lower().endswith(MESH_EXTENSIONS) and not n.startswith("."))
    out = []
    for name in names:
        path = os.path.join(folder, name)
        rng = np.random.default_rng(np.random.SeedSequence([seed, _file_key(path), _SIZE_STREAM]))
        size = size_range.sample(rng)
        try:
            if os.path.getsize(path) == 0:
                raise ValueError("empty file")
            mesh = prepare_mesh(_read(path), size)
        except Exception as exc:  # trimesh raises many types for malformed files
            warnings.warn(f"{path}: skipped: {exc}", MeshSkippedWarning, stacklevel=2)
            continue
        out.append((path, mesh))
    if not out:
        why = "no mesh files" if not names else f"none of its {len(names)} mesh files is usable"
        raise ConfigError(f"{folder}: {why} ({', '.join(e.lstrip('.') for e in MESH_EXTENSIONS)})")
    return out


def split_user_meshes(loaded: list, val_fraction: float, seed: int) -> dict:
    """Assign loaded meshes to ``{"train": [...], "val": [...]}``, each sorted by file name.

    Each file gets a score from its name and ``seed``; the ``round(val_fraction * n)``
    lowest go to val. With two or more files and ``val_fraction > 0`` each split gets
    at least one; ``val_fraction == 0`` keeps every file in train. A single file is train.
    """
    n = len(loaded)
    n_val = int(round(val_fraction * n))
    if n >= 2 and val_fraction > 0:
        n_val = min(max(n_val, 1), n - 1)
    elif n < 2:
        n_val = 0
    score = [np.random.default_rng(np.random.SeedSequence([int(seed), _file_key(p), _SPLIT_STREAM])).random()
             for p, _ in loaded]
    val = set(np.argsort(score, kind="stable")[:n_val].tolist())
    return {"train": [item for i, item in enumerate(loaded) if i not in val],
            "val": [item for i, item in enumerate(loaded) if i in val]}
