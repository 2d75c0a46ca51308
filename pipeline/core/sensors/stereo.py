"""Active stereo's pure half: the projector's dot pattern, the IR pair's rectified geometry,
OpenCV's semi-global matcher, disparity to depth, and registration into the RGB camera.

An active-stereo camera (RealSense D4xx, Ensenso) is two identical infrared cameras side by
side, already rectified by the device (parallel optical axes, same K, the right camera at
``+baseline`` along the left camera's x axis), and a projector between them that throws a
fixed random dot pattern on the scene so that even a blank surface has texture to match.
The Blender layer (``pipeline/blender/ir_stereo.py``) renders what the two cameras see; this
module turns the two images into depth exactly as a device's pipeline would: match, reject
where the match is ambiguous or left and right disagree, triangulate, then reproject the
left camera's depth into the RGB camera (the device's "align to colour"), z-buffered, with
0 wherever no IR pixel lands. Every failure therefore comes from the images: a glass bottle
that shows the floor behind it, a can that mirrors the projector away, a shadow the
projector cannot reach, a black surface that returns no dots.

Camera frames here are OpenCV's (x right, y down, z forward), metres; pixel centres sit on
integers (``pipeline.core.camera.geometry.intrinsics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StereoRig", "rig_from_profile", "ir_window", "window_intrinsics", "projector_tangents",
           "dot_pattern", "expose_ir", "match_disparity", "refine_subpixel", "disparity_to_depth", "register_to_rgb",
           "plane_fit_rms"]


@dataclass(frozen=True)
class StereoRig:
    """A rectified IR pair and its projector.

    Attributes:
        width_px: the IR cameras' full image width, px.
        height_px: their full image height, px.
        fx_px: their focal length, px (square pixels, principal point at the image centre).
        baseline_m: the right camera's offset along the left camera's +x, m.
        left_in_rgb_m: (x, y, z) position of the left IR camera in the RGB camera's frame, m
            (the IR cameras are oriented as the RGB camera is, as on a D4xx module).
        projector_in_left_m: (x, y, z) position of the projector in the left IR camera's frame, m.
        min_depth_m: nearest depth the device reports, m (closer is invalid).
        max_depth_m: farthest depth it reports, m.
        num_disparities: disparities searched, px (a multiple of 16, OpenCV's rule).
        block_size: the matching window's side, px (odd).
        dot_count: dots the projector throws over its field of view.
    """

    width_px: int
    height_px: int
    fx_px: float
    baseline_m: float
    left_in_rgb_m: tuple
    projector_in_left_m: tuple
    min_depth_m: float
    max_depth_m: float
    num_disparities: int
    block_size: int
    dot_count: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of either IR camera over its full frame."""
        return np.array([[self.fx_px, 0.0, self.width_px / 2.0 - 0.5],
                         [0.0, self.fx_px, self.height_px / 2.0 - 0.5],
                         [0.0, 0.0, 1.0]])


def rig_from_profile(profile) -> StereoRig:
    """The rig of a depth-sensor profile (``pipeline.core.config.depth_profiles``'s fields, or any
    object with them): focal length from the horizontal field of view and width, the left IR
    camera where ``rgb_offset_m`` (the RGB camera in the left IR frame) puts it."""
    fx = profile.width_px / 2.0 / math.tan(math.radians(profile.hfov_deg) / 2.0)
    rgb = np.asarray(profile.rgb_offset_m, float)
    return StereoRig(width_px=int(profile.width_px), height_px=int(profile.height_px), fx_px=float(fx),
                     baseline_m=float(profile.baseline_m), left_in_rgb_m=tuple(float(v) for v in -rgb),
                     projector_in_left_m=tuple(float(v) for v in profile.projector_offset_m),
                     min_depth_m=float(profile.min_depth_m), max_depth_m=float(profile.max_depth_m),
                     num_disparities=int(profile.num_disparities), block_size=int(profile.block_size),
                     dot_count=int(profile.dot_count))


def ir_window(rig: StereoRig, K_rgb: np.ndarray, rgb_depth: np.ndarray, pad_px: int = 4):
    """The part of the IR frame the RGB image needs: inclusive box (x0, y0, x1, y1), or None.

    The RGB camera's surfaces (``rgb_depth``: (H, W) z-depth in metres, inf or 0 where none)
    are projected into the left IR camera; the box holds them plus ``pad_px`` and the
    matching window, and reaches ``num_disparities`` further left, because the matcher finds
    no disparity for a left pixel whose match would lie left of the right image's edge.
    Rendering only this box costs what the RGB image's share of the IR field of view costs.
    """
    H, W = rgb_depth.shape
    ok = np.isfinite(rgb_depth) & (rgb_depth > 0)
    if not ok.any():
        return None
    # Every 4th pixel and the frame's border are plenty for a bounding box.
    step = np.zeros((H, W), bool)
    step[::4, ::4] = True
    step[[0, -1], :] = step[:, [0, -1]] = True
    v, u = np.nonzero(ok & step)
    z = rgb_depth[v, u].astype(float)
    K = np.asarray(K_rgb, float)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    pts = pts - np.asarray(rig.left_in_rgb_m)
    pts = pts[pts[:, 2] > 1e-6]
    if not len(pts):
        return None
    Ki = rig.K
    x = Ki[0, 0] * pts[:, 0] / pts[:, 2] + Ki[0, 2]
    y = Ki[1, 1] * pts[:, 1] / pts[:, 2] + Ki[1, 2]
    margin = pad_px + rig.block_size // 2
    x0 = int(math.floor(x.min())) - margin - rig.num_disparities
    x1 = int(math.ceil(x.max())) + margin
    y0, y1 = int(math.floor(y.min())) - margin, int(math.ceil(y.max())) + margin
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, rig.width_px - 1), min(y1, rig.height_px - 1)
    if x0 > x1 or y0 > y1:
        return None
    return x0, y0, x1, y1


def window_intrinsics(K: np.ndarray, box) -> np.ndarray:
    """K of the image cut to inclusive box ``box`` (x0, y0, x1, y1): the principal point moves."""
    Kw = np.array(K, float)
    Kw[0, 2] -= box[0]
    Kw[1, 2] -= box[1]
    return Kw


def projector_tangents(rig: StereoRig, margin: float = 1.05) -> tuple:
    """(tan of the half horizontal, tan of the half vertical) field of view the projector
    covers: the IR cameras' own, ``margin`` wider, as on a D4xx module whose projector field
    of view matches its imagers'."""
    tx = (rig.width_px / 2.0) / rig.fx_px * margin
    ty = (rig.height_px / 2.0) / rig.fx_px * margin
    return tx, ty


def dot_pattern(width: int, height: int, dot_count: int, seed: int, sigma_px: float = 0.7) -> np.ndarray:
    """A projector's random dot pattern: (height, width) float32 in [0, 1], row 0 at the top.

    One dot per cell of a jittered grid (a device's pattern is pseudo-random but has no
    large empty patches, which a uniform draw would leave), each a Gaussian spot of
    ``sigma_px`` pattern pixels.
    """
    rng = np.random.default_rng(seed)
    aspect = width / height
    ny = max(1, int(round(math.sqrt(dot_count / aspect))))
    nx = max(1, int(round(dot_count / ny)))
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny))
    cx = (gx.ravel() + rng.uniform(0.1, 0.9, gx.size)) * width / nx
    cy = (gy.ravel() + rng.uniform(0.1, 0.9, gy.size)) * height / ny
    img = np.zeros((height, width), np.float32)
    r = int(math.ceil(3 * sigma_px))
    offs = np.arange(-r, r + 1)
    for dy in offs:
        for dx in offs:
            px = np.floor(cx).astype(int) + dx
            py = np.floor(cy).astype(int) + dy
            keep = (px >= 0) & (px < width) & (py >= 0) & (py < height)
            d2 = (px + 0.5 - cx) ** 2 + (py + 0.5 - cy) ** 2
            np.maximum.at(img, (py[keep], px[keep]), np.exp(-d2[keep] / (2 * sigma_px ** 2)).astype(np.float32))
    return img


def expose_ir(radiance: np.ndarray, rng: np.random.Generator, scale: float | None = None,
              full_well_e: float = 6000.0, read_noise_e: float = 4.0, white_percentile: float = 99.0):
    """An IR camera's 8-bit image of linear ``radiance`` ((H, W) float): (uint8 image, scale).

    Auto exposure puts the ``white_percentile`` of the radiance at 90 % of white (``scale``
    given: that exposure instead, so both cameras of a pair share the left one's, as the
    device's do); each pixel's electron count is Poisson (shot noise) plus Gaussian read
    noise, then quantised. Brighter than white saturates at 255.
    """
    r = np.asarray(radiance, np.float64)
    if scale is None:
        level = float(np.percentile(r, white_percentile))
        scale = 0.9 / level if level > 0 else 1.0
    electrons = np.clip(r * scale, 0.0, 2.0) * full_well_e
    noisy = rng.poisson(electrons).astype(np.float64) + rng.normal(0.0, read_noise_e, r.shape)
    return np.clip(np.rint(noisy / full_well_e * 255.0), 0, 255).astype(np.uint8), scale


def match_disparity(left: np.ndarray, right: np.ndarray, num_disparities: int, block_size: int,
                    uniqueness_ratio: int = 10, max_lr_diff_px: int = 1, speckle_window_px: int = 100,
                    speckle_range_px: int = 2) -> np.ndarray:
    """Semi-global matching of a rectified uint8 pair: (H, W) float32 disparity of the left
    image in pixels (1/16-pixel subpixel steps), NaN where the matcher rejects.

    OpenCV's StereoSGBM with the device's knobs: ``num_disparities`` searched from 0, a
    ``block_size`` window with the usual smoothness penalties (8 and 32 times the window's
    area), a match rejected when its cost is not ``uniqueness_ratio`` % below the runner-up
    (uniqueness), when the right image's own best match lands more than ``max_lr_diff_px``
    away (left-right consistency), or when it sits in a speckle smaller than
    ``speckle_window_px`` pixels. Subpixel disparity comes from the cost parabola's minimum.
    """
    import cv2

    if num_disparities % 16 or num_disparities <= 0:
        raise ValueError(f"num_disparities {num_disparities} is not a positive multiple of 16")
    if block_size % 2 == 0 or block_size < 1:
        raise ValueError(f"block_size {block_size} is not odd")
    area = block_size * block_size
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disparities, blockSize=block_size,
                                 P1=8 * area, P2=32 * area, disp12MaxDiff=max_lr_diff_px,
                                 uniquenessRatio=uniqueness_ratio, speckleWindowSize=speckle_window_px,
                                 speckleRange=speckle_range_px, preFilterCap=31, mode=cv2.STEREO_SGBM_MODE_SGBM)
    raw = sgbm.compute(np.ascontiguousarray(left, np.uint8), np.ascontiguousarray(right, np.uint8))
    disp = raw.astype(np.float32) / 16.0
    disp[raw <= 0] = np.nan  # OpenCV writes (minDisparity - 1) * 16 where it rejects
    return disp


def refine_subpixel(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, window_px: int,
                    iterations: int = 4) -> np.ndarray:
    """Subpixel refinement of ``disparity`` ((H, W) float, NaN invalid): (H, W) float32, NaN where
    the refinement moved a disparity by more than a pixel.

    SGBM's subpixel step fits a parabola to a cost that is V-shaped near its minimum, which
    pulls disparities towards whole pixels ("pixel locking": a plane comes out as terraces,
    its depth off by a distance-dependent bias). A few Lucas-Kanade steps on the images
    themselves remove it: warp the right image by the current disparity, and move each
    disparity by the Gaussian-weighted (``window_px`` wide) least-squares shift that best
    aligns the warped right image with the left one. (A 3-tap derivative underestimates the
    slope of pixel-sized dots, so one step overshoots; the steps alternate around the answer
    and four land within a few hundredths of a pixel of it.)
    """
    import cv2

    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    H, W = L.shape
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    start = np.nan_to_num(np.asarray(disparity, np.float32))
    d = start.copy()
    gl = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    sigma = window_px / 4.0
    for _ in range(iterations):
        warped = cv2.remap(R, xs - d, ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        g = 0.5 * (gl + cv2.Sobel(warped, cv2.CV_32F, 1, 0, ksize=3) / 8.0)
        num = cv2.GaussianBlur(g * (L - warped), (0, 0), sigma)
        den = cv2.GaussianBlur(g * g, (0, 0), sigma)
        d = d + np.clip(-num / np.maximum(den, 1e-4), -0.5, 0.5)
    ok = np.isfinite(disparity) & (np.abs(d - start) <= 1.0)
    return np.where(ok, d, np.nan).astype(np.float32)


def disparity_to_depth(disparity: np.ndarray, fx_px: float, baseline_m: float, min_depth_m: float,
                       max_depth_m: float) -> np.ndarray:
    """z = f B / d: (H, W) float32 metres, 0 where the disparity is invalid or the depth out of range."""
    d = np.asarray(disparity, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = fx_px * baseline_m / d
    ok = np.isfinite(z) & (d > 0) & (z >= min_depth_m) & (z <= max_depth_m)
    return np.where(ok, z, 0.0).astype(np.float32)


# Samples that land on one RGB pixel belong to its front surface when they lie within this share
# of the nearest one's depth (3 cm at 1 m: well above the matcher's noise, below the depth steps
# between a bin's objects).
FRONT_SHARE = 0.03


def register_to_rgb(depth_ir: np.ndarray, K_ir: np.ndarray, left_in_rgb_m, K_rgb: np.ndarray, width: int,
                    height: int) -> np.ndarray:
    """Reproject the left IR camera's depth into the RGB camera: (height, width) float32 z-depth
    in metres of the RGB camera, 0 where no IR pixel lands.

    Each valid IR pixel is lifted to 3D, moved into the RGB frame (the cameras share their
    orientation; ``left_in_rgb_m`` is the IR camera's position there) and splatted onto the
    RGB pixel it projects to, as a block as large as an IR pixel appears there. Where several
    land on one RGB pixel, the front surface wins (those within ``FRONT_SHARE`` of the nearest
    depth: a z-buffer, so a surface hidden from the RGB camera does not show through the one in
    front), and of those the sample that lands nearest the pixel's centre gives the depth: one
    measurement, as the device's own alignment keeps, not the nearest of many noisy ones (which
    would pull a downsampled depth towards the camera).
    """
    K_ir, K_rgb = np.asarray(K_ir, float), np.asarray(K_rgb, float)
    v, u = np.nonzero(depth_ir > 0)
    z = depth_ir[v, u].astype(np.float64)
    p = np.stack([(u - K_ir[0, 2]) / K_ir[0, 0] * z, (v - K_ir[1, 2]) / K_ir[1, 1] * z, z], 1)
    p = p + np.asarray(left_in_rgb_m, float)
    p = p[p[:, 2] > 1e-6]
    x = K_rgb[0, 0] * p[:, 0] / p[:, 2] + K_rgb[0, 2]
    y = K_rgb[1, 1] * p[:, 1] / p[:, 2] + K_rgb[1, 2]
    zr = p[:, 2]
    n = max(1, int(math.ceil(K_rgb[0, 0] / K_ir[0, 0] - 1e-9)))  # an IR pixel's width in RGB pixels
    base_x = np.rint(x - (n - 1) / 2.0).astype(np.int64)
    base_y = np.rint(y - (n - 1) / 2.0).astype(np.int64)
    pix, depth, dist = [], [], []
    for dy in range(n):
        for dx in range(n):
            px, py = base_x + dx, base_y + dy
            keep = (px >= 0) & (px < width) & (py >= 0) & (py < height)
            pix.append(py[keep] * width + px[keep])
            depth.append(zr[keep])
            dist.append((px[keep] - x[keep]) ** 2 + (py[keep] - y[keep]) ** 2)
    pix, depth, dist = np.concatenate(pix), np.concatenate(depth), np.concatenate(dist)
    nearest = np.full(height * width, np.inf)
    np.minimum.at(nearest, pix, depth)
    front = depth <= nearest[pix] * (1.0 + FRONT_SHARE)
    pix, depth, dist = pix[front], depth[front], dist[front]
    order = np.lexsort((dist, pix))  # by pixel, then by distance to its centre
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    out = np.zeros(height * width)
    out[pix[order][first]] = depth[order][first]
    return out.reshape(height, width).astype(np.float32)


def plane_fit_rms(values: np.ndarray, mask: np.ndarray) -> tuple:
    """(RMS of the residuals from the least-squares plane a*u + b*v + c through ``values`` over
    ``mask``, number of pixels): Intel's plane-fit RMS error, on depth or on disparity (a
    plane's disparity is exactly linear in the pixel coordinates)."""
    v, u = np.nonzero(mask)
    if len(u) < 3:
        return float("nan"), int(len(u))
    A = np.stack([u, v, np.ones_like(u)], 1).astype(np.float64)
    b = values[v, u].astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(np.sqrt(np.mean((A @ coef - b) ** 2))), int(len(u))
