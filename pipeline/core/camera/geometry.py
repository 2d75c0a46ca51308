"""Camera geometry in the OpenCV convention (x right, y down, z forward), pure numpy.

Poses and intrinsics in the annotations use this convention, as BOP does, so that
``K @ (R @ X + t)`` projects a mesh vertex ``X`` (object coordinates, metres) to pixel
coordinates whose integer values are pixel centres.
"""

from __future__ import annotations

import numpy as np

__all__ = ["intrinsics", "blender_lens", "look_down_rotation", "rotation_about", "quaternion_to_matrix",
           "random_quaternion", "world_to_camera", "project", "distort_normalized", "pixel_box",
           "rasterize_silhouette", "has_distortion", "record_distortion", "BLENDER_FROM_CV", "DIST_LENGTHS"]

# Blender cameras look down -z with +y up; OpenCV cameras look down +z with +y down.
BLENDER_FROM_CV = np.diag([1.0, -1.0, -1.0])


def intrinsics(focal_mm: float, sensor_width_mm: float, width: int, height: int, shift_x: float = 0.0,
               shift_y: float = 0.0, pixel_aspect: tuple = (1.0, 1.0)) -> np.ndarray:
    """(3, 3) K for a Blender camera with horizontal sensor fit (``sensor_fit = "HORIZONTAL"``).

    Blender puts the principal point at the image centre in continuous coordinates,
    which is ``W / 2 - 0.5`` once pixel centres sit on integers. Its lens shift moves the
    view plane by ``shift * W`` pixels (horizontal fit: shifts are fractions of the width),
    right and up, so the principal point moves left and down in the image; a pixel aspect
    ``(ax, ay)`` makes a pixel ``ay / ax`` times as tall as wide on the sensor, so
    ``fy = fx * ax / ay`` (Blender's ``BKE_camera_params_compute_viewplane``).
    """
    f_px = focal_mm / sensor_width_mm * width
    ax, ay = pixel_aspect
    fy = f_px * ax / ay
    return np.array([[f_px, 0.0, width / 2.0 - 0.5 - shift_x * width],
                     [0.0, fy, height / 2.0 - 0.5 + shift_y * width * ax / ay],
                     [0.0, 0.0, 1.0]])


def blender_lens(K: np.ndarray, width: int, height: int, sensor_width_mm: float) -> dict:
    """The Blender camera settings (horizontal fit) that render a ``width`` x ``height`` image with
    exactly the pinhole ``K`` (zero skew): the inverse of :func:`intrinsics`.

    Returns:
        ``{"lens_mm", "shift_x", "shift_y", "pixel_aspect_x", "pixel_aspect_y"}``; Blender's
        pixel aspects are both >= 1, so the smaller of the two is 1.
    """
    K = np.asarray(K, float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ratio = fy / fx  # = ax / ay
    ax, ay = (ratio, 1.0) if ratio >= 1.0 else (1.0, 1.0 / ratio)
    return {"lens_mm": fx * sensor_width_mm / width,
            "shift_x": (width / 2.0 - 0.5 - cx) / width,
            "shift_y": (cy - height / 2.0 + 0.5) / (width * ratio),
            "pixel_aspect_x": ax, "pixel_aspect_y": ay}


def rotation_about(axis, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * (k @ k)


def look_down_rotation(tilt_rad: float, tilt_dir_rad: float, roll_rad: float) -> np.ndarray:
    """World-from-camera rotation (OpenCV axes) of a camera looking straight down, then tilted.

    Image x runs along world +x and image y along world -y for zero roll and tilt.
    """
    base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # columns: cam x, y, z
    tilt_axis = np.array([np.cos(tilt_dir_rad), np.sin(tilt_dir_rad), 0.0])
    return rotation_about(tilt_axis, tilt_rad) @ base @ rotation_about([0, 0, 1], roll_rad)


def quaternion_to_matrix(q) -> np.ndarray:
    """(3, 3) rotation from a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def random_quaternion(rng) -> np.ndarray:
    """A rotation drawn uniformly from SO(3), as (w, x, y, z)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def world_to_camera(cam_R_world_from_cam: np.ndarray, cam_position: np.ndarray):
    """(R, t) mapping world points into the camera frame: ``x_cam = R @ x_world + t``."""
    R = np.asarray(cam_R_world_from_cam).T
    return R, -R @ np.asarray(cam_position, float)


# Lengths of OpenCV's distortion vector this module models: (k1, k2, p1, p2), + k3, + k4 k5 k6
# (the rational model), + s1 s2 s3 s4 (thin prism). The 14-term tilted-sensor model is not one of them.
DIST_LENGTHS = (4, 5, 8, 12)


def has_distortion(dist) -> bool:
    """Whether an OpenCV distortion vector bends anything (None, empty or all zero: it does not)."""
    return dist is not None and bool(np.any(np.asarray(dist, float) != 0.0))


def record_distortion(image: dict):
    """The distortion a consumer applies to project into an exported image, or None.

    The image entry's ``dist_coeffs`` when its ``distortion_applied`` is true (the stored
    pixels are the distorted ones); None for undistorted images and images without them.
    """
    dist = image.get("dist_coeffs")
    return dist if image.get("distortion_applied") and has_distortion(dist) else None


def distort_normalized(xy: np.ndarray, dist) -> np.ndarray:
    """(N, 2) distorted normalised image coordinates of (N, 2) undistorted ones ``(X/Z, Y/Z)``.

    OpenCV's model (``cv2.projectPoints``), ``dist`` = ``[k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3,
    s4]]]]``: ``r^2 = x^2 + y^2``, radial ``(1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)``,
    tangential ``2 p1 x y + p2 (r^2 + 2 x^2)`` (x) and ``p1 (r^2 + 2 y^2) + 2 p2 x y`` (y), thin prism
    ``s1 r^2 + s2 r^4`` (x) and ``s3 r^2 + s4 r^4`` (y).
    """
    xy = np.asarray(xy, float)
    d = np.zeros(12)
    c = np.asarray(dist, float).ravel()
    if len(c) not in DIST_LENGTHS:
        raise ValueError(f"distortion has {len(c)} coefficients; OpenCV's models have {DIST_LENGTHS}")
    d[:len(c)] = c
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4, r6 = r2 * r2, r2 * r2 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.stack([xd, yd], axis=-1)


def project(points_cam: np.ndarray, K: np.ndarray, dist=None) -> np.ndarray:
    """(N, 2) pixel coordinates of (N, 3) camera-frame points (z > 0).

    With ``dist`` (OpenCV's coefficient vector, see :func:`distort_normalized`) the lens
    distortion is applied as ``cv2.projectPoints`` does; None or all zero is a pinhole.
    """
    p = np.asarray(points_cam, float)
    K = np.asarray(K, float)
    if not has_distortion(dist):
        q = p @ K.T
        return q[:, :2] / q[:, 2:3]
    xy = distort_normalized(p[:, :2] / p[:, 2:3], dist)
    return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)


def pixel_box(points_cam: np.ndarray, K: np.ndarray, width: int, height: int, pad: int = 2):
    """Inclusive pixel box (x0, y0, x1, y1) holding every pixel centre the points' hull covers.

    A rendered silhouette lies inside the convex hull of its projected vertices, so this
    box, padded by ``pad`` pixels and clipped to the image, bounds the object's mask.
    Returns None when no point is in front of the camera or the box misses the image.

    Args:
        points_cam: (N, 3) camera-frame points, metres.
        K: (3, 3) intrinsics.
    """
    p = np.asarray(points_cam, float)
    p = p[p[:, 2] > 1e-6]
    if not len(p):
        return None
    uv = project(p, K)
    lo, hi = np.floor(uv.min(0)) - pad, np.ceil(uv.max(0)) + pad
    x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    x1, y1 = int(min(hi[0], width - 1)), int(min(hi[1], height - 1))
    if x0 > x1 or y0 > y1:
        return None
    return x0, y0, x1, y1


def rasterize_silhouette(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray,
                         height: int, width: int, dist=None) -> np.ndarray:
    """(H, W) bool: pixels whose centre falls inside any projected triangle.

    An independent check of the rendered amodal masks: no Blender, no depth test.
    Triangles with a vertex behind the camera are skipped (never the case for bin scenes).
    Every triangle's candidate pixels (its clipped box) are tested at once, in chunks of
    about ``_RASTER_CHUNK`` pixels, so a mesh of thousands of faces takes milliseconds.
    With lens distortion (``dist``) a straight edge images as a curve: the mesh is first
    split into triangles whose edges project under ``_DISTORTED_EDGE_PX`` pixels, whose
    vertices are projected with the distortion.

    Args:
        vertices_cam: (V, 3) camera-frame vertices, metres (OpenCV axes).
        faces: (F, 3) vertex indices.
        K: (3, 3) intrinsics.
        dist: OpenCV distortion coefficients, or None for a pinhole.
    """
    out = np.zeros((height, width), bool)
    v = np.asarray(vertices_cam, float)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if has_distortion(dist) and len(f):
        v, f = _split_for_distortion(v, f, K)
    front = v[:, 2] > 1e-6
    uv = np.zeros((len(v), 2))
    uv[front] = project(v[front], K, dist)
    f = f[front[f].all(axis=1)]
    tri = uv[f]  # (F, 3, 2)
    x0, y0, x1, y1, x2, y2 = (tri[:, i // 2, i % 2] for i in range(6))
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    u_lo = np.maximum(np.ceil(np.minimum(np.minimum(x0, x1), x2)), 0)
    u_hi = np.minimum(np.floor(np.maximum(np.maximum(x0, x1), x2)), width - 1)
    v_lo = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2)), 0)
    v_hi = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2)), height - 1)
    keep = (np.abs(area) >= 1e-12) & (u_lo <= u_hi) & (v_lo <= v_hi)
    cols = np.where(keep, u_hi - u_lo + 1, 0).astype(np.int64)
    rows = np.where(keep, v_hi - v_lo + 1, 0).astype(np.int64)
    counts = cols * rows
    ends = np.cumsum(counts)
    start = 0
    while start < len(f):
        stop = int(np.searchsorted(ends, ends[start] - counts[start] + _RASTER_CHUNK, side="right"))
        stop = max(stop, start + 1)
        k = np.arange(start, stop)
        n = counts[k]
        idx = np.repeat(k, n)
        offset = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        xs = u_lo[idx] + offset % cols[idx]
        ys = v_lo[idx] + offset // cols[idx]
        a = area[idx]
        w0 = ((x1[idx] - xs) * (y2[idx] - ys) - (x2[idx] - xs) * (y1[idx] - ys)) / a
        w1 = ((x2[idx] - xs) * (y0[idx] - ys) - (x0[idx] - xs) * (y2[idx] - ys)) / a
        inside = (w0 >= 0) & (w1 >= 0) & (1 - w0 - w1 >= 0)
        out[ys[inside].astype(np.int64), xs[inside].astype(np.int64)] = True
        start = stop
    return out


# Candidate pixels tested per step of rasterize_silhouette (bounds its memory to ~100 MB).
_RASTER_CHUNK = 1 << 20
# Longest projected edge of a triangle drawn through a distorting lens: a calibrated lens bends
# a 4 px chord by far less than a pixel.
_DISTORTED_EDGE_PX = 4.0


def _split_for_distortion(v: np.ndarray, f: np.ndarray, K: np.ndarray):
    """(vertices, faces) of the mesh subdivided until each edge spans at most ``_DISTORTED_EDGE_PX``
    pixels at the mesh's nearest depth (a pinhole estimate: the distortion scales it little)."""
    import trimesh

    z = v[f.ravel(), 2]
    z = z[z > 1e-6]
    if not len(z):
        return v, f
    max_edge = _DISTORTED_EDGE_PX * float(z.min()) / float(max(K[0, 0], K[1, 1]))
    vs, fs = trimesh.remesh.subdivide_to_size(v, f, max_edge=max_edge, max_iter=12)
    return np.asarray(vs, float), np.asarray(fs, np.int64)
