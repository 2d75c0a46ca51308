"""The time-of-flight model on synthetic scenes: noise against the profile's figure, invalid and
flying pixels, multipath in a corner, clear glass, determinism (no Blender involved)."""

import dataclasses

import numpy as np
import pytest

from pipeline.core.config.depth_profiles import BUILTIN_PROFILES
from pipeline.core.sensors.tof import ToFSurfaces, pixel_rays, simulate_tof, tof_noise_sigma_m

AK = BUILTIN_PROFILES["azure_kinect_nfov_unbinned"]
W, H = 160, 120
# The Azure Kinect's own angular pitch (75 deg over 640 px): one ToF pixel per image pixel.
F_PX = (640 / 2) / np.tan(np.radians(75 / 2))
K = np.array([[F_PX, 0.0, W / 2 - 0.5], [0.0, F_PX, H / 2 - 0.5], [0.0, 0.0, 1.0]])


def plane(z, albedo=0.8, normal=(0.0, 0.0, -1.0), specular=0.04, roughness=0.9, clear=None) -> ToFSurfaces:
    def full(v):
        return np.full((H, W), v, dtype=float) if np.isscalar(v) else np.asarray(v, float)
    n = np.broadcast_to(np.asarray(normal, float) / np.linalg.norm(normal), (H, W, 3)).copy()
    return ToFSurfaces(z=full(z), normal=n, albedo=full(albedo), specular=full(specular),
                       roughness=full(roughness), clear=None if clear is None else full(clear))


def run(surfaces, seed=0, profile=AK, **kw):
    return simulate_tof(profile, surfaces, K, np.random.default_rng(seed), **kw)


@pytest.mark.parametrize("d", [0.6, 0.8, 1.0, 2.0])
def test_noise_on_the_reference_plane_is_the_profiles_figure(d):
    z = run(plane(d))
    assert (z > 0).all()
    err = z.astype(float) - d
    want = float(tof_noise_sigma_m(AK, np.array(1.0 / d ** 2)))
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(want, rel=0.15)
    assert abs(err.mean()) < 0.2 * want  # no bias on a lone plane (no multipath from a flat surface)
    # Published (Tolgyessy 2021 via BlenderProc's fit): 1 mm at 1 m.
    if d == 1.0:
        assert want == pytest.approx(0.001, rel=0.01)


def test_noise_falls_with_returned_light_and_grows_with_ambient():
    white, grey = run(plane(1.0, 0.8)) - 1.0, run(plane(1.0, 0.1)) - 1.0
    ratio = np.std(grey) / np.std(white)
    assert 2.0 < ratio < 3.2  # shot noise: sqrt(0.8 / 0.1) = 2.8 over the floor
    assert np.std(run(plane(1.0), ambient=4.0) - 1.0) > 1.8 * np.std(white)


def test_out_of_range_dark_and_grazing_surfaces_are_invalid():
    assert not (run(plane(0.4)) > 0).any()  # nearer than the 0.5 m operating range
    assert not (run(plane(4.5)) > 0).any()
    assert not (run(plane(1.0, albedo=0.01, specular=0.0)) > 0).any()  # too little return
    grazing = plane(1.0, albedo=0.5, normal=(0.0, np.sin(np.radians(89.0)), -np.cos(np.radians(89.0))))
    # (A synthetic plane whose normals disagree with its depth: no multipath estimate for it.)
    out = run(grazing, profile=dataclasses.replace(AK, tof_multipath=0.0))
    assert (out[H // 2 - 3:H // 2 + 4, W // 2 - 3:W // 2 + 4] == 0).all()  # 1 deg from grazing


def test_specular_metal_saturates_facing_the_camera_and_returns_nothing_turned_away():
    facing = run(plane(1.0, albedo=0.0, specular=0.9, roughness=0.1))
    assert (facing[H // 2 - 2:H // 2 + 3, W // 2 - 2:W // 2 + 3] == 0).all()  # saturated
    tilt = np.radians(30)
    away = run(plane(1.0, albedo=0.0, specular=0.9, roughness=0.1, normal=(np.sin(tilt), 0.0, -np.cos(tilt))))
    assert (away > 0).mean() < 0.01
    matte = run(plane(1.0, albedo=0.5, normal=(np.sin(tilt), 0.0, -np.cos(tilt))))
    assert (matte > 0).all()


def test_depth_edges_give_flying_pixels_only_along_the_edge():
    z = np.full((H, W), 1.0)
    z[:, : W // 2] = 0.7
    out = run(dataclasses.replace(plane(1.0), z=z), profile=dataclasses.replace(AK, tof_multipath=0.0))
    between = (out > 0.72) & (out < 0.98)
    cols = np.unique(np.nonzero(between)[1])
    assert between.sum() >= H  # the edge's whole length mixes the two returns
    assert cols.min() >= W // 2 - 2 and cols.max() <= W // 2 + 1


def test_multipath_biases_a_groove_long_and_leaves_a_plane_alone():
    # A floor at z = 1 m meeting, along x = 0, a slope rising towards the camera (z = 1 - x): a groove
    # like a bin's wall and floor. The slope faces the floor near the corner and sends it light late.
    rays = pixel_rays(K, W, H)
    slope = rays[..., 0] > 0
    z = np.where(slope, 1.0 / (1.0 + rays[..., 0]), 1.0)
    normal = np.broadcast_to([0.0, 0.0, -1.0], (H, W, 3)).copy()
    normal[slope] = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2.0)
    s = ToFSurfaces(z=z, normal=normal, albedo=np.full((H, W), 0.8), specular=np.full((H, W), 0.04),
                    roughness=np.full((H, W), 0.9))
    no_noise = dataclasses.replace(AK, tof_noise_floor_m=0.0, tof_noise_1m_m=0.0)
    err = run(s, profile=no_noise) - z
    col = np.arange(W)[None, :].repeat(H, 0)
    edge = int(np.nonzero(slope[0])[0].min())
    floor = col < edge - 2
    assert float(np.median(err[floor])) > 0.0005 and (err[floor] > 0).mean() > 0.95  # late light: long
    flat = run(plane(1.0), profile=no_noise)
    assert np.abs(flat - 1.0).max() < 2e-4  # (a ToF pixel integrates a patch: a tilted ray's range varies)
    assert np.array_equal(flat, run(plane(1.0), profile=dataclasses.replace(no_noise, tof_multipath=0.0)))
    no_mp = run(s, profile=dataclasses.replace(no_noise, tof_multipath=0.0)) - z
    assert abs(float(np.median(no_mp[(col >= edge - 8) & (col < edge - 2)]))) < 1e-4


def test_clear_glass_shows_the_surface_behind_it():
    front = plane(0.8, albedo=0.0, specular=0.04, roughness=0.02, clear=1.0)
    tilt = np.radians(20)  # a bottle's side: its reflection misses the camera
    front.normal[:] = [np.sin(tilt), 0.0, -np.cos(tilt)]
    behind = plane(1.0, albedo=0.6)
    out = run(front, behind=behind)
    assert (out > 0).mean() > 0.95
    assert abs(float(np.median(out[out > 0])) - 1.0) < 0.01
    # Opaque (clear = 0): the front surface (dark, turned away) returns nothing.
    opaque = dataclasses.replace(front, clear=np.zeros((H, W)))
    assert (run(opaque, behind=behind) > 0).mean() < 0.01


def test_same_seed_same_depth_other_seed_other_noise():
    a, b, c = run(plane(0.9), seed=5), run(plane(0.9), seed=5), run(plane(0.9), seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_pixels_outside_the_profiles_field_of_view_are_invalid():
    narrow = dataclasses.replace(AK, hfov_deg=40.0, vfov_deg=30.0)
    out = run(plane(1.0), profile=narrow)
    rays = pixel_rays(K, W, H)
    inside = (np.abs(rays[..., 0]) <= np.tan(np.radians(20))) & (np.abs(rays[..., 1]) <= np.tan(np.radians(15)))
    assert ((out > 0) == inside).all()
