"""Camera conventions and the independent silhouette rasteriser."""

import numpy as np
import pytest
import trimesh

from pipeline.core.camera.geometry import (intrinsics, look_down_rotation, project, quaternion_to_matrix,
                                    random_quaternion, rasterize_silhouette, world_to_camera)


def test_intrinsics_principal_point_is_the_image_centre_in_pixel_centre_coordinates():
    K = intrinsics(35.0, 36.0, 640, 480)
    assert K[0, 0] == pytest.approx(35 / 36 * 640) and K[0, 0] == K[1, 1]
    assert (K[0, 2], K[1, 2]) == (319.5, 239.5)


def test_look_down_camera_sees_world_x_to_the_right_and_y_up():
    R = look_down_rotation(0.0, 0.0, 0.0)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1)
    Rc, t = world_to_camera(R, np.array([0, 0, 1.0]))
    K = intrinsics(35, 36, 64, 48)
    uv = project(np.array([Rc @ [0.1, 0, 0] + t, Rc @ [0, 0.1, 0] + t]), K)
    assert uv[0, 0] > K[0, 2] and uv[1, 1] < K[1, 2]


def test_random_rotations_are_proper():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = quaternion_to_matrix(random_quaternion(rng))
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1)


def test_rasterised_square_covers_exactly_the_pixel_centres_inside():
    K = np.array([[10.0, 0, 0], [0, 10.0, 0], [0, 0, 1]])
    # A square from pixel 2.5 to 7.5 in both axes at depth 1.
    v = np.array([[0.25, 0.25, 1], [0.75, 0.25, 1], [0.75, 0.75, 1], [0.25, 0.75, 1]])
    m = rasterize_silhouette(v, np.array([[0, 1, 2], [0, 2, 3]]), K, 10, 10)
    expected = np.zeros((10, 10), bool)
    expected[3:8, 3:8] = True
    assert np.array_equal(m, expected)


def test_rasterised_sphere_area_matches_its_projected_disc():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    K = intrinsics(35, 36, 200, 200)
    m = rasterize_silhouette(sphere.vertices + [0, 0, 1.0], sphere.faces, K, 200, 200)
    r_px = K[0, 0] * 0.1 / np.sqrt(1 - 0.1 ** 2)
    assert m.sum() == pytest.approx(np.pi * r_px ** 2, rel=0.03)


def test_pixel_box_bounds_the_rasterised_silhouette_and_clips_to_the_image():
    from pipeline.core.camera.geometry import pixel_box

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    K = intrinsics(35, 36, 120, 90)
    for offset in ([0, 0, 1.0], [0.03, -0.02, 0.8], [0.47, 0.0, 1.0]):  # the last one is cut by the border
        v = sphere.vertices + offset
        mask = rasterize_silhouette(v, sphere.faces, K, 90, 120)
        x0, y0, x1, y1 = pixel_box(v, K, 120, 90, pad=0)
        ys, xs = np.nonzero(mask)
        assert x0 <= xs.min() and xs.max() <= x1 and y0 <= ys.min() and ys.max() <= y1
        assert 0 <= x0 and x1 <= 119 and 0 <= y0 and y1 <= 89
        assert (x1 - xs.max()) <= 1 and (xs.min() - x0) <= 1  # tight, not the whole frame
    assert pixel_box(sphere.vertices + [5.0, 0, 1.0], K, 120, 90) is None  # off to the side
    assert pixel_box(sphere.vertices - [0, 0, 1.0], K, 120, 90) is None  # behind the camera
