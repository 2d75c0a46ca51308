"""3D convex hulls in plain numpy (incremental algorithm), so the pipeline does not need scipy.

trimesh computes hulls with scipy's Qhull, and scipy alone would make the Blender extension
70 MB per platform; the pipeline needs hulls only for bevelled boxes and for telling concave
user meshes apart, a few hundred to a few hundred thousand points.
"""

from __future__ import annotations

import numpy as np

__all__ = ["convex_hull", "hull_volume"]


def _initial_simplex(p: np.ndarray, eps: float) -> list:
    i0 = int(np.argmin(p[:, 0]))
    i1 = int(np.argmax(np.linalg.norm(p - p[i0], axis=1)))
    d = p[i1] - p[i0]
    if np.linalg.norm(d) <= eps:
        raise ValueError("convex hull: all points coincide")
    line = np.linalg.norm(np.cross(p - p[i0], d), axis=1) / np.linalg.norm(d)
    i2 = int(np.argmax(line))
    if line[i2] <= eps:
        raise ValueError("convex hull: the points are collinear")
    n = np.cross(p[i1] - p[i0], p[i2] - p[i0])
    n /= np.linalg.norm(n)
    plane = (p - p[i0]) @ n
    i3 = int(np.argmax(np.abs(plane)))
    if abs(plane[i3]) <= eps:
        raise ValueError("convex hull: the points are coplanar")
    return [i0, i1, i2, i3]


def _sphere(n: int) -> np.ndarray:
    """``n`` directions spread evenly over the unit sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = k * np.pi * (3 - np.sqrt(5))
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def convex_hull(points, eps: float | None = None, _prefilter: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of ``points`` ((N, 3)): (vertices (V, 3), faces (F, 3) int, wound outward).

    Points within ``eps`` (default 1e-10 of the extent) of the hull's surface count as inside;
    the hull's volume is exact whatever the triangulation of coplanar faces.

    Raises:
        ValueError: fewer than 4 points, or all of them on a plane.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) < 4:
        raise ValueError(f"convex hull: need at least 4 points, got {len(p)}")
    extent = float(np.ptp(p, axis=0).max())
    eps = 1e-10 * max(extent, 1e-300) if eps is None else eps
    if _prefilter and len(p) > 1000:
        # The hull of the extreme points in 512 directions; points inside it are no hull vertices.
        extreme = np.unique(np.argmax(p @ _sphere(512).T, axis=0))
        if len(extreme) >= 4:
            try:
                v, f = convex_hull(p[extreme], eps, False)
            except ValueError:
                v = None
            if v is not None:
                a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
                n = np.cross(b - a, c - a)
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
                off = np.einsum("ij,ij->i", n, a)
                outside = np.zeros(len(p), bool)
                for lo in range(0, len(p), 20000):
                    outside[lo:lo + 20000] = (p[lo:lo + 20000] @ n.T - off > eps).any(axis=1)
                return convex_hull(np.concatenate([v, p[outside]]), eps, False)
    simplex = _initial_simplex(p, eps)
    centre = p[simplex].mean(axis=0)

    faces: list = []
    normals: list = []
    offsets: list = []

    def add(a, b, c):
        n = np.cross(p[b] - p[a], p[c] - p[a])
        norm = np.linalg.norm(n)
        n = n / norm if norm > 0 else n
        if (centre - p[a]) @ n > 0:  # keep the inside behind every face
            b, c, n = c, b, -n
        faces.append((a, b, c))
        normals.append(n)
        offsets.append(float(n @ p[a]))

    a, b, c, d = simplex
    for tri in ((a, b, c), (a, b, d), (a, c, d), (b, c, d)):
        add(*tri)
    # Farthest points first: most of the others then fall inside early and are skipped.
    N, off = np.array(normals), np.array(offsets)
    dist = (p @ N.T - off).max(axis=1)
    order = [int(i) for i in np.argsort(-dist) if dist[i] > eps and i not in simplex]
    alive = [True] * len(faces)
    for i in order:
        N, off = np.array(normals), np.array(offsets)
        live = np.array(alive)
        visible = np.nonzero(live & (N @ p[i] - off > eps))[0]
        if not len(visible):
            continue
        edges = set()
        for f in visible:
            x, y, z = faces[f]
            edges.update(((x, y), (y, z), (z, x)))
            alive[f] = False
        for (u, v) in edges:
            if (v, u) not in edges:  # a horizon edge: keep its direction, close it with the new point
                n = np.cross(p[v] - p[u], p[i] - p[u])
                norm = np.linalg.norm(n)
                n = n / norm if norm > 0 else n
                faces.append((u, v, i))
                normals.append(n)
                offsets.append(float(n @ p[u]))
                alive.append(True)
    kept = np.array([f for f, ok in zip(faces, alive) if ok], np.int64)
    used, inverse = np.unique(kept, return_inverse=True)
    return p[used], inverse.reshape(-1, 3)


def hull_volume(points) -> float:
    """Volume of the convex hull of ``points``: Qhull's when scipy is installed (faster on big
    meshes), else this module's; both are exact, so the choice never changes a result."""
    try:
        from scipy.spatial import ConvexHull
    except ImportError:
        pass
    else:
        return float(ConvexHull(np.asarray(points, np.float64).reshape(-1, 3)).volume)
    v, f = convex_hull(points)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(abs(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)
