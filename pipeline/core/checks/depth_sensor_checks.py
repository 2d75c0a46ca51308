"""The checker's judgement of the depth sensor's images (``depth_sensor/``), one check of ``CHECKS``.

A dataset whose preset simulates a sensor (``[depth_sensor] kind`` not ideal) gives every image
a ``depth_sensor_file`` and a ``depth_sensor`` entry naming the kind and profile; the file must
be there, decode as a 16-bit image of the RGB image's size and be a plausible measurement of
the same view: enough valid pixels (``depth_sensor.VALID_SHARE_MIN``), and where both the
sensor and the ideal depth have a value, a median difference below ``REGISTRATION_TOL_M`` (a
sensor image of another view, shifted, or in other units fails). A dataset without a sensor
must not name one. With ``depth_sensor.write_ir_pair`` an active-stereo image also lists its two
IR images (``ir_files``: 8-bit grey, one size, hashed) and their ``ir_K`` and ``ir_baseline_m``.
"""

from __future__ import annotations

import os

import numpy as np

from ..folder.dataset import DatasetView, read_dataset_config
from ..sensors.depth_sensor import VALID_SHARE_MIN
from ..base.fileio import U16_MODES, read_image_checked

__all__ = ["check_depth_sensor", "REGISTRATION_TOL_M"]

# Median |sensor - ideal| over pixels both measure: a real sensor's noise and biases stay
# well under it (the Azure Kinect's systematic error bound is 11 mm + 0.1 % of distance).
REGISTRATION_TOL_M = 0.02


def _read_u16(path: str, rel: str, size: tuple | None = None):
    """(values, problems): a 16-bit PNG's values as int64, or None and what is wrong with it."""
    problems, _, arr = read_image_checked(path, rel, U16_MODES, "a 16-bit depth image", size, pixels=True)
    return (None if problems else arr.astype(np.int64)), problems


def _sensor_config(view: DatasetView):
    """The dataset's ``[depth_sensor]`` section, or None where its config.toml cannot be read."""
    try:
        cfg, _ = read_dataset_config(view.root, paths_must_exist=False)
    except Exception:  # the files check names a missing or bad config.toml
        return None
    return cfg.depth_sensor


def _check_ir_pair(root: str, split: str, im: dict, wanted: bool | None) -> list[str]:
    """An active-stereo image's IR pair (``depth_sensor.write_ir_pair``): two 8-bit grey images of one
    size, hashed, with their 3x3 intrinsics and baseline; none where the preset writes none."""
    where = f"{split} image {im.get('id')}"
    files = im.get("ir_files")
    if files is None:
        return [f"{where}: no ir_files although the preset's depth_sensor.write_ir_pair is true"] if wanted else []
    if wanted is False:
        return [f"{where}: names ir_files but the preset's depth_sensor.write_ir_pair is false"]
    if not (isinstance(files, list) and len(files) == 2 and all(isinstance(f, str) for f in files)):
        return [f"{where}: ir_files is not [left, right] paths"]
    K = np.asarray(im.get("ir_K"), dtype=object)
    out = [] if K.shape == (3, 3) and isinstance(im.get("ir_baseline_m"), (int, float)) else \
        [f"{where}: ir_K is not a 3x3 matrix or ir_baseline_m is not a number"]
    digests = im.get("sha256")
    sizes = []
    for rel in files:
        if isinstance(digests, dict) and rel not in digests:
            out.append(f"{where}: sha256 has no entry for {rel}")
        path = os.path.join(root, rel)
        if not os.path.isfile(path):
            out.append(f"{where}: IR image {rel} is missing")
            continue
        problems, size, _ = read_image_checked(path, rel, ("L",), "an 8-bit grey IR image")
        out += problems
        if size is not None:
            sizes.append(size)
    if len(sizes) == 2 and sizes[0] != sizes[1]:
        out.append(f"{where}: the IR images are {sizes[0]} and {sizes[1]} px, not one size")
    return out


def _check_image(root: str, split: str, im: dict, kind: str | None) -> list[str]:
    where = f"{split} image {im.get('id')}"
    rel = im.get("depth_sensor_file")
    if kind == "ideal" or (kind is None and rel is None):
        return [f"{where}: names a depth_sensor_file ({rel}) but the preset's depth_sensor.kind is ideal"] \
            if rel is not None else []
    if not isinstance(rel, str) or not rel:
        return [f"{where}: no depth_sensor_file although the preset's depth_sensor.kind is {kind!r}"]
    sensor = im.get("depth_sensor")
    if not (isinstance(sensor, dict) and isinstance(sensor.get("profile"), str)):
        return [f"{where}: no depth_sensor entry naming the sensor's kind and profile"]
    out = []
    if kind is not None and sensor.get("kind") != kind:
        out.append(f"{where}: depth_sensor.kind is {sensor.get('kind')!r}, the preset's is {kind!r}")
    digests = im.get("sha256")
    if isinstance(digests, dict) and rel not in digests:
        out.append(f"{where}: sha256 has no entry for {rel}")
    path = os.path.join(root, rel)
    if not os.path.isfile(path):
        return out + [f"{where}: depth_sensor_file {rel} is missing"]
    values, problems = _read_u16(path, rel, (im.get("width"), im.get("height")))
    if problems:
        return out + problems
    valid = values > 0
    share = float(valid.mean())
    if share < VALID_SHARE_MIN:
        out.append(f"{rel}: only {100 * share:.1f} % of its pixels are valid (a sensor's view of a bin has at "
                   f"least {100 * VALID_SHARE_MIN:.0f} %)")
    ideal_rel, scale = im.get("depth_file"), im.get("depth_scale_mm")
    ideal_path = os.path.join(root, ideal_rel) if isinstance(ideal_rel, str) else ""
    if os.path.isfile(ideal_path) and isinstance(scale, (int, float)) and scale > 0:
        ideal, _ = _read_u16(ideal_path, ideal_rel)
        if ideal is not None and ideal.shape == values.shape:
            both = valid & (ideal > 0)
            if both.any():
                med = float(np.median(np.abs(values[both] - ideal[both]))) * scale / 1000.0
                if med > REGISTRATION_TOL_M:
                    out.append(f"{rel}: differs from {ideal_rel} by a median {1000 * med:.1f} mm where both have "
                               f"depth (more than {1000 * REGISTRATION_TOL_M:.0f} mm: not the same view, or "
                               f"not in depth_scale_mm units)")
    return out


def check_depth_sensor(view: DatasetView) -> list[str]:
    """Every image of a sensor dataset has a decodable, registered, plausible depth_sensor_file (and
    its IR pair where the preset writes one)."""
    ds = _sensor_config(view)
    kind = None if ds is None else ds.kind
    wanted = None if ds is None else ds.write_ir_pair
    return [v for split, im, _ in view.each_image()
            for v in _check_image(view.root, split, im, kind) + _check_ir_pair(view.root, split, im, wanted)]
