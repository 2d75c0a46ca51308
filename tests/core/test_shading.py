"""Shading decided in the core: flat faces flat, curved surfaces smooth, creases sharp, and a
mesh file's own normals kept (checked against closed forms, not against the code itself)."""

import numpy as np
import pytest
import trimesh

from pipeline.core.scene.shading import face_normals, shade_mesh
from pipeline.core.scene.user_meshes import load_user_meshes


def _degrees(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_a_cylinder_shades_its_side_smooth_and_radial_and_its_caps_flat():
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=40)
    s = shade_mesh(cyl.vertices, cyl.faces, 30.0)
    side = np.abs(face_normals(cyl.vertices, cyl.faces)[:, 2]) < 1e-6
    assert side.sum() == 80 and not s.flat[side].any() and s.flat[~side].all()
    corners = cyl.vertices[cyl.faces[side]]
    radial = corners * np.array([1.0, 1.0, 0.0])
    assert _degrees(s.corner_normals[side], radial).max() < 0.01  # the true surface normal, not a facet's
    caps = s.corner_normals[~side]
    assert np.allclose(np.abs(caps[..., 2]), 1.0, atol=1e-6)


@pytest.mark.parametrize("angle", [0.0, 30.0, 89.0])
def test_a_box_is_flat_below_a_right_angle_and_rounded_above_it(angle):
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.03))
    assert shade_mesh(box.vertices, box.faces, angle).flat.all()
    assert not shade_mesh(box.vertices, box.faces, 91.0).flat.any()


def test_the_sharp_angle_decides_whether_a_fold_is_a_crease():
    """Two triangles folded by 20 degrees along their shared edge: one surface below a 30-degree
    limit (the edge's corners get the mean normal), two flat faces above a 10-degree one."""
    t = np.radians(20.0)
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(t), np.sin(t)]])
    f = np.array([[0, 1, 2], [1, 0, 3]])
    fn = face_normals(v, f)
    assert _degrees(fn[0], fn[1]) == pytest.approx(20.0)
    smooth = shade_mesh(v, f, 30.0)
    assert not smooth.flat.any()
    shared = smooth.corner_normals[0, :2]  # corners at vertices 0 and 1, on the fold
    assert _degrees(shared, (fn[0] + fn[1])[None]).max() < 1e-6
    assert _degrees(smooth.corner_normals[0, 2], fn[0]) < 1e-6  # the far corner sees one face
    assert shade_mesh(v, f, 10.0).flat.all()


def test_vertices_split_along_a_seam_shade_as_one_surface():
    """A file that splits its vertices along a texture seam: positions, not indices, join faces."""
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=24)
    welded = shade_mesh(cyl.vertices, cyl.faces, 30.0)
    split_v = cyl.vertices[cyl.faces].reshape(-1, 3)  # every corner its own vertex
    split_f = np.arange(len(split_v)).reshape(-1, 3)
    split = shade_mesh(split_v, split_f, 30.0)
    assert np.array_equal(split.flat, welded.flat)
    assert _degrees(split.corner_normals, welded.corner_normals).max() < 1e-4


def test_a_files_own_normals_are_kept_and_unusable_ones_filled_by_the_angle_rule():
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    own = box.vertices / np.linalg.norm(box.vertices, axis=1, keepdims=True)  # a "rounded" box
    own[0] = np.nan
    own[1] = 0.0
    s = shade_mesh(box.vertices, box.faces, 30.0, vertex_normals=own)
    angle_rule = shade_mesh(box.vertices, box.faces, 30.0).corner_normals
    for k in range(3):
        vertex = box.faces[:, k]
        good = vertex > 1
        assert _degrees(s.corner_normals[good, k], own[vertex[good]]).max() < 1e-4
        assert _degrees(s.corner_normals[~good, k], angle_rule[~good, k]).max() < 1e-4
    assert not s.flat.all()


def _write_obj(path, vertices, faces, normals=None):
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    if normals is not None:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in normals]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _by_position(mesh, normals, reference_vertices, reference_normals):
    """Degrees between each loaded vertex's normal and the reference normal at the same place
    (the loader centres the mesh: compare positions relative to the centre)."""
    ref = reference_vertices - reference_vertices.mean(0)
    got = mesh.vertices - mesh.vertices.mean(0)
    nearest = np.argmin(((got[:, None] - ref[None]) ** 2).sum(-1), axis=1)
    return _degrees(normals, reference_normals[nearest])


def test_user_meshes_carry_the_normals_their_files_hold(tmp_path):
    """OBJ ``vn``, PLY normals and glTF NORMAL reach the loaded mesh (glTF's turned to z up with
    its vertices); an STL has none; normals pointing into a closed surface are turned out."""
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    rounded = box.vertices / np.linalg.norm(box.vertices, axis=1, keepdims=True)
    _write_obj(tmp_path / "rounded.obj", box.vertices, box.faces, rounded)
    _write_obj(tmp_path / "plain.obj", box.vertices + [0.5, 0, 0], box.faces)
    inward = trimesh.Trimesh(box.vertices * 1.5, box.faces, vertex_normals=-rounded, process=False)
    inward.export(tmp_path / "inward.ply")
    tall = trimesh.Trimesh(box.vertices * [1, 2, 3], box.faces, vertex_normals=rounded, process=False)
    tall.export(tmp_path / "tall.glb")
    trimesh.Trimesh(box.vertices * 2.0, box.faces).export(tmp_path / "flat.stl")
    with pytest.warns(UserWarning, match="no material library"):
        meshes = {m.rel: m for m in load_user_meshes(str(tmp_path), "m")}
    assert meshes["plain.obj"].normals is None and meshes["flat.stl"].normals is None
    assert _by_position(meshes["rounded.obj"].mesh, meshes["rounded.obj"].normals, box.vertices,
                        rounded).max() < 1e-4
    assert _by_position(meshes["inward.ply"].mesh, meshes["inward.ply"].normals, box.vertices * 1.5,
                        rounded).max() < 1e-4  # turned out, as its closed surface faces
    # glTF is y up: the loader turns it (x, y, z) -> (x, -z, y), vertices and normals alike.
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    assert _by_position(meshes["tall.glb"].mesh, meshes["tall.glb"].normals, (box.vertices * [1, 2, 3]) @ turn.T,
                        rounded @ turn.T).max() < 1e-4
