"""The depth sensor's output as the dataset stores it: the uint16 image and the record's entry.

``depth_sensor/<split>/<id>.png`` holds what the ``[depth_sensor]`` measured in the units of
``depth/`` (value * ``depth_scale_mm`` = mm, 0 = invalid), registered to the RGB camera; the
image record names it (``depth_sensor_file``) and the sensor (``depth_sensor``: kind, profile and
every number the profile gave), so a dataset says what made its depth without its preset.
"""

from __future__ import annotations

import numpy as np

from ..config.depth_profiles import profile_for, profile_record

__all__ = ["sensor_depth_png", "sensor_record", "decode_sensor_depth", "depth_picture", "VALID_SHARE_MIN",
           "INVALID_COLOUR"]

# A sensor image with fewer valid pixels than this is not a plausible measurement of a bin
# (the checker's bound: a sensor that lost the floor and the pile is a broken simulation).
VALID_SHARE_MIN = 0.05
# Pictures of a depth image show invalid pixels in this colour (no depth value is drawn in it).
INVALID_COLOUR = (200, 0, 200)


def sensor_depth_png(depth_m: np.ndarray, depth_scale_mm: float) -> np.ndarray:
    """(H, W) uint16 PNG values of a sensor depth (m, 0 = invalid); depths past the format's range are invalid."""
    d = np.asarray(depth_m, dtype=np.float64)
    v = np.rint(np.where(np.isfinite(d) & (d > 0), d * 1000.0 / depth_scale_mm, 0.0))
    return np.where((v > 0) & (v <= 65535), v, 0).astype(np.uint16)


def decode_sensor_depth(values: np.ndarray, depth_scale_mm: float) -> np.ndarray:
    """(H, W) float32 metres of stored uint16 values; 0 stays 0 (invalid)."""
    return (np.asarray(values, dtype=np.float32) * np.float32(depth_scale_mm / 1000.0)).astype(np.float32)


def sensor_record(depth_cfg) -> dict:
    """The image record's ``depth_sensor`` entry for a ``[depth_sensor]`` section (kind not ideal)."""
    profile = profile_for(depth_cfg)
    return {"kind": depth_cfg.kind, "profile": profile.name, "ambient_light": depth_cfg.ambient_light,
            "profile_numbers": profile_record(profile)}


def depth_picture(depth_m: np.ndarray, near_m: float | None = None, far_m: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 picture of a depth image: near white, far black, invalid (<= 0) magenta.

    ``near_m`` and ``far_m`` default to the 1st and 99th percentiles of the valid depths, so two
    pictures drawn with the same bounds (ideal and sensor) compare pixel for pixel.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    if near_m is None or far_m is None:
        lo, hi = np.percentile(d[valid], [1, 99]) if valid.any() else (0.0, 1.0)
        near_m = lo if near_m is None else near_m
        far_m = hi if far_m is None else far_m
    v = np.clip((np.where(valid, d, far_m) - near_m) / max(far_m - near_m, 1e-6), 0.0, 1.0)
    g = np.rint(255 * (1.0 - v)).astype(np.uint8)
    out = np.stack([g, g, g], axis=-1)
    out[~valid] = INVALID_COLOUR
    return out
