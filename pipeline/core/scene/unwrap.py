"""Print surfaces: where a product model's print goes, and the per-corner UVs that carry it.

A label goes on the way a real one does: wrapped around a can's, bottle's, jar's or tube's
wall, folded over a carton's six faces like a die-cut sheet, or laid on a pouch's front
and back. Each map is isometric on the printed part of the mesh (near-isometric on a
tube's flattening body and a pouch's dome), so a texel covers a square patch of the
surface: the label image's pixels are square on the product and the image's aspect is
the unwrapped surface's, ``size_m`` (tests/core/test_labels.py measures both).

UVs are per triangle corner, ``(F, 3, 2)``, u to the right and v up over the label image
(Blender's convention: v = 0 is the image's bottom row). Parts of a mesh that carry no
print (caps, lids, shoulders, a can's rims) get v outside [0, 1]; the material shows the
bare surface there. u repeats, so a wrap's seam is seamless.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["Panel", "PrintSurface", "wrap_surface", "tube_surface", "box_surface", "pouch_surface",
           "texel_aspect"]


@dataclass(frozen=True)
class Panel:
    """One face of a print, a rectangle of the label image in metres from its bottom-left corner.

    Attributes:
        name: ``front``/``back`` (a wrap's two halves, a carton's large faces, a pouch's
            sides) or ``side`` (a carton's four narrow faces).
        x: left edge, m.
        y: bottom edge, m.
        w: width, m.
        h: height, m.
    """

    name: str
    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True, eq=False)
class PrintSurface:
    """Where one model's print goes.

    Attributes:
        kind: ``wrap`` (around a revolved wall or a tube), ``box`` (six faces) or ``pouch``.
        size_m: (width, height) of the unwrapped print area, metres, at the model's own size
            (a scaled variant keeps the UVs, so its texels stay square).
        panels: the :class:`Panel` s the label is designed in.
        uv: (F, 3, 2) float32 per-corner UVs, aligned with the mesh's faces.
    """

    kind: str
    size_m: tuple
    panels: tuple
    uv: np.ndarray


def _wrap_u(u: np.ndarray) -> np.ndarray:
    """Per-corner u of (F, 3) corners in [0, 1): a triangle across the seam continues past 1."""
    u = u.copy()
    seam = (u.max(1) - u.min(1)) > 0.5
    u[seam] = np.where(u[seam] < 0.5, u[seam] + 1.0, u[seam])
    return u


def wrap_surface(mesh: trimesh.Trimesh, span: tuple) -> PrintSurface:
    """A label around the straight wall of a revolved body (can, bottle, jar).

    The label covers ``span`` (object z, m) where it lies on the wall of largest radius
    within the span (a jar's lid may be wider than its body), and goes once around: u is
    the angle, v the height, both isometric on the faceted wall.
    """
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    r = np.hypot(v[:, 0], v[:, 1])
    fz = v[f, 2]  # the faces that reach into the span (a wall's vertices may lie only at its ends)
    touching = f[(fz.max(1) > span[0]) & (fz.min(1) < span[1])].ravel()
    r_wall = r[touching].max() if len(touching) else r.max()
    wall = np.abs(r - r_wall) <= r_wall * 1e-6
    z_wall = v[wall, 2]
    lo, hi = max(span[0], z_wall.min()), min(span[1], z_wall.max())
    if not hi > lo:
        raise ValueError(f"label span {span} misses the wall ({z_wall.min():.4f}..{z_wall.max():.4f} m)")
    sections = int(np.sum(wall & (np.abs(v[:, 2] - z_wall.min()) < 1e-9)))
    perimeter = sections * 2.0 * r_wall * np.sin(np.pi / sections)
    theta = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2.0 * np.pi)
    u = _wrap_u((theta / (2.0 * np.pi))[f])
    vv = ((v[:, 2] - lo) / (hi - lo))[f]
    w, h = float(perimeter), float(hi - lo)
    panels = (Panel("front", 0.0, 0.0, w / 2, h), Panel("back", w / 2, 0.0, w / 2, h))
    return PrintSurface("wrap", (w, h), panels, np.stack([u, vv], -1).astype(np.float32))


def conformal_map(points: np.ndarray, tris: np.ndarray, pins: tuple[int, int]) -> np.ndarray:
    """A least-squares conformal map (Levy et al. 2002) of a disc-like triangle patch to the plane.

    Conformal means angle-preserving: a small square on the surface maps to a square, so a
    texel's aspect on the surface is 1 wherever the patch curves; only its size varies a
    little. The map is scaled so its area equals the patch's, oriented like the surface
    seen from its outside (the triangles' winding), and is unique up to the rotation the
    two ``pins`` fix (``pins[1]`` lies straight right of ``pins[0]``).

    Args:
        points: (N, 3) float, metres.
        tris: (M, 3) int indices into ``points``, wound counter-clockwise seen from outside.
        pins: two vertex indices of the patch, far apart.

    Returns:
        (N, 2) float64 plane coordinates, metres (points outside the patch: 0).
    """
    used = np.unique(tris)
    local = np.full(len(points), -1)
    local[used] = np.arange(len(used))
    t = local[tris]
    n = len(used)
    p = points[used][t]
    e1 = p[:, 1] - p[:, 0]
    normal = np.cross(e1, p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(normal, axis=1)
    ex = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    ey = np.cross(normal / area2[:, None], ex)
    xy = np.stack([np.einsum("mkd,md->mk", p - p[:, :1], ex), np.einsum("mkd,md->mk", p - p[:, :1], ey)], -1)
    # W_j = (x_{j+2} - x_{j+1}) + i (y_{j+2} - y_{j+1}), scaled by 1/sqrt(2 area).
    w = (np.roll(xy, -2, axis=1) - np.roll(xy, -1, axis=1)) / np.sqrt(area2)[:, None, None]
    # Each triangle adds the real and imaginary rows of its term of the complex system
    # M (u + i v) = 0 to the normal equations, a 6 x 6 block over its corners' u and v.
    idx = np.concatenate([t, t + n], axis=1)
    re = np.concatenate([w[..., 0], -w[..., 1]], axis=1)
    im = np.concatenate([w[..., 1], w[..., 0]], axis=1)
    ata = np.zeros((2 * n, 2 * n))
    np.add.at(ata, (idx[:, :, None], idx[:, None, :]), re[:, :, None] * re[:, None, :] + im[:, :, None] * im[:, None, :])
    r0, r1 = local[pins[0]], local[pins[1]]
    fixed = np.array([r0, r1, n + r0, n + r1])
    values = np.array([0.0, np.linalg.norm(points[pins[1]] - points[pins[0]]), 0.0, 0.0])
    free = np.setdiff1d(np.arange(2 * n), fixed)
    x = np.zeros(2 * n)
    x[fixed] = values
    x[free] = np.linalg.solve(ata[np.ix_(free, free)], -ata[np.ix_(free, fixed)] @ values)
    uv = np.zeros((len(points), 2))
    uv[used] = np.stack([x[:n], x[n:]], -1)
    q = uv[tris]
    signed = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    if signed.sum() < 0:  # the solution came out mirrored: turn it over about the pins' line
        uv[:, 1] *= -1
        signed *= -1
    return uv * np.sqrt(area2.sum() / signed.sum())


def _align(uv: np.ndarray, coord: np.ndarray, sel: np.ndarray, axis: int) -> np.ndarray:
    """Rotate plane coordinates so that ``coord`` (a 3D coordinate of the same points)
    grows along plane axis ``axis`` (0 = u, 1 = v), fitted over the points ``sel``."""
    design = np.column_stack([uv[sel], np.ones(int(sel.sum()))])
    g = np.linalg.lstsq(design, coord[sel], rcond=None)[0][:2]
    angle = np.arctan2(g[1], g[0]) - (np.pi / 2 if axis == 1 else 0.0)
    c, s = np.cos(angle), np.sin(angle)
    return uv @ np.array([[c, -s], [s, c]])


def tube_surface(mesh: trimesh.Trimesh, span: tuple) -> PrintSurface:
    """A print around a tube's body (``span``: object z, m), from the round end to the crimp.

    The body flattens from a circle to a strip, which no flat sheet covers exactly; the
    print is the body's conformal map, cut along the back (-y), so texels stay square and
    only their size varies a little. v runs along the tube, the front (+y) in the middle.
    """
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    lo, hi = float(span[0]), float(span[1])
    inside = (v[:, 2] >= lo - 1e-9) & (v[:, 2] <= hi + 1e-9)
    body = inside[f].all(1)
    seam = inside & (np.abs(v[:, 0]) < 1e-9 * max(1.0, np.abs(v).max()) + 1e-12) & (v[:, 1] < 0)
    tris = f[body].copy()
    left = v[tris][..., 0].sum(1) < 0  # the triangles on the -x side of the cut
    dup = np.full(len(v), -1)
    dup[seam] = len(v) + np.arange(int(seam.sum()))
    cut = left[:, None] & seam[tris]
    tris[cut] = dup[tris[cut]]
    points = np.concatenate([v, v[seam]])
    ring = np.flatnonzero(inside & (np.abs(v[:, 0]) < 1e-12 + 1e-9) & (v[:, 1] > 0))
    front = ring[np.argsort(v[ring, 2])]
    uv = conformal_map(points, tris, (int(front[0]), int(front[-1])))
    used = np.zeros(len(points), bool)
    used[tris.ravel()] = True
    uv = _align(uv, points[:, 2], used, axis=1)
    lo_uv, hi_uv = uv[used].min(0), uv[used].max(0)
    size = hi_uv - lo_uv
    corner = np.full((len(f), 3, 2), (0.5, -1.0))  # cap and crimp: unprinted
    corner[body] = (uv[tris] - lo_uv) / size
    w, h = float(size[0]), float(size[1])
    panels = (Panel("front", w / 4, 0.0, w / 2, h), Panel("back", 0.0, 0.0, w / 4, h),
              Panel("back", 3 * w / 4, 0.0, w / 4, h))
    return PrintSurface("wrap", (w, h), panels, corner.astype(np.float32))


def box_surface(mesh: trimesh.Trimesh) -> PrintSurface:
    """A carton's six faces unfolded as a cross (a die-cut sheet): the four narrow faces
    around the top (+z, the front), the bottom (the back) right of the +x end.

    Each triangle is projected onto the face its normal points to most; the main faces are
    exact, a chamfer (at most a few mm) takes its face's edge squeezed across its width.
    """
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    lo, hi = mesh.bounds
    a, b, c = hi - lo
    x, y, z = (v - (lo + hi) / 2.0).T
    A, B, C = a / 2.0, b / 2.0, c / 2.0
    faces_u = {  # (axis, sign) -> (U, V) of every vertex in metres on the sheet
        (2, 1): (c + A + x, c + B + y),
        (0, 1): (c + a + (C - z), c + B + y),
        (0, -1): (c - (C - z), c + B + y),
        (1, 1): (c + A + x, c + b + (C - z)),
        (1, -1): (c + A + x, c - (C - z)),
        (2, -1): (2 * c + a + (A - x), c + B + y),
    }
    n = np.asarray(mesh.face_normals)
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.where(n[np.arange(len(n)), axis] >= 0, 1, -1)
    w, h = 2 * (a + c), b + 2 * c
    uv = np.zeros((len(f), 3, 2))
    for (ax, sg), (U, V) in faces_u.items():
        sel = (axis == ax) & (sign == sg)
        uv[sel, :, 0] = U[f[sel]] / w
        uv[sel, :, 1] = V[f[sel]] / h
    panels = (Panel("front", c, c, a, b), Panel("back", 2 * c + a, c, a, b),
              Panel("side", 0.0, c, c, b), Panel("side", c + a, c, c, b),
              Panel("side", c, c + b, a, c), Panel("side", c, 0.0, a, c))
    return PrintSurface("box", (float(w), float(h)), panels, uv.astype(np.float32))


def pouch_surface(mesh: trimesh.Trimesh) -> PrintSurface:
    """A pouch's front (+z) and back (-z) side by side, the front on the left.

    Each face is its own conformal map (it follows the dome with square texels; their
    size varies a little), x along u. The 1 mm rim between the faces takes the front's
    edge colour: its bottom corners sit right under its top ones.
    """
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    _, ix = np.unique(np.round(v[:, 0], 9), return_inverse=True)
    _, iy = np.unique(np.round(v[:, 1], 9), return_inverse=True)
    top = v[:, 2] > 0
    twin = {(i, j): k for k, (i, j, t) in enumerate(zip(ix, iy, top)) if t}
    maps, sizes = {}, []
    for name, side in (("front", top), ("back", ~top)):
        tris = f[side[f].all(1)]
        row = np.flatnonzero(side & (iy == np.median(iy)))
        row = row[np.argsort(v[row, 0])]
        uv = conformal_map(v, tris, (int(row[0]), int(row[-1])))
        uv = _align(uv, v[:, 0] if name == "front" else -v[:, 0], side, axis=0)
        uv -= uv[side].min(0)
        maps[name] = uv
        sizes.append(uv[side].max(0))
    width, height = max(s[0] for s in sizes), max(s[1] for s in sizes)
    per_vertex = np.where(top[:, None], maps["front"], maps["back"] + (width, 0.0))
    rim_uv = np.array([maps["front"][twin[(i, j)]] for i, j in zip(ix, iy)])
    on_back = (~top[f]).all(1)
    uv = np.where(on_back[:, None, None], per_vertex[f], rim_uv[f])
    # Centre each face's map in its half of the image.
    for k, name in enumerate(("front", "back")):
        sel = on_back if name == "back" else ~on_back
        pad = (np.array([width, height]) - sizes[k]) / 2
        uv[sel] += pad
    w = 2 * width
    panels = (Panel("front", 0.0, 0.0, width, height), Panel("back", width, 0.0, width, height))
    return PrintSurface("pouch", (float(w), float(height)), panels, (uv / (w, height)).astype(np.float32))


def texel_aspect(mesh: trimesh.Trimesh, uv: np.ndarray, size_px: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Per triangle: the aspect of one label texel on the surface (1 = square) and the
    triangle's area, m^2.

    The aspect is the ratio of the singular values of the map from texel coordinates
    (u * width_px, v * height_px) to the surface; inf where a triangle's UVs are degenerate.
    """
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    p = v[f]
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], -1)  # (F, 3, 2)
    t = uv.astype(np.float64) * np.asarray(size_px, np.float64)
    d = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], -1)  # (F, 2, 2)
    det = np.linalg.det(d)
    ok = np.abs(det) > 1e-12
    aspect = np.full(len(f), np.inf)
    jac = e[ok] @ np.linalg.inv(d[ok])  # (n, 3, 2): surface metres per texel
    sv = np.linalg.svd(jac, compute_uv=False)
    aspect[ok] = sv[:, 0] / sv[:, 1]
    area = 0.5 * np.linalg.norm(np.cross(e[..., 0], e[..., 1]), axis=1)
    return aspect, area
