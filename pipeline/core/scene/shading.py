"""Which way each corner of a mesh faces when it is shaded: smooth, flat or sharp-edged.

A triangle mesh only approximates a curved surface, so a renderer shades it with one normal
per face corner. Blender (4.1 on) creates every face smooth, which rounds a box's flat sides
and a bin's walls (a vertical wall's normal pass came out with z 0.46 where it is 0); flat
shading would facet a can. So the pipeline decides the normals here, the same in every
Blender version, and the Blender layer only writes them (``pipeline/blender/scene.py``):

- Faces meeting at an angle above ``sharp_angle_deg`` keep a crease between them; across a
  smaller angle the surface is smooth: each corner's normal is the mean of the normals of
  the faces around its vertex that lie within that angle of its own face, weighted by their
  corner angles (as Blender weights them). Vertices at the same position count as one, so a
  file that splits its vertices along texture seams still shades smooth across them.
- A mesh file's own vertex normals (OBJ ``vn``, PLY ``nx ny nz``, glTF ``NORMAL``) win
  wherever they are usable.
- A face whose three corner normals are its own normal is flat (Blender's ``sharp_face``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Shading", "shade_mesh", "face_normals", "corner_normals"]

# A corner normal this close to its face's normal (about 0.01 degrees) is the face's: flat.
_FLAT_COS = 1.0 - 1e-8
# Vertices with more faces than this are paired in chunks (memory: chunk x valence).
_CHUNK = 256


@dataclass(frozen=True, eq=False)
class Shading:
    """A mesh's shading.

    Attributes:
        corner_normals: (F, 3, 3) float32 unit normal of each face's three corners, in the
            faces' vertex order (Blender's loop order for a triangle mesh).
        flat: (F,) bool, True where the face is shaded flat (its corners are its normal).
    """

    corner_normals: np.ndarray
    flat: np.ndarray

    @property
    def all_flat(self) -> bool:
        return bool(self.flat.all())


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals by the right-hand rule; zero for a face without area."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


def _corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angle of each triangle at each corner, radians (0 for a degenerate one)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    out = np.zeros(faces.shape)
    for k in range(3):
        a = tri[:, (k + 1) % 3] - tri[:, k]
        b = tri[:, (k + 2) % 3] - tri[:, k]
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        ok = (la > 0) & (lb > 0)
        cos = np.einsum("ij,ij->i", a, b) / np.where(ok, la * lb, 1.0)
        out[:, k] = np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return out


def corner_normals(vertices, faces, sharp_angle_deg: float) -> np.ndarray:
    """(F, 3, 3) float64 unit corner normals by the angle rule (see the module docstring)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = face_normals(v, f)
    if len(f) == 0:
        return np.zeros((0, 3, 3))
    _, welded = np.unique(v, axis=0, return_inverse=True)
    corner_vertex = welded.ravel()[f].ravel()
    corner_face = np.repeat(np.arange(len(f)), 3)
    normal = fn[corner_face]
    weighted = normal * _corner_angles(v, f).ravel()[:, None]
    cos_limit = np.cos(np.deg2rad(sharp_angle_deg)) - 1e-9  # a face is always within 0 degrees of itself

    order = np.argsort(corner_vertex, kind="stable")
    normal_s, weighted_s = normal[order], weighted[order]
    key = corner_vertex[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    sizes = np.diff(np.r_[starts, len(key)])
    total = np.zeros_like(normal_s)

    small = sizes <= _CHUNK
    s, st = sizes[small], starts[small]
    if len(s):
        # Every ordered pair of corners at one vertex: pair k of a group of size n is (k // n, k % n).
        count = s * s
        offset = np.repeat(np.cumsum(count) - count, count)
        local = np.arange(count.sum()) - offset
        n_rep, st_rep = np.repeat(s, count), np.repeat(st, count)
        rows, cols = st_rep + local // n_rep, st_rep + local % n_rep
        keep = np.einsum("ij,ij->i", normal_s[rows], normal_s[cols]) >= cos_limit
        rows, cols = rows[keep], cols[keep]
        for axis in range(3):
            total[:, axis] = np.bincount(rows, weights=weighted_s[cols, axis], minlength=len(key))
    for start, size in zip(starts[~small], sizes[~small]):
        group = slice(start, start + size)
        for lo in range(start, start + size, _CHUNK):
            hi = min(lo + _CHUNK, start + size)
            near = normal_s[lo:hi] @ normal_s[group].T >= cos_limit
            total[lo:hi] = near @ weighted_s[group]

    out = np.empty_like(total)
    out[order] = total
    length = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(length > 1e-12, out / np.where(length > 1e-12, length, 1.0), normal)
    return _unit_or_up(out).reshape(-1, 3, 3)


def _unit_or_up(n: np.ndarray) -> np.ndarray:
    """Rows of ``n`` with a zero or non-finite row replaced by +z (a face without area)."""
    bad = ~np.isfinite(n).all(axis=1) | (np.linalg.norm(np.nan_to_num(n), axis=1) < 1e-12)
    n = np.where(bad[:, None], 0.0, n)
    n[bad, 2] = 1.0
    return n


def shade_mesh(vertices, faces, sharp_angle_deg: float, vertex_normals=None) -> Shading:
    """The shading of a triangle mesh.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices.
        sharp_angle_deg: faces meeting at more than this angle keep a sharp edge between them.
        vertex_normals: (V, 3) normals the mesh file carries, or None. A zero, non-finite or
            missing row is filled by the angle rule.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    by_angle = corner_normals(v, f, sharp_angle_deg).reshape(-1, 3)
    if vertex_normals is not None:
        own = np.asarray(vertex_normals, np.float64)[f].reshape(-1, 3)
        length = np.linalg.norm(np.nan_to_num(own), axis=1)
        usable = np.isfinite(own).all(axis=1) & (length > 1e-12)
        own = np.where(usable[:, None], own / np.where(usable, length, 1.0)[:, None], by_angle)
        by_angle = own
    corners = by_angle.reshape(-1, 3, 3)
    fn = face_normals(v, f)
    flat = (np.einsum("fkj,fj->fk", corners, fn) >= _FLAT_COS).all(axis=1)
    return Shading(corner_normals=corners.astype(np.float32), flat=flat)
