"""What a real camera adds to the renderer's perfect pinhole image, in the order light meets it.

A detector trained on noiseless, perfectly focused, perfectly balanced images learns to
rely on what a robot cell's camera never delivers. Each effect here models one physical
stage and is set by one ``[sensor]`` key:

1. defocus (the lens): every pixel is blurred by a disc as wide as its thin-lens circle of
   confusion, ``c = (f / N) * |d - s| / d * f / (s - f)`` on the sensor, for depth ``d``
   (the depth pass), focus distance ``s``, focal length ``f`` and f-number ``N``;
2. vignetting (the lens): ``1 - k (1 - cos^4 theta)``, theta the angle off the optical axis;
3. sensor noise: the pixel collects ``L * full_well / gain`` electrons for linear signal L,
   Poisson-distributed (shot noise), plus Gaussian read noise; so the variance in linear
   units is ``gain / full_well * L + (gain * read_noise / full_well)^2``;
4. white-balance error (the camera's processing): red and blue gains drawn around 1;
5. JPEG compression (the transport), through Pillow and back.

Everything works on the stored 8-bit image: it is taken to linear light with the sRGB
transfer function (exact for the Standard view transform), changed, and encoded back. Only
the RGB changes; masks, depth and annotations come from the geometry and stay as they are.
All draws come from the image's own seed, so a resumed run gives the same bytes.
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["apply_camera_effects", "circle_of_confusion_px", "defocus", "vignette", "sensor_noise",
           "white_balance_gains", "jpeg_roundtrip", "srgb_decode", "srgb_encode", "MAX_BLUR_RADIUS_PX"]

MAX_BLUR_RADIUS_PX = 12.0  # discs wider than this are cut to it (far out of focus: f/1.4 at close range)
_RADIUS_STEP_PX = 0.5  # blur radii are rendered at these steps and blended between


def srgb_decode(rgb8: np.ndarray) -> np.ndarray:
    """8-bit sRGB to linear light, float64 in [0, 1] (IEC 61966-2-1)."""
    c = rgb8.astype(np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear light to 8-bit sRGB, clipped and rounded."""
    c = np.clip(linear, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


def circle_of_confusion_px(depth_m: np.ndarray, focus_m: float, f_number: float, focal_mm: float,
                           pixel_mm: float) -> np.ndarray:
    """Thin-lens circle of confusion, diameter in pixels, for each depth (m)."""
    f = focal_mm / 1000.0
    if f_number <= 0 or focus_m <= f:
        return np.zeros_like(depth_m, dtype=np.float64)
    d = np.maximum(depth_m.astype(np.float64), f * 1.001)
    c_m = (f / f_number) * np.abs(d - focus_m) / d * f / (focus_m - f)
    return c_m * 1000.0 / pixel_mm


def _disc_kernel(radius: float) -> np.ndarray:
    """A normalised disc of ``radius`` px, each weight the disc's area over that pixel (8 x 8 samples)."""
    half = int(np.ceil(radius + 0.5))
    sub = (np.arange(8) + 0.5) / 8 - 0.5
    offsets = np.arange(-half, half + 1)
    xs = (offsets[:, None] + sub[None, :]).ravel()
    inside = (xs[:, None] ** 2 + xs[None, :] ** 2) <= radius ** 2
    k = inside.reshape(2 * half + 1, 8, 2 * half + 1, 8).mean(axis=(1, 3))
    return k / k.sum()


def _convolve(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """(H, W, C) image convolved with a small 2D kernel through the FFT, edges mirrored."""
    r = kernel.shape[0] // 2
    padded = np.pad(image, ((r, r), (r, r), (0, 0)), mode="reflect")
    h, w = padded.shape[:2]
    k = np.zeros((h, w))
    k[:kernel.shape[0], :kernel.shape[1]] = kernel
    k = np.roll(k, (-r, -r), axis=(0, 1))
    spectrum = np.fft.rfft2(k)[..., None]
    out = np.fft.irfft2(np.fft.rfft2(padded, axes=(0, 1)) * spectrum, s=(h, w), axes=(0, 1))
    return out[r:r + image.shape[0], r:r + image.shape[1]]


def defocus(linear: np.ndarray, coc_px: np.ndarray) -> np.ndarray:
    """Blur each pixel by a disc of diameter ``coc_px`` (per pixel), gathering from the image
    blurred at fixed radii and blending the two nearest (a layered depth of field)."""
    radius = np.clip(coc_px / 2.0, 0.0, MAX_BLUR_RADIUS_PX)
    top = float(radius.max())
    if top < 0.25:  # a disc under half a pixel wide leaves a pixel's value as it is
        return linear
    levels = np.arange(0.0, top + _RADIUS_STEP_PX, _RADIUS_STEP_PX)
    pos = radius / _RADIUS_STEP_PX
    lo = np.floor(pos).astype(int)
    t = (pos - lo)[..., None]
    out = np.zeros_like(linear)
    blurred_prev = None
    for k, r in enumerate(levels):
        blurred = linear if r < 0.25 else _convolve(linear, _disc_kernel(r))
        sel_lo, sel_hi = lo == k, lo == k - 1
        out[sel_lo] += ((1 - t) * blurred)[sel_lo]
        out[sel_hi] += (t * blurred)[sel_hi]
        blurred_prev = blurred
    top_sel = lo >= len(levels) - 1  # at the largest level: no level above to blend with
    out[top_sel] = blurred_prev[top_sel]
    return out


def vignette(shape: tuple, focal_px: float, strength: float, centre: tuple | None = None) -> np.ndarray:
    """(H, W) falloff ``1 - strength * (1 - cos^4 theta)`` about the optical axis, at ``centre``
    (x, y) px (None: the image centre, where an uncalibrated camera's principal point is)."""
    h, w = shape[:2]
    cx, cy = ((w - 1) / 2, (h - 1) / 2) if centre is None else centre
    y, x = np.mgrid[0:h, 0:w]
    r2 = (x - cx) ** 2 + (y - cy) ** 2
    cos4 = (focal_px ** 2 / (focal_px ** 2 + r2)) ** 2
    return 1.0 - strength * (1.0 - cos4)


def sensor_noise(linear: np.ndarray, rng: np.random.Generator, full_well_e: float, gain: float,
                 read_noise_e: float) -> np.ndarray:
    """Poisson shot noise and Gaussian read noise of a sensor at ``gain``, in linear units.

    The white level (1.0) is ``full_well_e / gain`` electrons; the result is not clipped.
    """
    white = full_well_e / gain  # electrons at linear 1
    electrons = rng.poisson(np.clip(linear, 0.0, None) * white).astype(np.float64)
    if read_noise_e > 0:
        electrons += rng.normal(0.0, read_noise_e, electrons.shape)
    return electrons / white


def white_balance_gains(rng: np.random.Generator, error: float) -> np.ndarray:
    """(3,) channel gains: red and blue log-normal around 1 with standard deviation ``error``, green 1."""
    if error <= 0:
        return np.ones(3)
    r, b = np.exp(rng.normal(0.0, error, 2))
    return np.array([r, 1.0, b])


def jpeg_roundtrip(rgb8: np.ndarray, quality: int) -> np.ndarray:
    """The image after a JPEG of ``quality`` (Pillow's defaults otherwise: 4:2:0 chroma) and back."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb8).save(buf, format="JPEG", quality=int(quality))
    buf.seek(0)
    with Image.open(buf) as im:
        return np.asarray(im.convert("RGB")).copy()


def apply_camera_effects(rgb8: np.ndarray, depth_m: np.ndarray, camera, sensor, seed: int) -> np.ndarray:
    """The rendered image as the configured camera would deliver it.

    Args:
        rgb8: (H, W, 3) uint8 display-referred render.
        depth_m: (H, W) float distance to the camera plane, m; inf where no surface.
        camera: the image's :class:`~.sampling.CameraSpec` (focal length, sensor width).
        sensor: :class:`~.config.SensorConfig`.
        seed: the image's seed; every draw (gain, focus, white balance, noise) comes from it.

    Returns:
        (H, W, 3) uint8.
    """
    if not sensor.enabled:
        return rgb8
    rng = np.random.default_rng([int(seed), 29])
    gain = sensor.gain.sample(rng)
    focus = sensor.focus_distance_m.sample(rng)
    wb = white_balance_gains(rng, sensor.white_balance_error)
    h, w = rgb8.shape[:2]
    pixel_mm = camera.sensor_width_mm / camera.width
    linear = srgb_decode(rgb8)
    if sensor.f_number > 0:
        finite = np.isfinite(depth_m) & (depth_m > 0) & (depth_m < 1e9)
        if finite.any():
            depth = np.where(finite, depth_m, depth_m[finite].max())
            if focus <= 0:
                focus = float(np.median(depth[finite]))
            linear = defocus(linear, circle_of_confusion_px(depth, focus, sensor.f_number, camera.focal_mm,
                                                            pixel_mm))
    if sensor.vignetting > 0:
        # A calibrated camera's optical axis is its principal point (distortion left out: a shading estimate).
        K = camera.K() if getattr(camera, "calibrated_K", None) is not None else None
        centre = None if K is None else (float(K[0, 2]), float(K[1, 2]))
        linear = linear * vignette((h, w), camera.focal_mm / pixel_mm, sensor.vignetting, centre)[..., None]
    if sensor.noise:
        linear = sensor_noise(linear, rng, sensor.full_well_e, gain, sensor.read_noise_e)
    out = srgb_encode(linear * wb)
    if sensor.jpeg_quality > 0:
        out = jpeg_roundtrip(out, sensor.jpeg_quality)
    return out
