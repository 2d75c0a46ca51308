"""Shading in Blender: the meshes build_scene makes carry the shading the core decided, and the
Normal pass shows it (flat bin walls, floor and box faces; a smooth can side)."""

import numpy as np
import pytest

import shading_probe

pytestmark = pytest.mark.blender


def _corner_normals(me) -> np.ndarray:
    n = np.empty(len(me.loops) * 3, np.float32)
    me.corner_normals.foreach_get("vector", n)
    return n.reshape(-1, 3, 3)


def _sharp_faces(me) -> np.ndarray:
    out = np.zeros(len(me.polygons), bool)
    attr = me.attributes.get("sharp_face")
    if attr is not None:  # a mesh without the attribute shades every face smooth (Blender 4.1+)
        attr.data.foreach_get("value", out)
    return out


def test_built_meshes_carry_flat_faces_and_smooth_corner_normals(bpy_module):
    """The bin, the ground and a box are flat in every face; a can's side is smooth with each
    corner facing straight out from the can's axis (the true surface's azimuth, where flat
    shading would give its facet's, up to 4.5 degrees off), its flat rings and lid are flat.
    Read back from Blender's own attributes, no render."""
    _, built, can, box = shading_probe.build(32, 24)
    for ob in (*built.statics, built.objects[box]):
        assert _sharp_faces(ob.data).all(), ob.name
    me = built.objects[can].data
    v = np.array([vert.co[:] for vert in me.vertices])
    f = np.array([p.vertices[:] for p in me.polygons])
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    sharp = _sharp_faces(me)
    radius = np.linalg.norm(tri[..., :2], axis=-1)
    wall = (np.abs(fn[:, 2]) < 1e-6) & (radius.min(1) > 0.99 * radius.max())  # the straight cylinder wall
    assert wall.sum() >= 40 and not sharp[wall].any()
    corners = _corner_normals(me)[wall][..., :2]  # their tilt out of the plane follows the rim's chamfers
    radial = tri[wall][..., :2]
    corners /= np.linalg.norm(corners, axis=-1, keepdims=True)
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((corners * radial).sum(-1), -1, 1))).max() < 0.1
    # The lid's ring and disc meet the rim at steep angles: flat. (The base's ring joins a shallow
    # dome smoothly, as the 30 degrees say.)
    lid = (np.abs(fn[:, 2]) > 1 - 1e-9) & (tri[..., 2].min(1) > v[:, 2].max() - 0.0045)
    assert lid.sum() >= 80 and sharp[lid].all()


def test_a_user_mesh_keeps_the_normals_its_file_carries(bpy_module, tmp_path):
    """A cube whose OBJ gives every corner the diagonal normal renders rounded, as the file says,
    where the angle rule alone would shade it flat."""
    import trimesh

    from pipeline.blender.scene import build_scene
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries
    from support import ROOT

    cube = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    diagonal = cube.vertices / np.linalg.norm(cube.vertices, axis=1, keepdims=True)
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in cube.vertices]
    lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in diagonal]
    lines += ["f " + " ".join(f"{i + 1}//{i + 1}" for i in face) for face in cube.faces]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "cube.mtl").write_text("newmtl m\nKd 0.8 0.2 0.1\n")
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    cfg = load_preset(f"{ROOT}/presets/quick.toml").replace(
        objects={"mesh_dir": str(tmp_path), "families": [], "count": [1, 1], "val_fraction": 0.0},
        camera={"width_px": 32, "height_px": 24})
    job = plan_images(cfg)[0]
    spec = sample_scene(cfg, load_libraries(cfg)[job.split], job.image_id, job.split, job.seed)
    built = build_scene(spec, bpy_module.context.scene)
    me = built.objects[1].data
    assert not _sharp_faces(me).any()
    v = np.array([vert.co[:] for vert in me.vertices])
    f = np.array([p.vertices[:] for p in me.polygons])
    want = v[f] / np.linalg.norm(v[f], axis=-1, keepdims=True)  # centred cube: the diagonal at each corner
    got = _corner_normals(me)
    assert np.degrees(np.arccos(np.clip((got * want).sum(-1), -1, 1))).max() < 0.1


def test_the_normal_pass_shows_flat_walls_floor_and_box_and_a_smooth_can(bpy_module):
    """One sample through each pixel's centre: every bin, ground and box pixel's shading
    normal within 1 degree of a face normal of the mesh it hit; most of the can side's pixels
    between two facets' normals (smooth), none of which flat shading gives."""
    check_normal_pass(shading_probe.measure())


def check_normal_pass(m: dict) -> None:
    s = m["statics"]
    assert s["wall_pixels"] > 300 and s["floor_pixels"] > 3000, m
    assert s["max_deg"] <= 1.0, m
    assert m["box"]["pixels"] > 30 and m["box"]["max_deg"] <= 1.0, m
    assert m["can_side"]["pixels"] > 50 and m["can_side"]["between_facets"] >= 0.5, m
