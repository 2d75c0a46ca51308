"""How deep settled objects lie inside the bin and each other, from meshes and poses alone.

An independent check of the physics: it knows nothing of Blender's collision shapes or
margins, only the object meshes (what ``meshes/*.ply`` hold), their object-to-world poses
(what the annotations hold) and the bin's boxes. Each object's surface is probed at its
vertices plus evenly spread surface samples:

- the bin floor is the half-space below z = 0 inside the bin's footprint (so a point pushed
  through the floor and the ground below counts its whole depth), the ground the half-space
  below its top elsewhere, each wall a box;
- another object: a probe point is inside it when the nearest triangle's face normal
  faces away (nearest point inside a face) or, near edges and corners, by the exact
  generalised winding number; its depth is the exact distance to that object's surface.

trimesh's own ``contains`` and ``signed_distance`` need rtree or embree, which these
environments do not have; this uses numpy and scipy's KD-tree (a chunked numpy search where
scipy is absent, as inside the Blender extension, which ships without it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

try:
    from scipy.spatial import cKDTree
except ImportError:  # the Blender extension ships without scipy
    cKDTree = None

__all__ = ["Penetration", "bin_boxes", "find_penetrations", "winding_number", "MeshProbe"]

# Nearest triangles (by centroid) searched per probe point before the exact fall-back.
_K = 16
_SAMPLES = 600
# Probe points refined exactly per mesh pair, deepest first, and the confirmed ones that
# settle the verdict: the check needs "deeper than the tolerance", not the whole profile.
_MAX_REFINE, _ENOUGH = 200, 8
# Probe points whose exact search is done together, deepest first.
_REFINE_BATCH = 16
_PAIR_VERTICES = 1500


class _BruteTree:
    """The two cKDTree queries used here, by chunked brute force over the points (numpy only)."""

    def __init__(self, points: np.ndarray, chunk: int = 4_000_000):
        self.points = np.asarray(points, np.float64)
        self.chunk = chunk

    def query(self, p: np.ndarray, k: int):
        p = np.atleast_2d(np.asarray(p, np.float64))
        dist = np.empty((len(p), k))
        idx = np.empty((len(p), k), np.int64)
        step = max(1, self.chunk // max(len(self.points), 1))
        for s in range(0, len(p), step):
            d2 = ((p[s:s + step, None, :] - self.points[None]) ** 2).sum(-1)
            part = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < d2.shape[1] else \
                np.broadcast_to(np.arange(d2.shape[1]), d2.shape).copy()
            rows = np.arange(len(d2))[:, None]
            order = np.argsort(d2[rows, part], axis=1)
            idx[s:s + step] = part[rows, order]
            dist[s:s + step] = np.sqrt(d2[rows, idx[s:s + step]])
        return dist, idx

    def query_ball_point(self, x: np.ndarray, r: float):
        d2 = ((self.points - np.asarray(x, np.float64)) ** 2).sum(-1)
        return np.flatnonzero(d2 <= r * r)


def _tree(points: np.ndarray):
    return cKDTree(points) if cKDTree is not None else _BruteTree(points)


@dataclass(frozen=True)
class Penetration:
    """One object lying too deep inside something.

    Attributes:
        pass_index: the object.
        other: the pass index of the other object, or ``"floor"``, ``"wall"``, ``"ground"``.
        depth_m: the deepest probe point's depth, metres.
    """

    pass_index: int
    other: object
    depth_m: float


def bin_boxes(spec) -> list:
    """Boxes (centre xyz, size xyz) of the bin's floor and four walls, world metres.

    Args:
        spec: a ``sampling.BinSpec`` (inner_length, inner_width, wall_height, wall_thickness).
    """
    L, W, H, t = spec.inner_length, spec.inner_width, spec.wall_height, spec.wall_thickness
    return [((0, 0, -t / 2), (L + 2 * t, W + 2 * t, t)),  # floor, top face at z = 0
            ((+(L + t) / 2, 0, H / 2), (t, W + 2 * t, H)), ((-(L + t) / 2, 0, H / 2), (t, W + 2 * t, H)),
            ((0, +(W + t) / 2, H / 2), (L, t, H)), ((0, -(W + t) / 2, H / 2), (L, t, H))]


def ground_box(spec) -> tuple:
    """The ground slab the bin stands on (centre xyz, size xyz), world metres: 10 cm thick, its
    top face at the bottom of the bin's floor (z = -wall_thickness), reaching well past the bin."""
    size = 6.0 * max(spec.inner_length, spec.inner_width) + 2.0
    return (0.0, 0.0, -spec.wall_thickness - 0.05), (size, size, 0.1)


def winding_number(triangles: np.ndarray, points: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """Generalised winding number of a triangle soup at each point (about 1 inside, 0 outside).

    Args:
        triangles: (F, 3, 3) float.
        points: (P, 3) float.

    Returns:
        (P,) float.
    """
    out = np.zeros(len(points))
    step = max(1, chunk // max(len(triangles), 1))
    for s in range(0, len(points), step):
        p = points[s:s + step, None, None, :]
        d = triangles[None] - p  # (p, F, 3, 3)
        a, b, c = d[..., 0, :], d[..., 1, :], d[..., 2, :]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
               + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[s:s + step] = (2.0 * np.arctan2(det, den)).sum(1) / (4.0 * np.pi)
    return out


class MeshProbe:
    """One mesh, prepared once for depth queries in its own object coordinates."""

    def __init__(self, mesh: trimesh.Trimesh, samples: int = _SAMPLES):
        self.vertices = np.asarray(mesh.vertices, np.float64)
        self.faces = np.asarray(mesh.faces, np.int64)
        self.triangles = self.vertices[self.faces]
        normals = np.cross(self.triangles[:, 1] - self.triangles[:, 0], self.triangles[:, 2] - self.triangles[:, 0])
        length = np.linalg.norm(normals, axis=1)
        self.normals = normals / np.maximum(length, 1e-300)[:, None]
        self.tree = _tree(self.triangles.mean(1))
        self.bounds = np.array([self.vertices.min(0), self.vertices.max(0)])
        pts = trimesh.sample.sample_surface(mesh, samples, seed=0)[0] if samples else np.zeros((0, 3))
        self.points = np.concatenate([self.vertices, np.asarray(pts, np.float64)])
        # Against other meshes a bounded probe set: every vertex of a dense scan is too many.
        stride = max(1, len(self.vertices) // _PAIR_VERTICES)
        self.pair_points = np.concatenate([self.vertices[::stride], np.asarray(pts, np.float64)])

    def depths(self, points: np.ndarray, tolerance: float) -> np.ndarray:
        """(P,) depth of points inside this mesh, metres; 0 outside or within ``tolerance``.

        The deepest points are measured first and the search stops after a few confirmed, so
        a positive entry is exact but other deep points may read 0.
        """
        out = np.zeros(len(points))
        inside_box = np.all((points >= self.bounds[0] + tolerance) & (points <= self.bounds[1] - tolerance), axis=1)
        idx = np.flatnonzero(inside_box)
        if not len(idx):
            return out
        p = points[idx]
        k = min(_K, len(self.faces))
        cdist, near = self.tree.query(p, k=k)
        near, cdist = near.reshape(len(p), k), cdist.reshape(len(p), k)
        dist, q = self._closest(p, near)
        d = dist.min(1)
        sure = d <= cdist[:, -1] - self.radius if k < len(self.faces) else np.ones(len(p), bool)
        todo = [i for i in np.flatnonzero(d > tolerance)  # nearer points cannot be too deep
                if not sure[i] or self._inside(p[i], near[i], dist[i], q[i])]
        order = sorted(todo, key=lambda i: -d[i])[:_MAX_REFINE]
        confirmed = 0
        for start in range(0, len(order), _REFINE_BATCH):
            batch = order[start:start + _REFINE_BATCH]
            exact = self._exact(p, d, [i for i in batch if not sure[i]])
            for i in batch:
                if not sure[i]:
                    cand, di, qi = exact[i]
                    if di.min() <= tolerance or not self._inside(p[i], cand, di, qi):
                        continue
                    d[i] = di.min()
                out[idx[i]] = d[i]
                confirmed += 1
                if confirmed >= _ENOUGH:
                    return out
        return out

    def _exact(self, p: np.ndarray, d: np.ndarray, rows: list) -> dict:
        """{row: (triangle indices, distances, nearest points)} for every triangle that can be
        nearer to ``p[row]`` than ``d[row]``, for the rows whose k nearest centroids may have
        missed one: such a triangle's centroid lies within d + the largest circumradius.
        One closest-point call for all the rows (the per-call cost is most of a small one)."""
        if not rows:
            return {}
        cands = [np.asarray(self.tree.query_ball_point(p[i], d[i] + self.radius), np.int64) for i in rows]
        owner = np.repeat(np.asarray(rows), [len(c) for c in cands])
        dist, q = self._nearest_on(np.concatenate(cands), p[owner])
        out, s = {}, 0
        for i, c in zip(rows, cands):
            out[i] = (c, dist[s:s + len(c)], q[s:s + len(c)])
            s += len(c)
        return out

    @property
    def radius(self) -> float:
        """The largest distance from a triangle's centroid to its corners, m."""
        if not hasattr(self, "_radius"):
            c = self.triangles.mean(1, keepdims=True)
            self._radius = float(np.linalg.norm(self.triangles - c, axis=2).max())
        return self._radius

    def _closest(self, p: np.ndarray, near: np.ndarray):
        """Distances (n, k) and nearest points (n, k, 3) from each point to its listed triangles."""
        n, k = near.shape
        dist, q = self._nearest_on(near.ravel(), np.repeat(p, k, axis=0))
        return dist.reshape(n, k), q.reshape(n, k, 3)

    def _nearest_on(self, faces: np.ndarray, points: np.ndarray):
        """Distances (m,) and nearest points (m, 3) from ``points[j]`` to triangle ``faces[j]``."""
        q = trimesh.triangles.closest_point(self.triangles[faces], points)
        return np.linalg.norm(q - points, axis=1), q

    def _inside(self, p, near, dist, q) -> bool:
        """Inside, judged by the normals of the triangles nearest to ``p`` (all tied ones).

        Where the nearest point is a shared edge or corner, the tied faces' mean normal
        (a pseudo-normal) decides; a near-zero verdict falls back to the winding number.
        """
        best = dist.min()
        tied = dist <= best + max(1e-12, 1e-9 * best)
        n = self.normals[near[tied]].sum(0)
        side = float(np.dot(p - q[tied][0], n))
        if abs(side) <= 1e-12 * max(best, 1e-9):
            return bool(winding_number(self.triangles, p[None])[0] > 0.5)
        return side < 0


def _box_depth(points: np.ndarray, centre, size) -> np.ndarray:
    """Depth of each point inside an axis-aligned box (distance to its nearest face), 0 outside."""
    d = np.asarray(size) / 2.0 - np.abs(points - np.asarray(centre))
    return np.clip(d.min(1), 0.0, None)


def find_penetrations(objects: dict, bin_spec, tolerance_m: float = 0.002, probes: dict | None = None
                      ) -> list[Penetration]:
    """Every object lying more than ``tolerance_m`` inside the floor, a wall, the ground or another object.

    Args:
        objects: {pass index: (mesh, (4, 4) object-to-world)}.
        bin_spec: the scene's ``BinSpec``.
        tolerance_m: allowed depth, metres.
        probes: optional {pass index: MeshProbe} cache (built where missing).

    Returns:
        One :class:`Penetration` per (object, other) pair over the tolerance, deepest first.
    """
    probes = {} if probes is None else probes
    world, pair = {}, {}
    for k, (mesh, pose) in objects.items():
        if k not in probes:
            probes[k] = MeshProbe(mesh)
        pose = np.asarray(pose, np.float64)
        world[k] = probes[k].points @ pose[:3, :3].T + pose[:3, 3]
        pair[k] = probes[k].pair_points @ pose[:3, :3].T + pose[:3, 3]
    L, W, t = bin_spec.inner_length, bin_spec.inner_width, bin_spec.wall_thickness
    found = []
    walls = bin_boxes(bin_spec)[1:]
    for k, pts in world.items():
        footprint = (np.abs(pts[:, 0]) <= L / 2 + t) & (np.abs(pts[:, 1]) <= W / 2 + t)
        floor = np.where(footprint, np.clip(-pts[:, 2], 0, None), 0.0)
        ground = np.where(footprint, 0.0, np.clip(-t - pts[:, 2], 0, None))
        wall = np.max([_box_depth(pts, c, s) for c, s in walls], axis=0)
        for name, depth in (("floor", floor), ("ground", ground), ("wall", wall)):
            if depth.max(initial=0) > tolerance_m:
                found.append(Penetration(k, name, float(depth.max())))
    keys = sorted(world)
    aabb = {k: (world[k].min(0), world[k].max(0)) for k in keys}
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            lo = np.maximum(aabb[a][0], aabb[b][0])
            hi = np.minimum(aabb[a][1], aabb[b][1])
            if np.any(hi - lo < 2 * tolerance_m):
                continue
            depth = 0.0
            for x, y in ((a, b), (b, a)):
                pose_y = np.asarray(objects[y][1], np.float64)
                local = (pair[x] - pose_y[:3, 3]) @ pose_y[:3, :3]  # into y's object frame
                depth = max(depth, float(probes[y].depths(local, tolerance_m).max(initial=0)))
            if depth > tolerance_m:
                found.append(Penetration(a, b, depth))
    return sorted(found, key=lambda p: -p.depth_m)
