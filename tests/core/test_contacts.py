"""The penetration check (pipeline.core.scene.contacts) against depths known in closed form."""

import numpy as np
import pytest
import trimesh

from pipeline.core.scene import contacts
from pipeline.core.scene.contacts import MeshProbe, find_penetrations
from pipeline.core.scene.sampling import BinSpec

SIZE = np.array([0.10, 0.06, 0.04])


def _box_depth(points):
    """Exact depth of points inside the centred box of SIZE (distance to its nearest face), 0 outside."""
    return np.clip((SIZE / 2 - np.abs(points)).min(1), 0, None)


@pytest.fixture(scope="module")
def box():
    # Subdivided, so its 192 triangles outnumber the k nearest centroids the probe searches
    # first, and points near a face need the exact search over all candidate triangles.
    return trimesh.creation.box(SIZE).subdivide().subdivide()


def test_probe_depths_are_exact_inside_and_zero_outside(box):
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.06, 0.06, (4000, 3))
    truth = _box_depth(points)
    got = MeshProbe(box, samples=0).depths(points, 0.002)
    hit = got > 0
    # Only points deeper than the tolerance count, and the search stops after a few confirmed.
    assert 1 <= hit.sum() <= contacts._ENOUGH
    assert np.allclose(got[hit], truth[hit], atol=1e-12)
    assert np.all(truth[hit] > 0.002)
    assert np.all(got[truth <= 0.002] == 0)


def test_a_concave_mesh_counts_its_hole_as_outside():
    ring = trimesh.creation.annulus(0.02, 0.05, 0.04, sections=64)
    probe = MeshProbe(ring, samples=0)
    hole = np.array([[0.0, 0.0, 0.0], [0.01, 0.005, 0.01], [-0.012, 0.0, -0.015]])
    wall = np.array([[0.035, 0.0, 0.0]])  # mid-wall: 15 mm from both cylinders, 20 mm from the caps
    assert np.all(probe.depths(hole, 0.0005) == 0)
    assert probe.depths(wall, 0.0005)[0] == pytest.approx(0.015, abs=2e-4)


def test_the_batched_exact_search_gives_what_one_point_at_a_time_gives(box, monkeypatch):
    rng = np.random.default_rng(5)
    ring = trimesh.creation.annulus(0.02, 0.05, 0.04, sections=48).subdivide()
    for mesh in (box, ring):
        probe = MeshProbe(mesh, samples=300)
        for _ in range(8):
            R = trimesh.transformations.random_rotation_matrix(rng.random(3))
            points = probe.points[:800] @ R[:3, :3].T + rng.normal(0, 0.02, 3)
            monkeypatch.setattr(contacts, "_REFINE_BATCH", 1)
            one = probe.depths(points, 0.001)
            monkeypatch.setattr(contacts, "_REFINE_BATCH", 16)
            assert np.array_equal(probe.depths(points, 0.001), one)


def test_find_penetrations_names_the_pair_the_floor_and_the_wall(box):
    bin_spec = BinSpec(inner_length=0.5, inner_width=0.4, wall_height=0.15, wall_thickness=0.01,
                       material=None, floor_material=None)

    def at(x, y, z):
        pose = np.eye(4)
        pose[:3, 3] = (x, y, z)
        return box, pose

    lift = SIZE[2] / 2
    apart = {1: at(0.0, 0.0, lift), 2: at(0.15, 0.0, lift)}
    assert find_penetrations(apart, bin_spec, 0.002) == []

    found = find_penetrations({1: at(0.0, 0.0, lift), 2: at(0.09, 0.0, lift)}, bin_spec, 0.002)
    assert [(p.pass_index, p.other) for p in found] == [(1, 2)]
    assert found[0].depth_m == pytest.approx(0.010, abs=1e-9)  # each one's face lies 10 mm inside the other

    sunk = find_penetrations({1: at(0.0, 0.0, lift - 0.006)}, bin_spec, 0.002)
    assert [(p.other, round(p.depth_m, 9)) for p in sunk] == [("floor", 0.006)]

    wall = find_penetrations({1: at(0.25 - SIZE[0] / 2 + 0.004, 0.0, lift)}, bin_spec, 0.002)
    assert [(p.other, round(p.depth_m, 9)) for p in wall] == [("wall", 0.004)]
