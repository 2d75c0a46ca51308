"""Random scene descriptions: everything Blender needs to build one bin scene, as plain data.

The Blender layer only executes a :class:`SceneSpec`; every random choice is made here
from one ``numpy.random.Generator`` seeded per image, so any process (a resumed run, a
shard on another machine) draws the identical scene for the same preset, seed and image.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..camera.distortion import render_canvas
from ..camera.geometry import has_distortion, intrinsics, look_down_rotation, random_quaternion
from ..config.calibration import load_calibration
from ..config.config import SceneConfig
from .assets import scaled_variant
from .materials import sample_bin_material, sample_density, sample_material

__all__ = ["BinSpec", "ObjectSpec", "CameraSpec", "AreaLightSpec", "LightingSpec", "SceneSpec",
           "image_seed", "view_seed", "candidate_seed", "calibration_seed", "depth_sensor_rng", "sample_scene",
           "sample_camera", "view_camera", "sample_view",
           "spawn_positions", "kelvin_to_rgb"]


@dataclass(frozen=True)
class BinSpec:
    inner_length: float  # m, along world x
    inner_width: float  # m, along world y
    wall_height: float  # m, above the floor's top face at z = 0
    wall_thickness: float  # m
    material: object  # MaterialSpec
    floor_material: object  # MaterialSpec of the ground the bin stands on


@dataclass(frozen=True)
class ObjectSpec:
    pass_index: int  # Object Index in the render, 1-based
    asset: object  # assets.Asset
    material: object  # MaterialSpec
    position: tuple  # spawn position of the centre of mass, world, m
    quaternion: tuple  # spawn orientation (w, x, y, z)
    mass_kg: float
    friction: float
    restitution: float
    collision: str  # "convex_hull" or "mesh"
    wave: int = 0  # drop wave (0-based): wave w is released once waves 0..w-1 have settled


@dataclass(frozen=True)
class CameraSpec:
    position: tuple  # world, m
    R_world_from_cam: tuple  # 3x3 rows, OpenCV camera axes
    focal_mm: float  # with a calibration: fx in mm of the sensor width (what defocus and vignetting use)
    sensor_width_mm: float
    width: int  # px
    height: int  # px
    calibrated_K: tuple | None = None  # 3x3 rows from camera.calibration, px; None: the lens's pinhole K
    dist: tuple = ()  # OpenCV distortion coefficients of the calibration; () for none
    distortion_applied: bool = False  # the images carry ``dist`` (rendered on a larger canvas and remapped)

    def K(self) -> np.ndarray:
        """(3, 3) camera matrix of the stored image, px (pixel centres on integers)."""
        if self.calibrated_K is not None:
            return np.array(self.calibrated_K, float)
        return intrinsics(self.focal_mm, self.sensor_width_mm, self.width, self.height)

    def render_canvas(self) -> tuple:
        """(K, width, height) of the pinhole image Blender renders: the stored image itself, or
        with distortion to apply the larger undistorted canvas it is remapped from."""
        return render_canvas(self.K(), self.dist, self.width, self.height, self.distortion_applied)


@dataclass(frozen=True)
class AreaLightSpec:
    position: tuple  # world, m; the light faces straight down
    size_m: float
    power_w: float
    color: tuple  # linear RGB


@dataclass(frozen=True)
class LightingSpec:
    hdri: str  # studio-light name, "" for a plain grey world
    hdri_strength: float
    hdri_rotation_rad: float
    area_lights: tuple


@dataclass(frozen=True)
class SceneSpec:
    image_id: int
    split: str
    seed: int  # this image's own seed, recorded in the annotations
    bin: BinSpec
    objects: tuple
    camera: CameraSpec
    lighting: LightingSpec


def image_seed(master_seed: int, split: str, index: int) -> int:
    """A 63-bit seed for one image, independent of every other image's."""
    ss = np.random.SeedSequence([master_seed, 0 if split == "train" else 1, index])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def view_seed(drop_seed: int, view: int) -> int:
    """A 63-bit seed for view ``view`` (>= 1) of a drop, independent of every other image's."""
    ss = np.random.SeedSequence([drop_seed, 17, view])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def depth_sensor_rng(seed: int) -> np.random.Generator:
    """The depth sensor's generator for the image of ``seed``: its own stream (the camera effects
    draw from ``[seed, 29]``, candidate drops from ``[drop_seed, 31, k]``), so turning the sensor on changes no other draw."""
    return np.random.default_rng([int(seed), 37])


def candidate_seed(drop_seed: int, candidate: int) -> int:
    """The drop seed of candidate ``candidate`` of a drop (an occlusion target's alternatives);
    candidate 0 is the drop itself, so a run without a target plans what it always did."""
    if candidate == 0:
        return drop_seed
    ss = np.random.SeedSequence([drop_seed, 31, candidate])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def calibration_seed(master_seed: int, index: int) -> int:
    """A 63-bit drop seed for mask-only calibration drop ``index``, apart from every image's."""
    ss = np.random.SeedSequence([master_seed, 2, index])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def kelvin_to_rgb(kelvin: float) -> tuple:
    """Approximate linear RGB (max channel 1) of a black body, 1000-40000 K."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    srgb = np.clip(np.array([r, g, b]) / 255.0, 0, 1)
    lin = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    return tuple(float(c) for c in lin / lin.max())


def spawn_positions(radii, half_x: float, half_y: float, z0: float, spacing: float, rng,
                    tries: int = 60) -> np.ndarray:
    """(N, 3) centres above the bin opening whose bounding spheres do not intersect.

    Objects are placed one by one at random x, y over the opening; when a layer is full
    the next object goes one sphere higher, so placement always succeeds.
    """
    placed = []
    z = z0
    for r in radii:
        ok = None
        while ok is None:
            for _ in range(tries):
                p = np.array([rng.uniform(-max(half_x - r, 0), max(half_x - r, 0)),
                              rng.uniform(-max(half_y - r, 0), max(half_y - r, 0)), z + r])
                if all(np.linalg.norm(p - q) >= r + rq + spacing for q, rq in placed):
                    ok = p
                    break
            else:
                z += r + spacing
        placed.append((ok, r))
    return np.array([p for p, _ in placed]).reshape(-1, 3)


def _spawn_rotation(rng, upright: bool, yaw: float) -> tuple:
    """A uniformly random rotation (drawn from ``rng`` either way, so the scene's other draws
    stay the same), or the model's own standing pose (its +z up: a can on its base, a box on
    its largest face) turned by ``yaw`` about the vertical."""
    q = random_quaternion(rng)
    if upright:
        q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return tuple(float(x) for x in q)


def sample_camera(cc, rng) -> CameraSpec:
    """One camera pose and lens from ``[camera]`` (``cc``): above the bin, looking down."""
    height = cc.height_m.sample(rng)
    cam_pos = (rng.uniform(-cc.xy_jitter_m, cc.xy_jitter_m), rng.uniform(-cc.xy_jitter_m, cc.xy_jitter_m), height)
    R = look_down_rotation(np.deg2rad(rng.uniform(0, cc.tilt_jitter_deg)), rng.uniform(0, 2 * np.pi),
                           np.deg2rad(cc.roll_deg.sample(rng)))
    focal_mm = cc.focal_length_mm.sample(rng)  # drawn either way, so a calibration leaves every later draw
    if not cc.calibration:
        return CameraSpec(position=tuple(float(x) for x in cam_pos), R_world_from_cam=tuple(map(tuple, R.tolist())),
                          focal_mm=focal_mm, sensor_width_mm=cc.sensor_width_mm, width=cc.width_px,
                          height=cc.height_px)
    cal = load_calibration(cc.calibration)
    return CameraSpec(position=tuple(float(x) for x in cam_pos), R_world_from_cam=tuple(map(tuple, R.tolist())),
                      focal_mm=cal.K[0][0] * cc.sensor_width_mm / cal.width, sensor_width_mm=cc.sensor_width_mm,
                      width=cal.width, height=cal.height, calibrated_K=cal.K, dist=cal.dist,
                      distortion_applied=cc.distortion == "apply" and has_distortion(cal.dist))


def view_camera(cfg: SceneConfig, scene: SceneSpec, view: int, seed: int) -> CameraSpec:
    """The camera of view ``view`` of a drop: the scene's own for view 0, else drawn as the
    scene's is, from the view's ``seed``."""
    return scene.camera if view == 0 else sample_camera(cfg.camera, np.random.default_rng(seed))


def sample_view(cfg: SceneConfig, library: list, job) -> SceneSpec:
    """The scene of a planned image (a :class:`~.plan.ImageJob`): its drop's scene, seen
    from its view's camera, with its own id and seed."""
    scene = sample_scene(cfg, library, job.image_id, job.split, job.drop_seed)
    return dataclasses.replace(scene, seed=job.seed, camera=view_camera(cfg, scene, job.view, job.seed))


def family_draw_weights(oc, library: list) -> np.ndarray:
    """(len(library),) probability of drawing each model: its family's ``family_weights`` entry
    (the user meshes' is the last) shared alike by that family's models in ``library``."""
    names = [*oc.families, "user"] if oc.mesh_dir else list(oc.families)
    weight = dict(zip(names, oc.family_weights))
    models = {}
    for a in library:
        models[a.family] = models.get(a.family, 0) + 1
    p = np.array([weight[a.family] / models[a.family] for a in library], dtype=float)
    return p / p.sum()


def sample_scene(cfg: SceneConfig, library: list, image_id: int, split: str, seed: int) -> SceneSpec:
    """Draw one scene. ``library`` holds this split's assets (train and val are disjoint)."""
    if not library:
        raise ValueError(f"no object models for split {split!r}")
    rng = np.random.default_rng(seed)
    bc, oc, pc = cfg.bin, cfg.objects, cfg.physics
    bin_spec = BinSpec(
        inner_length=bc.inner_length_m.sample(rng), inner_width=bc.inner_width_m.sample(rng),
        wall_height=bc.wall_height_m.sample(rng), wall_thickness=bc.wall_thickness_m,
        material=sample_bin_material(str(rng.choice(bc.materials)), rng),
        floor_material=sample_bin_material(str(rng.choice(["wood", "rubber", "plastic"])), rng))

    n = oc.count.sample(rng)
    if oc.family_weights:
        chosen = [library[int(i)] for i in rng.choice(len(library), n, p=family_draw_weights(oc, library))]
    else:
        chosen = [library[int(i)] for i in rng.integers(0, len(library), n)]
    if oc.scale_jitter > 0:
        # Own draws after the scene's, so turning jitter on leaves everything else as it was.
        jitter = np.random.default_rng([seed, 7])
        chosen = [scaled_variant(a, jitter.uniform(1 - oc.scale_jitter, 1 + oc.scale_jitter))
                  if a.family == "user" else a for a in chosen]
    if oc.family_scale.lo != 1.0 or oc.family_scale.hi != 1.0:
        # Own draws too, so the rest of the scene stays as it was.
        sizes = np.random.default_rng([seed, 11])
        chosen = [a if a.family == "user" else scaled_variant(a, oc.family_scale.sample(sizes))
                  for a in chosen]
    radii = [float(np.linalg.norm(a.mesh.vertices, axis=1).max()) for a in chosen]
    if pc.drop_order == "largest_first":
        # The largest footprint lying down (the product of the two longest sides of the
        # model's box) first: they fill the lowest spawn layer and land on the floor, the
        # smaller ones spawn above them and come to rest partly over them.
        foot = [float(np.prod(np.sort(a.mesh.extents)[1:])) for a in chosen]
        order = sorted(range(n), key=lambda k: -foot[k])
        chosen, radii = [chosen[k] for k in order], [radii[k] for k in order]
    z0 = bin_spec.wall_height + pc.drop_height_m.sample(rng)
    spread = pc.spawn_spread
    # Waves split the drop order into near-equal consecutive groups; each wave's spawn layers
    # start again at z0 (the Blender layer lifts a wave whose spawn would touch the pile).
    waves = np.array_split(np.arange(n), min(pc.waves, n))
    positions = np.zeros((n, 3))
    wave_of = np.zeros(n, int)
    for w, idx in enumerate(waves):
        positions[idx] = spawn_positions([radii[k] for k in idx], spread * bin_spec.inner_length / 2,
                                         spread * bin_spec.inner_width / 2, z0, pc.spawn_spacing_m, rng)
        wave_of[idx] = w
    # Upright spawns draw from their own stream, so upright = 0 leaves every other draw as it was.
    stand = np.random.default_rng([seed, 13])
    upright = [pc.upright > 0 and stand.random() < pc.upright for _ in range(n)]
    yaws = stand.uniform(0.0, 2.0 * np.pi, n)
    objects = []
    for k, (asset, pos) in enumerate(zip(chosen, positions)):
        volume = asset.volume_m3 or (abs(float(asset.mesh.volume)) if asset.mesh.is_volume
                                     else float(asset.mesh.convex_hull.volume))
        material = sample_material(asset, rng, oc.looks, oc.own_look_share, oc.labels)
        objects.append(ObjectSpec(
            pass_index=k + 1, asset=asset, material=material,
            position=tuple(float(x) for x in pos), quaternion=_spawn_rotation(rng, upright[k], yaws[k]),
            mass_kg=max(volume * sample_density(material, pc.density_kg_m3, rng), 1e-3),
            friction=pc.friction.sample(rng), restitution=pc.restitution.sample(rng),
            collision=oc.concave_collision if asset.concave else oc.collision, wave=int(wave_of[k])))

    camera = sample_camera(cfg.camera, rng)

    lc = cfg.lighting
    lights = []
    for _ in range(lc.area_lights.sample(rng)):
        off = lc.area_offset_m
        lights.append(AreaLightSpec(
            position=(float(rng.uniform(-off, off)), float(rng.uniform(-off, off)), lc.area_height_m.sample(rng)),
            size_m=lc.area_size_m.sample(rng), power_w=lc.area_power_w.sample(rng),
            color=kelvin_to_rgb(lc.color_temperature_k.sample(rng))))
    lighting = LightingSpec(hdri=str(rng.choice(lc.hdris)) if lc.hdris else "",
                            hdri_strength=lc.hdri_strength.sample(rng),
                            hdri_rotation_rad=float(rng.uniform(0, 2 * np.pi)), area_lights=tuple(lights))
    return SceneSpec(image_id=image_id, split=split, seed=seed, bin=bin_spec, objects=tuple(objects),
                     camera=camera, lighting=lighting)
