"""Typed scene and dataset configuration, loaded strictly from TOML presets.

One frozen dataclass tree describes everything a run needs. Presets are partial:
a key left out keeps the default below, so ``presets/default.toml`` documents every
field while ``quick.toml`` lists only what it changes. Loading is strict: an unknown
key, a wrong type or an out-of-range value raises :class:`ConfigError` naming the
file and the key (``section.key``); the TOML reading, ``--set`` parsing and writing are
the shared machinery in ``strict_toml.py``.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass, field

from . import strict_toml
from .strict_toml import (ConfigError, apply_sets, check_number, dump_tables, read_toml, sections,
                          tables_to_dataclasses)

__all__ = [
    "ConfigError", "Range", "IntRange", "Shares", "Weights", "BinConfig", "ObjectsConfig", "PhysicsConfig",
    "CameraConfig", "LightingConfig", "RenderConfig", "SensorConfig", "DepthSensorConfig", "OutputConfig",
    "OcclusionConfig", "SceneConfig",
    "load_preset", "DEFAULTS_MARKER", "config_from_dict", "config_to_dict", "dump_toml", "FAMILIES",
    "DEFAULT_FAMILIES", "HDRI_NAMES", "MATERIAL_KINDS", "apply_overrides", "check_override", "field_docs",
]

# Procedural object families (see pipeline/core/scene/assets.py) and the studio-light HDRIs
# that ship inside every Blender build and bpy wheel.
FAMILIES = ("can", "bottle", "box", "jar", "mug", "cup", "tube", "pouch", "carton", "tall_bottle", "canister",
            "slim_box")
# The long families (carton, tall_bottle, canister, slim_box) are opt-in: presets/vita_simdata.toml uses them.
DEFAULT_FAMILIES = FAMILIES[:8]
HDRI_NAMES = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")
MATERIAL_KINDS = ("plastic", "metal", "cardboard", "wood", "rubber")


@dataclass(frozen=True)
class Range:
    """A closed interval sampled uniformly; TOML ``[lo, hi]`` or a single number."""

    lo: float
    hi: float

    def sample(self, rng) -> float:
        return float(self.lo if self.lo == self.hi else rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class IntRange:
    """An inclusive integer interval; TOML ``[lo, hi]`` or a single integer."""

    lo: int
    hi: int

    def sample(self, rng) -> int:
        return int(rng.integers(self.lo, self.hi + 1))


class Shares(tuple):
    """Percent of instances per occlusion bin (low, medium, high), summing to 100; TOML
    ``[43.5, 33.69, 22.81]``, or ``[]`` for none."""

    BINS = 3


class Weights(tuple):
    """Relative weights, one per entry of a list it goes with (``[objects] family_weights``);
    TOML ``[2, 3, 3, 2]``, or ``[]`` for all alike."""


def _f(default, doc: str, lo=None, hi=None, choices=None, each=None, path=None):
    """A dataclass field with its unit/doc and its validation bounds (``path``: "file" for a file
    name relative to the preset, which the add-on picks with a file browser)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "each": each, "path": path}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for defaults")
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class BinConfig:
    inner_length_m: Range = _f(Range(0.42, 0.50), "inner size along the camera's x axis, m", 0.05, 5.0)
    inner_width_m: Range = _f(Range(0.32, 0.40), "inner size along the camera's y axis, m", 0.05, 5.0)
    wall_height_m: Range = _f(Range(0.12, 0.18), "height of the walls above the floor, m", 0.01, 2.0)
    wall_thickness_m: float = _f(0.012, "thickness of the walls and floor, m", 0.001, 0.2)
    materials: tuple = _f(("plastic", "cardboard", "metal"), "material kinds drawn at random for the bin",
                          each=MATERIAL_KINDS)


@dataclass(frozen=True)
class ObjectsConfig:
    count: IntRange = _f(IntRange(15, 20), "objects dropped per bin (inclusive range)", 1, 200)
    families: tuple = _f(DEFAULT_FAMILIES, "procedural families to draw from; empty for user meshes only",
                         each=FAMILIES)
    family_weights: Weights = _f(Weights(), "relative weight of each family in families, in its order (then one "
                                            "for the user meshes when mesh_dir is set): an instance draws its "
                                            "family by weight, then one of its models; [] = every model alike",
                                 0.0, 1000.0)
    models_per_family: int = _f(6, "distinct models per family and split; train and val are disjoint",
                                1, 1000)
    mesh_dir: str = _f("", "folder of user meshes (obj, stl, ply, glb, gltf, off; sub-folders and BOP model "
                           "folders too), relative to the preset; empty for none")
    mesh_units: str = _f("m", "unit of the user mesh files, kept as their real size: m, cm or mm; fit scales "
                              "each into mesh_size_m instead (BOP model folders are mm unless fit)",
                         choices=("m", "cm", "mm", "fit"))
    mesh_size_m: Range = _f(Range(0.06, 0.16), "with mesh_units = fit: the longest side of each user mesh "
                                               "is drawn from this range, m", 0.005, 2.0)
    scale_jitter: float = _f(0.0, "each user-mesh instance is scaled by a factor drawn from "
                                  "[1 - scale_jitter, 1 + scale_jitter]; 0 keeps the exact size", 0.0, 0.5)
    family_scale: Range = _f(Range(1.0, 1.0), "each procedural-family instance is scaled by a factor drawn "
                                              "from this range (object-size spread); 1 keeps the models' size",
                             0.1, 10.0)
    labels: bool = _f(True, "printed labels on cans, bottles, jars, tubes, boxes, cartons and pouches (text, "
                            "logos, barcodes, colour fields, pictures; one design per model, train and val "
                            "designs apart); false paints plain colour bands instead")
    looks: str = _f("own", "user mesh looks: own (the file's texture, PBR material or vertex colours; "
                           "random where it has none), random, or mix", choices=("own", "random", "mix"))
    own_look_share: float = _f(0.5, "with looks = mix: share of user-mesh instances that keep their own look",
                               0.0, 1.0)
    max_faces: int = _f(200000, "user meshes with more faces are decimated to this many (a warning names "
                                "the file)", 100, 10**8)
    categories: str = _f("object", "COCO categories: object (one, class-agnostic), family (a procedural "
                                   "family; user meshes are one 'user' family), folder (a user mesh's "
                                   "sub-folder of mesh_dir) or model (one per model)",
                         choices=("object", "family", "folder", "model"))
    val_fraction: float = _f(0.3, "share of user meshes reserved for the validation split", 0.0, 0.9)
    collision: str = _f("convex_hull", "collision shape for convex items: convex_hull or mesh",
                        choices=("convex_hull", "mesh"))
    concave_collision: str = _f("convex_hull", "collision shape for concave items (mugs, cups): "
                                               "convex_hull or mesh", choices=("convex_hull", "mesh"))
    min_visible_px: int = _f(1, "objects with fewer visible pixels are left out of the annotations",
                             0, 10**7)


@dataclass(frozen=True)
class PhysicsConfig:
    drop_height_m: Range = _f(Range(0.05, 0.25), "height of the lowest spawn layer above the rim, m",
                              0.0, 5.0)
    spawn_spacing_m: float = _f(0.005, "extra clearance between spawned objects' bounding spheres, m",
                                0.0, 1.0)
    fps: int = _f(60, "simulation frames per second", 10, 1000)
    substeps: int = _f(5, "rigid-body substeps per frame (fewer lets fast items tunnel through walls)",
                       1, 100)
    solver_iterations: int = _f(10, "constraint solver iterations per substep", 1, 200)
    max_frames: int = _f(400, "frame limit if objects never settle", 2, 100000)
    settle_frames: int = _f(15, "window over which net motion must stay below the thresholds, frames",
                            1, 1000)
    linear_threshold_m_s: float = _f(0.01, "speed below which an object counts as at rest, m/s",
                                     0.0, 10.0)
    angular_threshold_rad_s: float = _f(0.2, "angular speed below which an object counts as at rest, "
                                             "rad/s", 0.0, 100.0)
    linear_damping: float = _f(0.1, "fraction of linear velocity lost per second", 0.0, 1.0)
    angular_damping: float = _f(0.3, "fraction of angular velocity lost per second", 0.0, 1.0)
    friction: Range = _f(Range(0.4, 0.8), "surface friction coefficient", 0.0, 10.0)
    restitution: Range = _f(Range(0.0, 0.2), "bounciness (0 = none)", 0.0, 1.0)
    density_kg_m3: Range = _f(Range(300.0, 1200.0), "density of user meshes with their own non-metal look "
                                                    "(material unknown), kg/m^3; other objects use their "
                                                    "material's density", 1.0, 30000.0)
    drop_order: str = _f("random", "drop pattern: random, or largest_first (the objects with the largest "
                                   "footprint are spawned in the lowest layer and land first, smaller ones "
                                   "fall on top of them)",
                         choices=("random", "largest_first"))
    spawn_spread: float = _f(1.0, "drop pattern: objects are dropped over this fraction of the bin opening "
                                  "(each axis); smaller piles them up in the middle", 0.05, 1.0)
    upright: float = _f(0.0, "drop pattern: share of the objects spawned in their standing pose (a can on "
                             "its base, a box on its largest face, turned at random about the vertical) "
                             "instead of a random orientation; dropped from low, they mostly land standing",
                        0.0, 1.0)
    waves: int = _f(1, "drop pattern: the objects fall in this many waves, each released once the "
                       "previous ones have settled (later waves land on an uneven pile); 1 drops "
                       "them all at once", 1, 50)
    max_penetration_m: float = _f(0.002, "after settling no object may lie deeper than this inside the "
                                         "bin or another object, measured on the exported meshes", 0.0, 0.1)
    repair_rounds: int = _f(2, "times a scene whose objects sink in is repaired: the sunken objects are "
                               "removed and the rest settle again", 0, 10)


@dataclass(frozen=True)
class CameraConfig:
    height_m: Range = _f(Range(0.85, 1.0), "camera height above the bin floor, m", 0.05, 50.0)
    xy_jitter_m: float = _f(0.02, "camera offset from the bin centre, uniform in each axis, m", 0.0, 5.0)
    tilt_jitter_deg: float = _f(3.0, "deviation of the optical axis from straight down, deg", 0.0, 45.0)
    roll_deg: Range = _f(Range(-5.0, 5.0), "rotation about the optical axis, deg", -360.0, 360.0)
    focal_length_mm: Range = _f(Range(30.0, 35.0), "lens focal length, mm", 1.0, 1000.0)
    sensor_width_mm: float = _f(36.0, "sensor width, mm (square pixels)", 1.0, 200.0)
    width_px: int = _f(640, "image width, px (with a calibration: the file's, which a preset may repeat but "
                            "not contradict)", 8, 16384)
    height_px: int = _f(480, "image height, px (with a calibration: the file's)", 8, 16384)
    views_per_scene: int = _f(1, "camera poses rendered of each dropped scene, each its own image and "
                                 "annotations (the scene is built and settled once per drop)", 1, 1000)
    calibration: str = _f("", "a calibrated camera: OpenCV FileStorage YAML/JSON (calibrateCamera's camera_matrix, "
                              "distortion_coefficients, image_width, image_height) or a ROS camera_info YAML, "
                              "relative to the preset; the images get exactly its K, distortion and size "
                              "(focal_length_mm is then unused); empty: the pinhole of focal_length_mm", path="file")
    distortion: str = _f("apply", "with a calibration: apply (the images, masks and depth carry the lens "
                                  "distortion, as the real camera's do) or undistorted (pinhole images with the "
                                  "file's K; the record's distortion_applied says which)",
                         choices=("apply", "undistorted"))
    label_supersampling: int = _f(2, "with a calibration Blender cannot render directly (a distortion to apply, "
                                     "fx != fy): the visible ids, amodal masks and ideal depth are rendered at this "
                                     "many times the canvas resolution per axis and each stored pixel takes the "
                                     "nearest sample, so a mask edge lies within 0.5 / N px of the exact ray (1: "
                                     "half a pixel, N^2 times cheaper label renders)", 1, 4)


@dataclass(frozen=True)
class LightingConfig:
    hdris: tuple = _f(HDRI_NAMES, "studio-light HDRIs shipped with Blender, drawn at random; empty for "
                                  "a plain grey world", each=HDRI_NAMES)
    hdri_strength: Range = _f(Range(0.3, 1.0), "world light strength", 0.0, 100.0)
    area_lights: IntRange = _f(IntRange(1, 3), "area lights above the bin (inclusive range)", 0, 16)
    area_power_w: Range = _f(Range(40.0, 200.0), "power per area light, W", 0.0, 1e6)
    area_size_m: Range = _f(Range(0.2, 0.8), "edge length of each square area light, m", 0.001, 50.0)
    area_height_m: Range = _f(Range(0.8, 1.6), "area light height above the bin floor, m", 0.05, 50.0)
    area_offset_m: float = _f(0.6, "area light horizontal offset from the bin centre, uniform, m",
                              0.0, 50.0)
    color_temperature_k: Range = _f(Range(3500.0, 7500.0), "area light colour temperature, K",
                                    1000.0, 40000.0)


@dataclass(frozen=True)
class RenderConfig:
    samples: int = _f(64, "Cycles samples per pixel for the photoreal image (the most, with adaptive sampling)",
                      1, 100000)
    adaptive_threshold: float = _f(0.05, "Cycles adaptive-sampling noise threshold; 0 disables it",
                                   0.0, 1.0)
    adaptive_min_samples: int = _f(14, "samples every pixel gets before adaptive sampling may stop it; "
                                      "Cycles checks every 16 samples, first at the next multiple of 16 "
                                      "above this (14: 16, 16: 32); 0 = Cycles' automatic choice", 0, 100000)
    denoise: bool = _f(True, "run OpenImageDenoise on the photoreal image")
    denoise_passes: str = _f("albedo_normal", "guide passes the denoiser reads: albedo_normal, albedo or none",
                             choices=("albedo_normal", "albedo", "none"))
    denoise_prefilter: str = _f("accurate", "denoising of the guide passes themselves: accurate, fast or none",
                                choices=("accurate", "fast", "none"))
    denoise_quality: str = _f("high", "OpenImageDenoise quality: high, balanced or fast",
                              choices=("high", "balanced", "fast"))
    fallback_samples: int = _f(1024, "samples per pixel instead, where the Blender build has no "
                                     "OpenImageDenoise (denoise = true)", 1, 100000)
    fallback_adaptive_threshold: float = _f(0.01, "adaptive-sampling threshold instead, where the build "
                                                  "has no OpenImageDenoise; 0 disables it", 0.0, 1.0)
    max_bounces: int = _f(8, "maximum light bounces for the photoreal image", 0, 1024)
    light_tree: bool = _f(False, "Cycles' light tree: sample the lights by their estimated influence on each "
                                 "point; with an HDRI world and a few lamps it loses more of the world's light on "
                                 "glossy surfaces, and pixels stopped at 16 samples smear dark glossy floors")
    clamp_indirect: float = _f(20.0, "clamp of indirect light per sample (fewer fireflies, a little "
                                     "darker); 0 = none", 0.0, 1e6)
    caustics: bool = _f(True, "reflective and refractive caustics (light paths from glossy surfaces onto "
                              "diffuse ones)")
    filter_glossy: float = _f(1.0, "blur of sharp glossy reflections seen after a bounce (fewer fireflies, "
                                   "slightly softer indirect highlights; 1 is Cycles' default); 0 = none",
                              0.0, 10.0)
    path_guiding: bool = _f(False, "Cycles' path guiding on the CPU: learns where indirect light comes from "
                                   "(less noise per sample in a bin lit through its opening, more time per sample)")
    sampling_pattern: str = _f("blue_noise", "Cycles' sampling pattern: blue_noise spreads each pixel's error "
                                             "as fine-grained noise the denoiser removes best (Blender 4.2+); "
                                             "tabulated_sobol is Blender's factory scene's (the pipeline's "
                                             "before)", choices=("blue_noise", "tabulated_sobol"))
    world_map_px: int = _f(2048, "width of the importance map Cycles samples the HDRI world by (its height is "
                                "half): a larger map finds a small bright light in the HDRI, less noise per "
                                "sample for a little sync time", 64, 16384)
    view_transform: str = _f("standard", "how scene light becomes the stored sRGB image: standard (the sRGB curve: "
                                         "true colours, bright light clips), agx or filmic (highlights roll off, "
                                         "colours desaturate), khronos_pbr_neutral",
                             choices=("standard", "agx", "filmic", "khronos_pbr_neutral"))
    look: str = _f("none", "the view transform's look: none, punchy (AgX), high_contrast or low_contrast",
                   choices=("none", "punchy", "high_contrast", "low_contrast"))
    exposure: float = _f(-5.0, "exposure before the view transform, stops (-1 halves the light); -5 keeps the "
                               "default lights' bins from clipping under standard (benchmarks/colour.py)",
                         -10.0, 10.0)
    gamma: float = _f(1.0, "extra display gamma after the view transform; 1 = none", 0.1, 5.0)
    sharp_edge_deg: float = _f(30.0, "faces meeting at more than this angle show a sharp edge (a box's sides, a "
                                     "can's rim); across smaller angles a surface shades smooth; a mesh file's own "
                                     "normals are kept", 0.0, 180.0)
    device: str = _f("auto", "auto (GPU where Blender finds one), cpu or gpu",
                     choices=("auto", "cpu", "gpu"))
    threads: int = _f(0, "CPU render threads; 0 = all cores", 0, 1024)
    amodal_method: str = _f("single_pass", "single_pass (all amodal masks from one extra render) or "
                                           "per_object (one render per object, the reference)",
                            choices=("single_pass", "per_object"))


@dataclass(frozen=True)
class SensorConfig:
    """What the camera adds to the rendered image (pipeline/core/sensors/camera_effects.py), drawn per
    image from its seed; the masks and annotations never change."""

    enabled: bool = _f(True, "apply the camera effects below to the RGB image (false: the renderer's image as "
                             "it is)")
    noise: bool = _f(True, "sensor noise: each pixel's electron count is Poisson (shot noise, growing as the "
                           "square root of the signal in linear light) plus Gaussian read noise, at the gain")
    full_well_e: float = _f(10000.0, "electrons a pixel collects at the white level at unit gain", 1.0, 1e7)
    gain: Range = _f(Range(1.0, 2.0), "analogue gain, drawn per image: the white level is reached with "
                                      "full_well_e / gain electrons, so shot and read noise grow with it", 0.01, 1000.0)
    read_noise_e: float = _f(2.5, "read noise, electrons rms, added to every pixel (the noise floor in the "
                                  "shadows)", 0.0, 1e5)
    f_number: float = _f(8.0, "defocus: the lens's f-number; a point off the focus distance blurs into a disc "
                              "as wide as its thin-lens circle of confusion, from the depth pass; 0 = a pinhole "
                              "(everything sharp)", 0.0, 128.0)
    focus_distance_m: Range = _f(Range(0.0, 0.0), "distance the lens is focused at, drawn per image, m; 0 = the "
                                                  "median depth of the image (the bin's floor and the pile)",
                                 0.0, 100.0)
    vignetting: float = _f(0.25, "vignetting: share of the natural cos^4 falloff towards the corners the lens "
                                 "shows (0 = none, 1 = a simple lens's full cos^4 law)", 0.0, 1.0)
    white_balance_error: float = _f(0.03, "white-balance error: the red and blue gains of each image are drawn "
                                          "log-normally around the right ones with this standard deviation; "
                                          "0 = none", 0.0, 1.0)
    jpeg_quality: int = _f(0, "JPEG compression: the RGB goes through a JPEG of this quality (1-100) and back, "
                              "its 8x8 blocks and chroma subsampling kept (the file stays PNG); 0 = none "
                              "(industrial cameras stream raw pixels)", 0, 100)


@dataclass(frozen=True)
class DepthSensorConfig:
    """The depth camera beside the RGB one (``[sensor]`` is the RGB camera's sensor): what it
    measures is written to ``depth_sensor/`` beside the ideal ``depth/`` (kind ideal writes
    nothing extra); its numbers come from a profile (``pipeline/core/config/depth_profiles.py``)."""

    kind: str = _f("ideal", "ideal (the renderer's exact depth only), tof (a time-of-flight camera: Azure "
                            "Kinect-like) or active_stereo (two IR cameras and a dot projector: RealSense-like)",
                   choices=("ideal", "tof", "active_stereo"))
    profile: str = _f("", "a built-in profile (azure_kinect_nfov_unbinned, realsense_d435, ensenso_n35) or a "
                          "profile .toml file, relative to the preset; empty = the kind's default "
                          "(azure_kinect_nfov_unbinned for tof, realsense_d435 for active_stereo)", path="file")
    ambient_light: float = _f(0.0, "ambient infrared at the sensor's wavelength, as a multiple of the sensor's own "
                                   "illumination on the profile's reference target at 1 m: it adds shot noise "
                                   "(tof) and washes out the pattern (active_stereo); 0 = a dark cell", 0.0, 1000.0)
    write_ir_pair: bool = _f(False, "active_stereo: also write the two IR images (ir/<split>/<id>_left.png, "
                                    "_right.png)")


@dataclass(frozen=True)
class OutputConfig:
    num_train: int = _f(3, "images in the train split", 0, 10**7)
    num_val: int = _f(1, "images in the val split", 0, 10**7)
    seed: int = _f(0, "master seed; the same preset and seed give the same dataset", 0, 2**63 - 1)
    depth_scale_mm: float = _f(0.1, "depth PNG unit: stored value * depth_scale_mm = depth in mm",
                               0.001, 100.0)


@dataclass(frozen=True)
class OcclusionConfig:
    """An occlusion distribution the run reaches over the dataset (pipeline/core/targets/occlusion_target.py)."""

    target: Shares = _f(Shares(), "shares of the instances per occlusion bin, low / medium / high, percent "
                                  "summing to 100 (the paper's ViTA-SimData: [43.5, 33.69, 22.81]); each drop "
                                  "is chosen among candidate drops by their masks; [] = no target, the "
                                  "physics' own distribution", 0.0, 100.0)
    edges: Range = _f(Range(0.2, 0.5), "occlusion rates where low ends and medium begins, and where medium ends "
                                       "and high begins (fractions; the paper's 0.2 and 0.5)", 0.001, 0.999)
    candidates: int = _f(4, "with a target: candidate drops whose masks are rendered per kept drop (the "
                            "photoreal render runs for the kept one only); more reach further and cost more",
                         1, 64)
    group: int = _f(8, "with a target: consecutive drops of the plan chosen together, so that their pooled "
                       "distribution meets the target (a shard takes whole groups; more: closer, and more masks "
                       "rendered before a group's first photoreal image)", 1, 64)
    calibration_drops: int = _f(40, "with a target: mask-only drops rendered once before the run to predict what "
                                    "it reaches (a target predicted to miss is refused); more: a closer "
                                    "prediction", 4, 100000)
    tolerance: float = _f(3.0, "with a target: largest gap per bin, percentage points, between the target and "
                               "the prediction (larger is refused before any photoreal render) or the dataset "
                               "(larger is reported as missed, exit 1)", 0.0, 100.0)
    like: str = _f("", "the annotation file the target was read from (render.py --occlusion-like FILE sets it "
                       "and target; a record, not read again); empty when the target was typed")


@sections
class SceneConfig:
    """The whole run: every section of a preset."""

    bin: BinConfig
    objects: ObjectsConfig
    physics: PhysicsConfig
    camera: CameraConfig
    lighting: LightingConfig
    render: RenderConfig
    sensor: SensorConfig
    depth_sensor: DepthSensorConfig
    output: OutputConfig
    occlusion: OcclusionConfig

    def replace(self, **sections) -> "SceneConfig":
        """A copy with ``section={field: value}`` overrides applied and validated."""
        data = config_to_dict(self)
        for name, values in sections.items():
            data.setdefault(name, {}).update(values)
        return config_from_dict(data, source="<override>")


def _hints(cls):
    return typing.get_type_hints(cls)


def _convert(value, hint, meta, where: str):
    """Check one TOML value against a field's type and bounds; return the typed value."""
    def bad(msg):
        raise ConfigError(f"{where}: {msg}")

    def number(v, integral):
        return check_number(v, integral, where, meta.get("lo"), meta.get("hi"))

    if hint in (Range, IntRange):
        integral = hint is IntRange
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                bad(f"expected [min, max], got {value!r}")
            lo, hi = (number(v, integral) for v in value)
        else:
            lo = hi = number(value, integral)
        if lo > hi:
            bad(f"min {lo} > max {hi}")
        return hint(lo, hi)
    if hint is Shares:
        if not isinstance(value, (list, tuple)):
            bad(f"expected [low, medium, high] percentages or [], got {value!r}")
        if not value:
            return Shares()
        if len(value) != Shares.BINS:
            bad(f"expected {Shares.BINS} percentages (low, medium, high) or [], got {len(value)}: {list(value)!r}")
        shares = Shares(number(v, False) for v in value)
        if abs(sum(shares) - 100.0) > 0.5:
            bad(f"the shares {list(shares)!r} add up to {sum(shares):g} %, expected 100")
        return shares
    if hint is Weights:
        if not isinstance(value, (list, tuple)):
            bad(f"expected a list of weights or [], got {value!r}")
        weights = Weights(number(v, False) for v in value)
        if weights and not all(w > 0 for w in weights):
            bad(f"every weight must be above 0, got {list(weights)!r} (leave a family out of families instead)")
        return weights
    if hint is bool:
        if not isinstance(value, bool):
            bad(f"expected true or false, got {value!r}")
        return value
    if hint in (int, float):
        return number(value, hint is int)
    if hint is str:
        if not isinstance(value, str):
            bad(f"expected a string, got {type(value).__name__} {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            bad(f"{value!r} is not one of {', '.join(meta['choices'])}")
        return value
    if hint is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            bad(f"expected a list of strings, got {value!r}")
        for v in value:
            if meta.get("each") and v not in meta["each"]:
                bad(f"{v!r} is not one of {', '.join(meta['each'])}")
        if len(set(value)) != len(value):
            bad(f"duplicate entries in {list(value)!r}")
        return tuple(value)
    raise TypeError(f"unsupported field type {hint!r}")


def _convert_field(value, hint, fld, where, section, key):
    return _convert(value, hint, fld.metadata, where)


def check_override(section: str, key: str, value, source: str = "--set"):
    """Validate one value for ``section.key`` alone (an add-on widget, a flag); returns it typed.

    Errors read ``{source} section.key: ...`` for a flag (``--num``), else ``{source}: section.key: ...``.
    """
    return strict_toml._field_value(SceneConfig, section, key, value, source, _convert_field)


def apply_overrides(data: dict, items) -> dict:
    """Apply ``--set SECTION.KEY=VALUE`` items to preset tables, each validated alone (errors name the flag)."""
    return apply_sets(data, items, SceneConfig, _convert_field)


def config_from_dict(data: dict, source: str = "<dict>", base_dir: str | None = None,
                     paths_must_exist: bool = True) -> SceneConfig:
    """Build a validated :class:`SceneConfig` from nested plain data (a parsed preset).

    Args:
        data: ``{section: {key: value}}``; missing keys keep their defaults.
        source: the file name used in error messages.
        base_dir: folder that relative paths (``objects.mesh_dir``) are resolved against.
        paths_must_exist: refuse a ``mesh_dir`` that is not a folder (False: a dataset's
            record of a run on another machine).
    """
    cfg = tables_to_dataclasses(data, SceneConfig, source, _convert_field)
    obj = cfg.objects
    if obj.mesh_dir:
        path = os.path.join(base_dir or ".", obj.mesh_dir)  # join keeps an absolute mesh_dir as is
        if paths_must_exist and not os.path.isdir(path):
            raise ConfigError(f"{source}: objects.mesh_dir: folder {path!r} does not exist")
        cfg = dataclasses.replace(cfg, objects=dataclasses.replace(obj, mesh_dir=os.path.abspath(path)))
    if cfg.camera.calibration:
        cfg = _with_calibration(cfg, data.get("camera") or {}, source, base_dir, paths_must_exist)
    cfg = _resolve_depth_sensor(cfg, source, base_dir, paths_must_exist)
    _check_cross_fields(cfg, source)
    return cfg


def _resolve_depth_sensor(cfg: SceneConfig, source: str, base_dir: str | None, paths_must_exist: bool):
    """Make a profile file's path absolute and read the profile now, so a bad one is refused before
    anything renders (ConfigError naming ``depth_sensor.profile``)."""
    from .depth_profiles import AVAILABLE_KINDS, is_profile_path, profile_for

    ds = cfg.depth_sensor
    if ds.profile and is_profile_path(ds.profile):
        ds = dataclasses.replace(ds, profile=os.path.abspath(os.path.join(base_dir or ".", ds.profile)))
        cfg = dataclasses.replace(cfg, depth_sensor=ds)
    if ds.kind not in AVAILABLE_KINDS:
        raise ConfigError(f"{source}: depth_sensor.kind: {ds.kind!r} is not available in this build (it "
                          f"simulates {', '.join(AVAILABLE_KINDS)})")
    if ds.write_ir_pair and ds.kind != "active_stereo":
        raise ConfigError(f"{source}: depth_sensor.write_ir_pair: only an active_stereo sensor has an IR pair "
                          f"(kind is {ds.kind!r})")
    if ds.kind == "ideal" and ds.profile:
        raise ConfigError(f"{source}: depth_sensor.profile: {ds.profile!r} is set but depth_sensor.kind is "
                          f"'ideal' (no sensor is simulated); set kind = tof or active_stereo, or leave "
                          f"profile empty")
    if paths_must_exist or not is_profile_path(ds.profile):
        try:
            profile_for(ds)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
    return cfg


def _with_calibration(cfg: SceneConfig, given: dict, source: str, base_dir, paths_must_exist: bool) -> SceneConfig:
    """``cfg`` with ``camera.calibration`` resolved against ``base_dir`` and the image size the file's.

    A ``width_px`` / ``height_px`` the preset sets must be the file's: a camera calibrated at
    one size does not describe another.
    """
    from .calibration import load_calibration
    from ..camera.distortion import DistortionError, check_lens
    from ..camera.geometry import has_distortion

    cam = cfg.camera
    path = os.path.abspath(os.path.join(base_dir or ".", cam.calibration))
    cam = dataclasses.replace(cam, calibration=path)
    if not paths_must_exist:
        return dataclasses.replace(cfg, camera=cam)  # a dataset's record: its size is written out
    if not os.path.isfile(path):
        raise ConfigError(f"{source}: camera.calibration: file {path!r} does not exist")
    cal = load_calibration(path)
    for key, theirs in (("width_px", cal.width), ("height_px", cal.height)):
        if key in given and given[key] != theirs:
            raise ConfigError(f"{source}: camera.{key} = {given[key]} contradicts the calibration {path}, whose "
                              f"image is {cal.width}x{cal.height} px; leave camera.{key} out (the file sets it)")
    if cam.distortion == "apply" and has_distortion(cal.dist):
        try:
            check_lens(cal.K, cal.dist, cal.width, cal.height)
        except DistortionError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    return dataclasses.replace(cfg, camera=dataclasses.replace(cam, width_px=cal.width, height_px=cal.height))


def _check_cross_fields(cfg: SceneConfig, source: str) -> None:
    obj = cfg.objects
    if not obj.families and not obj.mesh_dir:
        raise ConfigError(f"{source}: objects.families is empty and no objects.mesh_dir is set: nothing to drop")
    want = len(obj.families) + (1 if obj.mesh_dir else 0)
    if obj.family_weights and len(obj.family_weights) != want:
        raise ConfigError(f"{source}: objects.family_weights: {len(obj.family_weights)} weights for {len(obj.families)} "
                          f"families{' and the user meshes' if obj.mesh_dir else ''}; give {want} (in the order of "
                          f"objects.families{', then the user meshes' if obj.mesh_dir else ''}) or []")
    if cfg.output.num_train + cfg.output.num_val == 0:
        raise ConfigError(f"{source}: output.num_train and output.num_val are both 0: nothing to render")
    e = cfg.occlusion.edges
    if not e.lo < e.hi:
        raise ConfigError(f"{source}: occlusion.edges: the low|medium edge {e.lo:g} must be below the medium|high "
                          f"edge {e.hi:g}")
    r = cfg.render
    if r.look == "punchy" and r.view_transform != "agx":
        # Blender 4.2-5.0 give Punchy to AgX alone; the contrast looks belong to every view transform.
        raise ConfigError(f"{source}: render.look: punchy is a look of the agx view transform only, not of "
                          f"{r.view_transform}; use none, high_contrast or low_contrast, or view_transform = agx")


# The line that makes a preset which sets nothing a deliberate "the built-in defaults".
DEFAULTS_MARKER = "# amodal: defaults"


def load_preset(path: str) -> SceneConfig:
    """Read a TOML preset strictly; relative paths in it are relative to the file.

    A preset that sets no value (0 bytes, only comments or empty tables) is refused, since
    it is far more often a truncated or wrong file than a wish for the defaults; a file that
    means the defaults says so with a ``DEFAULTS_MARKER`` line.
    """
    data = read_toml(path, "preset")
    if all(isinstance(v, dict) and not v for v in data.values()):
        with open(path, encoding="utf-8") as fh:
            deliberate = any(line.strip() == DEFAULTS_MARKER for line in fh)
        if not deliberate:
            raise ConfigError(f"{path}: the preset sets no value (it is empty or only comments); to render the "
                              f"built-in defaults, give it a line {DEFAULTS_MARKER!r} or use presets/default.toml")
    return config_from_dict(data, source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def config_to_dict(cfg: SceneConfig) -> dict:
    """Nested plain data (lists, numbers, strings) that :func:`config_from_dict` reads back."""
    out = {}
    for sec in dataclasses.fields(cfg):
        section = getattr(cfg, sec.name)
        values = {}
        for f in dataclasses.fields(section):
            v = getattr(section, f.name)
            if isinstance(v, (Range, IntRange)):
                v = [v.lo, v.hi]
            elif isinstance(v, tuple):
                v = list(v)
            values[f.name] = v
        out[sec.name] = values
    return out


def dump_toml(cfg: SceneConfig, header: str = "") -> str:
    """The config as a commented TOML preset that :func:`load_preset` reads back exactly."""
    docs = {(sec, key): doc for (sec, key), (doc, *_) in field_docs().items()}
    return dump_tables(config_to_dict(cfg), docs, header)


def field_docs() -> dict:
    """``{(section, key): (doc, lo, hi, choices)}`` for UIs that build widgets from the schema."""
    docs = {}
    for sec in dataclasses.fields(SceneConfig):
        for f in dataclasses.fields(_hints(SceneConfig)[sec.name]):
            m = f.metadata
            docs[(sec.name, f.name)] = (m["doc"], m["lo"], m["hi"], m["choices"] or m["each"])
    return docs
