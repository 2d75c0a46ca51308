"""Depth-sensor profiles: the numbers a simulated RGB-D camera's depth is made from.

A profile describes one device mode (``[depth_sensor] profile``): its kind (``tof`` or
``active_stereo``), resolution and field of view, depth range, and the figures its noise model
follows. The built-in profiles below cite, per number, the datasheet or publication it comes
from; a number that is this studio's choice (no source gives it) says so. A user describes
their own device in a TOML file with the same keys (``load_profile`` reads it strictly: an
unknown key, a wrong type or an out-of-range value is a ConfigError naming
``depth_sensor.profile`` and the file).

ToF figures are relative to the profile's *reference return*: a matte target of albedo
``tof_reference_albedo`` at 1 m on the optical axis, at normal incidence. A pixel's return
is albedo * cos(incidence) / distance^2 (plus a specular lobe), divided by the reference's.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

from .strict_toml import ConfigError, check_number, field_values, read_toml

__all__ = ["DepthSensorProfile", "BUILTIN_PROFILES", "DEFAULT_PROFILE", "SENSOR_KINDS", "AVAILABLE_KINDS",
           "load_profile", "profile_for", "is_profile_path", "profile_record", "profile_docs"]

SENSOR_KINDS = ("ideal", "active_stereo", "tof")
# The kinds this build simulates.
AVAILABLE_KINDS = ("ideal", "tof", "active_stereo")


def _p(default, doc: str, lo=None, hi=None):
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi})


@dataclass(frozen=True)
class DepthSensorProfile:
    """One depth-sensor mode. Units are in the names (m, deg, px); see the module docstring."""

    name: str = _p("", "profile name (a built-in's key, or the user's)")
    kind: str = _p("tof", "tof or active_stereo")
    citation: str = _p("", "where the numbers come from (datasheet, publication)")
    width_px: int = _p(640, "depth image width of the device mode, px", 8, 16384)
    height_px: int = _p(480, "depth image height of the device mode, px", 8, 16384)
    hfov_deg: float = _p(75.0, "horizontal field of view of the depth camera, deg", 1.0, 179.0)
    vfov_deg: float = _p(65.0, "vertical field of view of the depth camera, deg", 1.0, 179.0)
    min_depth_m: float = _p(0.5, "nearest depth the device reports, m (nearer: 0 = invalid)", 0.0, 100.0)
    max_depth_m: float = _p(4.0, "farthest depth the device reports, m (farther: 0 = invalid)", 0.01, 1000.0)
    # Active stereo (pipeline/core/sensors/stereo.py, owner: stereo).
    baseline_m: float = _p(0.0, "active stereo: distance between the two IR cameras, m", 0.0, 10.0)
    projector_offset_m: tuple = _p((0.0, 0.0, 0.0), "active stereo: projector position in the left IR "
                                                     "camera's frame (x right, y down, z forward), m")
    rgb_offset_m: tuple = _p((0.0, 0.0, 0.0), "active stereo: the RGB camera's position in the left IR camera's "
                                               "frame, m (the depth is registered to the RGB image; the right IR "
                                               "camera sits at +baseline_m along x)")
    projector_power_w: float = _p(0.15, "active stereo: optical power the projector emits over its field of "
                                        "view, W", 0.0, 100.0)
    dot_count: int = _p(0, "active stereo: dots in the projected pattern", 0, 10**7)
    num_disparities: int = _p(0, "active stereo: disparity search range of the matcher, px (multiple of 16)",
                              0, 4096)
    block_size: int = _p(0, "active stereo: matcher block size, px (odd)", 0, 255)
    subpixel_sigma_px: float = _p(0.0, "active stereo: the device's subpixel disparity error (1 sigma), px",
                                  0.0, 10.0)
    # Time of flight (pipeline/core/sensors/tof.py).
    tof_noise_floor_m: float = _p(0.0, "tof: range noise (1 sigma) that no return removes, m", 0.0, 1.0)
    tof_noise_1m_m: float = _p(0.0, "tof: range noise (1 sigma) on the reference return (albedo "
                                    "tof_reference_albedo, 1 m, normal incidence), m; it grows as "
                                    "1/sqrt(return)", 0.0, 1.0)
    tof_reference_albedo: float = _p(0.8, "tof: albedo of the reference target the noise figures are for",
                                     0.01, 1.0)
    tof_min_return: float = _p(0.0, "tof: a pixel whose return is below this share of the reference return "
                                    "is invalid (dark, grazing, a specular surface turned away)", 0.0, 100.0)
    tof_saturation_return: float = _p(1e9, "tof: a pixel whose return exceeds this multiple of the reference "
                                           "return saturates and is invalid", 0.0, 1e12)
    tof_multipath: float = _p(1.0, "tof: gain of the second-bounce (multipath) return between the scene's "
                                   "surfaces; 0 = none, 1 = the Lambertian estimate", 0.0, 10.0)


_TOF_SPEC = ("Microsoft, Azure Kinect DK hardware specification (learn.microsoft.com/azure/kinect-dk/"
             "hardware-specification): depth mode NFOV unbinned 640x576, FoV 75x65 deg, operating range "
             "0.5-3.86 m, random error std <= 17 mm, systematic error < 11 mm + 0.1 % of distance; noise "
             "versus distance: Tolgyessy et al., 'Evaluation of the Azure Kinect and Its Comparison to Kinect "
             "V1 and Kinect V2', Sensors 21(2):413, 2021, as BlenderProc's postprocessing."
             "add_kinect_azure_noise fits it (0.5 mm base, 1 mm at 1 m)")

BUILTIN_PROFILES = {
    "azure_kinect_nfov_unbinned": DepthSensorProfile(
        name="azure_kinect_nfov_unbinned", kind="tof", citation=_TOF_SPEC,
        width_px=640, height_px=576,            # MS hardware spec, NFOV unbinned
        hfov_deg=75.0, vfov_deg=65.0,           # MS hardware spec, NFOV
        min_depth_m=0.5, max_depth_m=3.86,      # MS hardware spec, NFOV unbinned operating range
        tof_noise_floor_m=0.0005,               # Tolgyessy 2021 via BlenderProc's fit: 0.5 mm base noise
        tof_noise_1m_m=0.001,                   # Tolgyessy 2021 via BlenderProc's fit: 1 mm std at 1 m
        tof_reference_albedo=0.8,               # studio's choice: a white matte board (the paper's target)
        tof_min_return=0.02,                    # studio's choice: albedo 0.016 at 1 m, normal incidence
        tof_saturation_return=8.0,              # studio's choice: white board saturates nearer than 0.35 m
        tof_multipath=1.0),                     # the Lambertian second-bounce estimate, unscaled
    "realsense_d435": DepthSensorProfile(
        name="realsense_d435", kind="active_stereo",
        citation=("Intel RealSense D400 Series Product Family Datasheet (doc. 337029): D435 depth module "
                  "baseline 50 mm, depth FoV 87x58 deg, min-Z 0.28 m at 1280x720, RGB sensor beside the "
                  "left imager; Intel, 'Tuning depth cameras for best performance' (Grunnet-Jepsen et al.): "
                  "848x480 is the D435's best depth resolution, RMS error = z^2 * subpixel / (f * B), "
                  "subpixel 0.08 px typical; librealsense: laser power 0-360 mW, default 150 mW"),
        width_px=848, height_px=480, hfov_deg=87.0, vfov_deg=58.0,   # tuning paper's mode; datasheet FoV
        min_depth_m=0.18, max_depth_m=10.0,     # min-Z scales with f: 0.28 m at 1280x720 -> ~0.18 m at 848;
                                                # max: datasheet's ~10 m
        baseline_m=0.050,                       # datasheet: D435 baseline 50 mm
        projector_offset_m=(0.0275, 0.0, 0.0),  # approximate: the emitter sits between the imagers
        rgb_offset_m=(-0.015, 0.0, 0.0),        # approximate: librealsense's depth-to-colour extrinsics, ~15 mm
        projector_power_w=0.15,                 # librealsense: default laser power 150 mW
        dot_count=12000,                        # studio's choice (no datasheet figure): ~1 dot per 34 px
        num_disparities=128,                    # D4 vision processor's search range (126 disparities)
        block_size=7,                           # studio's choice for StereoSGBM
        subpixel_sigma_px=0.08),                # tuning white paper: typical subpixel RMS
    "ensenso_n35": DepthSensorProfile(
        name="ensenso_n35", kind="active_stereo",
        citation=("IDS Ensenso N35 datasheet: two 1280x1024 cameras, baseline 100 mm, random-dot pattern "
                  "projector between them; sub-millimetre z noise at 0.5-1 m (structured light, industrial)"),
        width_px=1280, height_px=1024, hfov_deg=58.0, vfov_deg=52.0,  # N35 with 6 mm lenses (approximate)
        min_depth_m=0.36, max_depth_m=3.0,      # working range (approximate); 0.36 m = f B / 320 disparities
        baseline_m=0.100,                       # datasheet: 100 mm
        projector_offset_m=(0.05, 0.0, 0.0),    # between the cameras
        rgb_offset_m=(0.0, 0.0, 0.0),           # the N35 has no RGB camera: the studio's RGB image is the left
                                                # camera's view (an external RGB camera is a user profile)
        projector_power_w=0.5,                  # approximate: an LED pattern projector (no datasheet figure)
        dot_count=40000,                        # approximate (no datasheet figure): ~1 dot per 33 px
        num_disparities=320, block_size=7,      # studio's choice for StereoSGBM: z >= 0.36 m
        subpixel_sigma_px=0.03),                # approximate: sub-millimetre at 1 m with B = 0.1 m
}
# The profile each kind uses when ``[depth_sensor] profile`` is empty.
DEFAULT_PROFILE = {"tof": "azure_kinect_nfov_unbinned", "active_stereo": "realsense_d435"}


def is_profile_path(value: str) -> bool:
    """A ``profile`` value names a TOML file (else it is a built-in profile's name)."""
    return value.endswith(".toml") or "/" in value or os.sep in value


def _profile_value(value, hint, fld, where: str, section: str, key: str):
    """One user-profile value checked against its field's type and bounds (``strict_toml.field_values``)."""
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if hint is tuple:
        if not (isinstance(value, list) and len(value) == 3):
            raise ConfigError(f"{where}: expected [x, y, z] in metres, got {value!r}")
        return tuple(check_number(v, False, where) for v in value)
    return check_number(value, hint is int, where, fld.metadata["lo"], fld.metadata["hi"])


def _check(profile: DepthSensorProfile, where: str) -> DepthSensorProfile:
    if profile.kind not in ("tof", "active_stereo"):
        raise ConfigError(f"{where}: kind: {profile.kind!r} is not one of tof, active_stereo")
    if profile.min_depth_m >= profile.max_depth_m:
        raise ConfigError(f"{where}: min_depth_m {profile.min_depth_m} is not below max_depth_m "
                          f"{profile.max_depth_m}")
    if profile.kind == "tof":
        if profile.tof_noise_1m_m < profile.tof_noise_floor_m:
            raise ConfigError(f"{where}: tof_noise_1m_m {profile.tof_noise_1m_m} is below tof_noise_floor_m "
                              f"{profile.tof_noise_floor_m} (the noise at 1 m includes the floor)")
        if profile.tof_saturation_return <= profile.tof_min_return:
            raise ConfigError(f"{where}: tof_saturation_return is not above tof_min_return")
    else:
        for key in ("baseline_m", "num_disparities", "block_size"):
            if getattr(profile, key) <= 0:
                raise ConfigError(f"{where}: {key} must be positive for an active_stereo profile")
        if profile.num_disparities % 16:
            raise ConfigError(f"{where}: num_disparities {profile.num_disparities} is not a multiple of 16")
        if profile.block_size % 2 == 0:
            raise ConfigError(f"{where}: block_size {profile.block_size} is not odd")
    return profile


def _read_user_profile(path: str, where: str) -> DepthSensorProfile:
    data = read_toml(path, "depth-sensor profile")
    values = field_values(data, DepthSensorProfile, lambda key: f"{where}: {key}", _profile_value)
    if "kind" not in values:
        raise ConfigError(f"{where}: no kind (tof or active_stereo)")
    values.setdefault("name", os.path.splitext(os.path.basename(path))[0])
    return DepthSensorProfile(**values)


def load_profile(name_or_path: str, base_dir: str = ".") -> DepthSensorProfile:
    """The built-in profile ``name_or_path``, or the user profile TOML at that path (relative to ``base_dir``).

    Raises:
        ConfigError: naming ``depth_sensor.profile``: an unknown name, a missing or malformed file.
    """
    if is_profile_path(name_or_path):
        path = os.path.join(base_dir or ".", name_or_path)
        where = f"depth_sensor.profile {path}"
        return _check(_read_user_profile(path, where), where)
    if name_or_path not in BUILTIN_PROFILES:
        raise ConfigError(f"depth_sensor.profile: {name_or_path!r} is not a built-in profile "
                          f"({', '.join(BUILTIN_PROFILES)}) nor a path to a profile .toml file")
    return BUILTIN_PROFILES[name_or_path]


def profile_for(depth_cfg, base_dir: str = ".") -> DepthSensorProfile | None:
    """The profile a ``[depth_sensor]`` section (``config.DepthSensorConfig``) uses; None for kind ideal.

    An empty ``profile`` takes the kind's default (``DEFAULT_PROFILE``); a profile of the other
    kind is a ConfigError naming ``depth_sensor.profile``.
    """
    if depth_cfg.kind == "ideal":
        return None
    profile = load_profile(depth_cfg.profile or DEFAULT_PROFILE[depth_cfg.kind], base_dir)
    if profile.kind != depth_cfg.kind:
        raise ConfigError(f"depth_sensor.profile: {profile.name!r} is a profile of kind {profile.kind!r}, but "
                          f"depth_sensor.kind is {depth_cfg.kind!r}")
    return profile


def profile_record(profile: DepthSensorProfile) -> dict:
    """The profile as plain data for an image record's ``depth_sensor`` entry (every number it used)."""
    out = dataclasses.asdict(profile)
    out["projector_offset_m"] = list(profile.projector_offset_m)
    out["rgb_offset_m"] = list(profile.rgb_offset_m)
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in out.items()}


def profile_docs() -> dict:
    """{key: doc} of a profile file's keys, for a user writing one."""
    return {f.name: f.metadata["doc"] for f in dataclasses.fields(DepthSensorProfile)}
