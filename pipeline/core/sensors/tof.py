"""A time-of-flight depth camera simulated from the render's own passes, pure numpy.

A continuous-wave ToF camera lights the scene from beside its lens and measures, per pixel,
the phase of the light that comes back: the range, amplitude-weighted over every path that
reaches the pixel. What it gets wrong follows from that:

- **noise**: the phase noise is shot noise, so the range noise falls as 1/sqrt(return) and the
  return is albedo * cos(incidence) / range^2 (a white target's noise grows linearly with
  distance: the published Azure Kinect curve). Ambient infrared adds shot noise, not signal.
- **invalid pixels** where the return is too low (dark surfaces, grazing incidence, a specular
  metal turned away from the camera) or saturates the pixel (a specular highlight, too near).
- **flying pixels**: a ToF pixel sees a patch of the scene, so across a depth edge it mixes the
  two surfaces' returns and reports a range between them.
- **multipath**: light that bounces off one surface onto another comes back late; in a concave
  corner (bin wall and floor, objects against each other) it biases the range long.
- **clear glass and PET**: a ToF camera mostly sees through them: it mixes the weak reflection
  of the clear wall with the return of what lies behind it (from a second depth pass without the
  clear objects), so it measures the surface behind, or a depth in between.

The image is simulated on the RGB camera's own rays, so it is registered to the RGB image by
construction (same size and K, z-depth, 0 = invalid): the sensor is modelled as sitting at the
RGB camera's centre with the profile's angular resolution (each ToF pixel integrates a patch as
wide as its own pixel pitch) and field of view (pixels outside it are invalid). The parallax
holes that a real registration from a camera a few centimetres to the side leaves are not
modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ToFSurfaces", "simulate_tof", "tof_noise_sigma_m", "pixel_rays", "specular_return",
           "GLASS_TRANSMITTANCE"]

# Share of the light that crosses a clear wall there and back (two air-glass interfaces per
# crossing, ~4 % Fresnel loss each at n = 1.5): 0.96^4.
GLASS_TRANSMITTANCE = 0.85
# Fresnel reflectance at normal incidence of a dielectric (n = 1.5): ((n - 1) / (n + 1))^2.
DIELECTRIC_F0 = 0.04
# The multipath estimate runs on a grid of about this many points (it is a smooth, low-frequency effect).
_MULTIPATH_POINTS = 1600


@dataclass
class ToFSurfaces:
    """The first surface each RGB pixel sees, from the render's passes.

    Attributes:
        z: (H, W) float z-depth in the camera, m; inf (or <= 0) = no surface.
        normal: (H, W, 3) unit normals in the camera frame (OpenCV axes: x right, y down, z forward).
        albedo: (H, W) diffuse reflectance, 0-1 (the render's diffuse colour, luminance).
        specular: (H, W) specular reflectance at normal incidence, 0-1 (metal: its colour; else ~0.04).
        roughness: (H, W) surface roughness, 0-1 (GGX alpha = roughness^2).
        clear: (H, W) share of the surface that transmits (clear glass or PET), 0-1; None = none.
    """

    z: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    roughness: np.ndarray
    clear: np.ndarray | None = None


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) rays K^-1 [u, v, 1] through the pixel centres (z component 1: range = z * |ray|)."""
    Kinv = np.linalg.inv(np.asarray(K, float))
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ Kinv.T


def specular_return(cos_inc: np.ndarray, specular: np.ndarray, roughness: np.ndarray) -> np.ndarray:
    """The specular lobe's return toward a light beside the lens, in units of a white Lambertian's.

    With the light at the camera the half vector is the view direction, so a GGX lobe returns
    pi * F * D(theta) * G(theta) / (4 cos theta), G the Smith shadowing-masking of the two
    (equal) directions; a Lambertian surface returns albedo * cos theta in the same units.
    """
    a2 = np.maximum(roughness, 0.02) ** 4  # alpha = roughness^2; a floor keeps a mirror finite
    c = np.maximum(cos_inc, 1e-4)
    c2 = c ** 2
    D = a2 / (np.pi * ((a2 - 1.0) * c2 + 1.0) ** 2)
    G1 = 2.0 * c / (c + np.sqrt(a2 + (1.0 - a2) * c2))
    return np.where(cos_inc > 0, np.pi * specular * D * G1 ** 2 / (4.0 * c), 0.0)


def tof_noise_sigma_m(profile, signal_rel: np.ndarray, ambient: float = 0.0) -> np.ndarray:
    """Range noise (1 sigma, m) at a return of ``signal_rel`` times the profile's reference return.

    sigma^2 = floor^2 + k^2 (1 + ambient / s) / s with k^2 = noise_1m^2 - floor^2: shot noise of the
    returned light (and of the ambient light), over a floor no return removes. On the reference
    target at distance d, s = 1 / d^2 and sigma = sqrt(floor^2 + k^2 d^2).
    """
    s = np.maximum(signal_rel, 1e-9)
    k2 = profile.tof_noise_1m_m ** 2 - profile.tof_noise_floor_m ** 2
    return np.sqrt(profile.tof_noise_floor_m ** 2 + k2 * (1.0 + ambient / s) / s)


def _gauss_kernel(sigma: float) -> np.ndarray:
    r = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-r, r + 1, dtype=float)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def _blur(a: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Separable convolution with edge replication (shifted sums: a few taps, no SciPy)."""
    r = len(kernel) // 2
    out = a
    for axis in (0, 1):
        pad = [(0, 0)] * a.ndim
        pad[axis] = (r, r)
        p = np.pad(out, pad, mode="edge")
        n = out.shape[axis]
        acc = np.zeros_like(out)
        for i, w in enumerate(kernel):
            acc += w * np.take(p, np.arange(i, i + n), axis=axis)
        out = acc
    return out


def _returns(s: ToFSurfaces, rays: np.ndarray):
    """(range m, return in 1/m^2, cos incidence, valid) of each pixel's first surface."""
    norm = np.linalg.norm(rays, axis=-1)
    ok = np.isfinite(s.z) & (s.z > 0)
    z = np.where(ok, s.z, 0.0)
    rng_m = z * norm
    view = -rays / norm[..., None]
    cos_inc = np.clip(np.sum(s.normal * view, axis=-1), 0.0, 1.0)
    ret = s.albedo * cos_inc + specular_return(cos_inc, s.specular, s.roughness)
    ret = np.where(ok & (rng_m > 0), ret / np.maximum(rng_m, 1e-6) ** 2, 0.0)
    return rng_m, ret, cos_inc, ok


def _multipath(s: ToFSurfaces, rays: np.ndarray, ok: np.ndarray, rng_m: np.ndarray):
    """Second-bounce return (1/m^2, per unit albedo of the receiving pixel) and its mean half path (m).

    Each point j of a coarse grid is lit by the camera's source and lights every point i it faces
    as a Lambertian patch: i receives rho_j * Omega * cos_i * cos_j / (pi r^2) of the light the
    source gives it directly (the patch area cancels the source's fall-off), over a path
    C -> j -> i -> C of d_j + r + d_i. Visibility between the two points is not tested.
    """
    H, W = s.z.shape
    step = max(1, int(math.ceil(math.sqrt(H * W / _MULTIPATH_POINTS))))
    sl = (slice(step // 2, None, step), slice(step // 2, None, step))
    good = ok[sl]
    P = (rays * np.where(ok, s.z, 0.0)[..., None])[sl][good]
    N = s.normal[sl][good]
    rho = (s.albedo[sl][good]).astype(float)
    d = rng_m[sl][good]
    # Solid angle of one coarse cell: step^2 pixels of 1/f^2 sr each (near the axis).
    omega = step ** 2 * float(np.linalg.norm(np.cross(rays[0, 1] - rays[0, 0], rays[1, 0] - rays[0, 0])))
    # Every pair through (n, 3) x (3, n) products: N_i . (P_j - P_i) = cos_i * r, and so on.
    P32, N32 = P.astype(np.float32), N.astype(np.float32)
    NP = N32 @ P32.T  # [i, j] = N_i . P_j
    a = NP - np.diag(NP)[:, None]  # N_i . (P_j - P_i) = r cos_i
    b = NP.T - np.diag(NP)[None, :]  # N_j . (P_i - P_j) = r cos_j
    sq = np.sum(P32 * P32, axis=1)
    r2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * (P32 @ P32.T), 0.0)
    area = (omega * d ** 2).astype(np.float32)  # a cell's area facing the camera: the closest a patch counts
    w = (a > 0) & (b > 0) & (r2 > 0)
    w = np.where(w, a * b, 0.0) * (rho.astype(np.float32) * omega / np.pi)[None, :]
    w /= np.maximum(r2, 1e-12) * np.maximum(r2, area[None, :])
    gain = w.sum(axis=1, dtype=np.float64)
    path = (w * (d[:, None] + d[None, :] + np.sqrt(r2)).astype(np.float32)).sum(axis=1, dtype=np.float64) / 2.0
    half_path = np.where(gain > 0, path / np.maximum(gain, 1e-30), 0.0)
    full_gain, full_path = np.zeros(good.shape), np.zeros(good.shape)
    full_gain[good], full_path[good] = gain, half_path
    # Back to every pixel: nearest coarse cell (the effect varies slowly across a surface).
    iy = np.minimum(np.arange(H) // step, good.shape[0] - 1)
    ix = np.minimum(np.arange(W) // step, good.shape[1] - 1)
    g = full_gain[iy][:, ix]
    p = full_path[iy][:, ix]
    # A cell the grid missed (no surface at its sample) gives nothing.
    return np.where(ok, g, 0.0), np.where(ok & (p > 0), p, rng_m)


def simulate_tof(profile, surfaces: ToFSurfaces, K: np.ndarray, rng: np.random.Generator,
                 behind: ToFSurfaces | None = None, ambient: float = 0.0) -> np.ndarray:
    """The depth a ToF camera of ``profile`` measures, registered to the RGB camera ``K``.

    Args:
        profile: a ``depth_profiles.DepthSensorProfile`` of kind tof.
        surfaces: the first surface of every RGB pixel.
        K: (3, 3) RGB intrinsics (pixels).
        rng: the image's depth-sensor generator (every draw comes from it).
        behind: the first surface behind the clear objects (a render without them), or None.
        ambient: ``[depth_sensor] ambient_light``, in reference returns.

    Returns:
        (H, W) float32 z-depth, m, 0 = invalid.
    """
    H, W = surfaces.z.shape
    rays = pixel_rays(K, W, H)
    norm = np.linalg.norm(rays, axis=-1)
    ref = profile.tof_reference_albedo  # the reference return: albedo ref at 1 m, normal incidence
    rng1, ret1, _, ok1 = _returns(surfaces, rays)
    parts = [(ret1, rng1)]
    if surfaces.clear is not None and behind is not None:
        c = np.clip(surfaces.clear, 0.0, 1.0)
        rng2, ret2, _, ok2 = _returns(behind, rays)
        # The clear wall returns only its specular reflection (its diffuse colour is ~0).
        parts.append((c * GLASS_TRANSMITTANCE * ret2, rng2))
        ok1 = ok1 | ok2
    if profile.tof_multipath > 0:
        gain, half_path = _multipath(surfaces, rays, ok1 & np.isfinite(surfaces.z), rng1)
        parts.append((profile.tof_multipath * surfaces.albedo * gain, half_path))
    total = sum(p for p, _ in parts)
    weighted = sum(p * r for p, r in parts)
    # A ToF pixel integrates a patch as wide as its pitch; the RGB grid samples it finer (or coarser).
    f_rgb = float(K[0, 0])
    f_tof = (profile.width_px / 2.0) / math.tan(math.radians(profile.hfov_deg) / 2.0)
    footprint_px = max(f_rgb / f_tof, 1e-3)
    kernel = _gauss_kernel(0.5 * footprint_px) if footprint_px > 0.3 else np.array([1.0])
    total_b = _blur(total, kernel)
    rng_meas = np.where(total_b > 0, _blur(weighted, kernel) / np.maximum(total_b, 1e-30), 0.0)
    signal_rel = total_b / ref
    noise = rng.standard_normal((H, W))
    if len(kernel) > 1:  # noise is per ToF pixel: correlated over its footprint, unit variance kept
        noise = _blur(noise, kernel) / math.sqrt(float(np.sum(np.outer(kernel, kernel) ** 2)))
    rng_meas = rng_meas + tof_noise_sigma_m(profile, signal_rel, ambient) * noise
    z = rng_meas / norm
    valid = (total_b > 0) & (signal_rel >= profile.tof_min_return) & (signal_rel <= profile.tof_saturation_return)
    valid &= (z >= profile.min_depth_m) & (z <= profile.max_depth_m)
    # The profile's field of view (a wider RGB camera sees past it).
    tan_x, tan_y = np.abs(rays[..., 0]), np.abs(rays[..., 1])
    valid &= (tan_x <= math.tan(math.radians(profile.hfov_deg) / 2)) & (
        tan_y <= math.tan(math.radians(profile.vfov_deg) / 2))
    return np.where(valid, z, 0.0).astype(np.float32)
