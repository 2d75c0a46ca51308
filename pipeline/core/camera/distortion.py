"""A calibrated lens's distortion, put on the renderer's pinhole images: pure numpy.

Blender renders pinhole images only, and (through the multilayer EXR the passes come back
in) square pixels only. To give an image the distortion of a calibrated camera (OpenCV's
model, :func:`.geometry.distort_normalized`), or its ``fx != fy``, the scene is rendered on
a larger undistorted **canvas** (square pixels of the larger focal length, the principal
point moved by the margin), and every pixel of the distorted image takes the canvas pixel its ray passes through: the
inverse of the distortion gives, for each distorted pixel centre, the undistorted
direction, which the canvas's pinhole ``K`` turns into canvas coordinates. RGB is sampled
bilinearly (a lens blurs anyway); labels (visible ids, amodal masks) and depth take the
nearest canvas pixel, so no label or depth value is ever blended across an edge. Depth is
z-depth of the surface point the ray meets, which the remap leaves as it is.

The map depends only on ``K``, the coefficients and the image size, so each process
computes it once (:func:`lens_map`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .geometry import DIST_LENGTHS, distort_normalized, has_distortion

__all__ = ["LensMap", "lens_map", "check_lens", "needs_remap", "undistort_normalized", "distort_image", "render_canvas", "DistortionError"]

# Newton's method on the distortion: iterations and the residual (normalised units, about
# 1e-6 px at any focal length a camera has) under which a pixel's inverse counts as found.
_NEWTON_STEPS = 40
_RESIDUAL = 1e-9
# Canvas margin beyond the undistorted extent of the image, px (bilinear needs one more pixel).
_PAD_PX = 2
# Pixels inverted per step of the lens map.
_CHUNK = 1 << 20
# A distortion whose canvas would exceed this many times the image's pixels is refused.
MAX_CANVAS_AREA = 16.0


class DistortionError(ValueError):
    """The coefficients have no inverse over the image (they fold it over or send it to infinity)."""


def _jacobian(xy: np.ndarray, dist) -> np.ndarray:
    """(N, 2, 2) d distorted / d undistorted of OpenCV's model (:func:`.geometry.distort_normalized`)."""
    d = np.zeros(12)
    c = np.asarray(dist, float).ravel()
    d[:len(c)] = c
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
    radial = a / b
    g = 2 * (da * b - a * db) / (b * b)  # d radial / d r^2, times 2 (d r^2 / dx = 2 x)
    px, py = s1 + 2 * s2 * r2, s3 + 2 * s4 * r2
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0] = radial + g * x * x + 2 * p1 * y + 6 * p2 * x + 2 * px * x
    J[:, 0, 1] = g * x * y + 2 * p1 * x + 2 * p2 * y + 2 * px * y
    J[:, 1, 0] = g * x * y + 2 * p1 * x + 2 * p2 * y + 2 * py * x
    J[:, 1, 1] = radial + g * y * y + 6 * p1 * y + 2 * p2 * x + 2 * py * y
    return J


def undistort_normalized(xy_d: np.ndarray, dist) -> tuple[np.ndarray, np.ndarray]:
    """The undistorted normalised coordinates of (N, 2) distorted ones, and where they were found.

    Newton's method from the distorted point itself, which finds the root on the lens's
    monotonic branch (the one the calibration describes). A pixel counts as found when the
    residual is below about 1e-6 px and the mapping there keeps orientation (a positive
    Jacobian; past a fold the model images the world mirrored, which no lens does).

    Returns:
        ((N, 2) undistorted coordinates, (N,) bool found).
    """
    xy_d = np.asarray(xy_d, float).reshape(-1, 2)
    x = xy_d.copy()
    active = np.arange(len(x))
    for _ in range(_NEWTON_STEPS):
        xa, ta = x[active], xy_d[active]
        r = distort_normalized(xa, dist) - ta
        moving = np.abs(r).max(axis=1) >= _RESIDUAL * 1e-3
        active, xa, r = active[moving], xa[moving], r[moving]
        if not len(active):
            break
        J = _jacobian(xa, dist)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        step = np.stack([(J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det,
                         (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / det], axis=1)
        # Damped: a step never more than doubles the distance from the axis (keeps Newton on the branch).
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        limit = np.maximum(np.linalg.norm(xa, axis=1, keepdims=True), 0.05)
        x[active] = xa - step * np.minimum(1.0, limit / np.maximum(norm, 1e-300))
    r = distort_normalized(x, dist) - xy_d
    J = _jacobian(x, dist)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    found = np.all(np.isfinite(x), axis=1) & (np.abs(r).max(axis=1) < _RESIDUAL) & (det > 0)
    return x, found


@dataclass(frozen=True)
class LensMap:
    """Where each pixel of a distorted image looks on the undistorted canvas.

    Attributes:
        canvas_K: (3, 3) pinhole K of the canvas (the image's focal lengths).
        canvas_width, canvas_height: canvas size, px.
        map_x, map_y: (H, W) float64 canvas coordinates (pixel centres on integers) of each
            distorted pixel's centre.
        valid: (H, W) bool, False where the lens model has no inverse (never inside a
            calibration :func:`lens_map` accepts).
    """

    canvas_K: np.ndarray
    canvas_width: int
    canvas_height: int
    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray

    def remap(self, canvas: np.ndarray, mode: str = "nearest", fill=0) -> np.ndarray:
        """The distorted image of ``canvas`` ((Hc, Wc, ...) on this map's canvas grid).

        ``mode="nearest"`` takes the canvas pixel nearest each ray (labels, masks, depth: no
        value is blended across an edge); ``"linear"`` interpolates bilinearly (RGB; integer
        inputs are rounded back to their type). Pixels without an inverse get ``fill``.
        """
        a = np.asarray(canvas)
        if a.shape[:2] != (self.canvas_height, self.canvas_width):
            raise ValueError(f"canvas is {a.shape[1]}x{a.shape[0]} px, the lens map's is "
                             f"{self.canvas_width}x{self.canvas_height}")
        if mode == "nearest":
            ix = np.clip(np.floor(self.map_x + 0.5).astype(np.int64), 0, self.canvas_width - 1)
            iy = np.clip(np.floor(self.map_y + 0.5).astype(np.int64), 0, self.canvas_height - 1)
            out = a[iy, ix]
        elif mode == "linear":
            x0 = np.clip(np.floor(self.map_x).astype(np.int64), 0, self.canvas_width - 2)
            y0 = np.clip(np.floor(self.map_y).astype(np.int64), 0, self.canvas_height - 2)
            tx, ty = self.map_x - x0, self.map_y - y0
            extra = (slice(None), slice(None)) + (None,) * (a.ndim - 2)
            tx, ty = tx[extra], ty[extra]
            f = a.astype(np.float64)
            out = ((1 - ty) * ((1 - tx) * f[y0, x0] + tx * f[y0, x0 + 1])
                   + ty * ((1 - tx) * f[y0 + 1, x0] + tx * f[y0 + 1, x0 + 1]))
            if np.issubdtype(a.dtype, np.integer):
                info = np.iinfo(a.dtype)
                out = np.clip(np.rint(out), info.min, info.max)
            out = out.astype(a.dtype)
        else:
            raise ValueError(f"mode {mode!r} is not nearest or linear")
        if not self.valid.all():
            out = out.copy()
            out[~self.valid] = fill
        return out


def _key(K, dist) -> tuple:
    return tuple(float(v) for v in np.asarray(K, float).ravel()), tuple(float(v) for v in np.asarray(dist).ravel())


def lens_map(K, dist, width: int, height: int, scale: int = 1) -> LensMap:
    """The :class:`LensMap` of a ``width`` x ``height`` image with camera ``K`` and distortion ``dist``,
    onto the canvas rendered at ``scale`` times its resolution in each axis (Blender's same camera
    at ``scale`` x the pixels: focal lengths ``scale`` x, pixel centres ``scale (c + 0.5) - 0.5``).

    Raises:
        DistortionError: the coefficients have no inverse somewhere in the image, or the
            canvas would be over ``MAX_CANVAS_AREA`` times the image (the lens sends the
            image's corners towards infinity).
    """
    k, d = _key(K, dist if dist is not None else ())
    if int(scale) == 1:
        return _lens_map(k, d, int(width), int(height))
    return _scaled_map(k, d, int(width), int(height), int(scale))


@functools.lru_cache(maxsize=8)
def _scaled_map(k: tuple, d: tuple, width: int, height: int, scale: int) -> LensMap:
    m = _lens_map(k, d, width, height)
    K = np.array(m.canvas_K)
    K[:2, :2] *= scale
    K[:2, 2] = scale * (K[:2, 2] + 0.5) - 0.5
    mx, my = scale * (m.map_x + 0.5) - 0.5, scale * (m.map_y + 0.5) - 0.5
    for a in (K, mx, my):
        a.setflags(write=False)
    return LensMap(canvas_K=K, canvas_width=m.canvas_width * scale, canvas_height=m.canvas_height * scale,
                   map_x=mx, map_y=my, valid=m.valid)


def check_lens(K, dist, width: int, height: int) -> None:
    """Raise :class:`DistortionError` where :func:`lens_map` would, cheaply: on every border pixel
    and a grid of every 8th pixel inside (what a config check can afford)."""
    k, d = _key(K, dist)
    px, py, _ = _inverse_grid(np.array(k).reshape(3, 3), d, int(width), int(height), step=8)
    _canvas_size(px, py, int(width), int(height))


def _inverse_grid(K: np.ndarray, d: tuple, width: int, height: int, step: int = 1):
    """(ideal x, ideal y, found), each (h, w): where the distorted pixel centres of a grid with
    ``step`` (its last row and column always the image's border) lie on a square-pixel pinhole
    image of focal length ``max(fx, fy)`` and principal point ``(cx, cy)``.

    Raises:
        DistortionError: as :func:`lens_map`.
    """
    if d and len(d) not in DIST_LENGTHS:
        raise DistortionError(f"{len(d)} distortion coefficients; OpenCV's models have {DIST_LENGTHS}")
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    us = np.unique(np.r_[np.arange(0, width, step), width - 1]).astype(np.float64)
    vs = np.unique(np.r_[np.arange(0, height, step), height - 1]).astype(np.float64)
    v, u = np.meshgrid(vs, us, indexing="ij")
    yd = (v - cy) / fy
    xd = (u - cx - s * yd) / fx
    xy = np.stack([xd.ravel(), yd.ravel()], axis=1)
    found = np.ones(len(xy), bool)
    if has_distortion(d):  # in chunks: a 12-megapixel camera's Newton temporaries stay near 200 MB
        parts = [undistort_normalized(xy[i:i + _CHUNK], d) for i in range(0, len(xy), _CHUNK)]
        xy, found = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    found = found.reshape(v.shape)
    if not found.all():
        i, j = np.argwhere(~found)[0]
        raise DistortionError(f"the distortion has no inverse at pixel ({int(u[i, j])}, {int(v[i, j])}) of the "
                              f"{width}x{height} image: the coefficients fold the image over there, so they do not "
                              f"describe a lens over the whole image")
    f = max(fx, fy)
    return (f * xy[:, 0] + cx).reshape(v.shape), (f * xy[:, 1] + cy).reshape(v.shape), found


def _canvas_size(px: np.ndarray, py: np.ndarray, width: int, height: int) -> tuple:
    """(left margin, top margin, canvas width, canvas height) holding every ideal position with a pad."""
    ox = int(np.ceil(-px.min())) + _PAD_PX
    oy = int(np.ceil(-py.min())) + _PAD_PX
    cw = ox + int(np.ceil(px.max())) + _PAD_PX + 1
    ch = oy + int(np.ceil(py.max())) + _PAD_PX + 1
    if cw * ch > MAX_CANVAS_AREA * width * height or max(cw, ch) > 16384:
        raise DistortionError(f"the distortion spreads the {width}x{height} image over a {cw}x{ch} px undistorted "
                              f"view, more than {MAX_CANVAS_AREA:g} times its area (or over 16384 px wide): the "
                              f"coefficients send its corners towards infinity")
    return ox, oy, cw, ch


@functools.lru_cache(maxsize=8)
def _lens_map(k: tuple, d: tuple, width: int, height: int) -> LensMap:
    K = np.array(k).reshape(3, 3)
    px, py, found = _inverse_grid(K, d, width, height)
    ox, oy, cw, ch = _canvas_size(px, py, width, height)
    f = max(K[0, 0], K[1, 1])
    canvas_K = np.array([[f, 0.0, K[0, 2] + ox], [0.0, f, K[1, 2] + oy], [0.0, 0.0, 1.0]])
    mx, my = px + ox, py + oy
    for a in (canvas_K, mx, my, found):
        a.setflags(write=False)
    return LensMap(canvas_K=canvas_K, canvas_width=cw, canvas_height=ch, map_x=mx, map_y=my, valid=found)


def _remapped(K, dist) -> bool:
    K = np.asarray(K, float)
    return has_distortion(dist) or K[0, 0] != K[1, 1] or K[0, 1] != 0


def render_canvas(K, dist, width: int, height: int, apply: bool = True) -> tuple:
    """(canvas K, canvas width, canvas height) of the pinhole image to render for a ``width`` x
    ``height`` image with camera ``K`` and, where ``apply``, distortion ``dist``.

    The image itself where Blender renders it directly (square pixels, no distortion to
    apply); else the :func:`lens_map`'s canvas (square pixels of the larger focal length:
    Blender's non-square pixel aspect breaks its multilayer EXR writer, which refuses the
    depth pass's ``pixelAspectRatio``).
    """
    d = dist if apply else ()
    if _remapped(K, d):
        m = lens_map(K, d, width, height)
        return np.array(m.canvas_K), m.canvas_width, m.canvas_height
    return np.asarray(K, float).copy(), int(width), int(height)


def needs_remap(K, dist, apply: bool = True) -> bool:
    """Whether Blender renders a canvas that is remapped onto the stored image (distortion to apply,
    fx != fy), rather than the stored image itself."""
    return _remapped(K, dist if apply else ())


def distort_image(array: np.ndarray, K, dist, width: int, height: int, mode: str = "nearest", fill=0,
                  apply: bool = True, scale: int = 1) -> np.ndarray:
    """The (H, W, ...) stored image of ``array``, rendered on ``render_canvas(K, dist, width, height, apply)``
    (at ``scale`` times its resolution: the supersampled label passes).

    The one function every output goes through: RGB with ``mode="linear"``; visible ids,
    amodal masks, ideal and sensor depth with ``"nearest"`` (0 stays the invalid depth).
    Where the canvas is the image itself ``array`` comes back as it is.
    """
    d = dist if apply else ()
    if not _remapped(K, d):
        return array
    return lens_map(K, d, width, height, scale).remap(array, mode, fill)
