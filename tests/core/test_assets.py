import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh

from pipeline.core.config.config import DEFAULT_FAMILIES, FAMILIES, ConfigError, ObjectsConfig, Range
from pipeline.core.scene.assets import CONCAVE_FAMILIES, GENERATORS, Asset, build_library, is_concave
from pipeline.core.scene.user_meshes import (MeshLookWarning, MeshSkippedWarning, MeshWarning, load_user_meshes,
                                       split_user_meshes)

SEEDS = range(4)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_gives_a_sensible_mesh(family):
    for s in SEEDS:
        mesh = GENERATORS[family](np.random.default_rng(s))
        assert np.all(np.isfinite(mesh.vertices))
        assert 0 < len(mesh.faces) < 3000
        longest = (0.15, 0.33) if family in ("carton", "tall_bottle", "canister", "slim_box") else (0.04, 0.185)
        assert longest[0] <= mesh.extents.max() <= longest[1], mesh.extents
        assert mesh.extents.min() >= 0.005
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        # The origin is the centre of mass; a mug's handle overlap shifts it by under a mm.
        assert np.linalg.norm(mesh.center_mass) < 1e-3
        for lo, hi in mesh.metadata["regions"].values():
            assert mesh.bounds[0, 2] - 1e-9 <= lo < hi <= mesh.bounds[1, 2] + 1e-9


@pytest.mark.parametrize("family", FAMILIES)
def test_only_mugs_and_cups_are_concave(family):
    for s in SEEDS:
        mesh = GENERATORS[family](np.random.default_rng(s))
        fill = mesh.volume / mesh.convex_hull.volume
        if family in CONCAVE_FAMILIES:
            assert fill < 0.5 and is_concave(mesh)
        else:
            assert fill > 0.8 and not is_concave(mesh)


def test_slim_boxes_are_slender():
    """The vita_simdata preset's clutter rests on these proportions (docs/objects.md): 20-33 cm
    long, 12-22 % as wide and 14-22 % as deep, so a box lying across another covers a strip."""
    for s in range(20):
        length, a, b = sorted(GENERATORS["slim_box"](np.random.default_rng(s)).extents)[::-1]
        assert 0.20 <= length <= 0.33
        assert 0.12 * length - 1e-9 <= b <= a <= 0.22 * length + 1e-9


def test_mug_has_a_handle_sticking_out_on_plus_x():
    mesh = GENERATORS["mug"](np.random.default_rng(0))
    (x0, y0, _), (x1, y1, _) = mesh.bounds
    assert (x1 - x0) > (y1 - y0) + 0.015


def test_library_is_deterministic_and_seed_dependent():
    cfg = ObjectsConfig(models_per_family=2)
    a, b = build_library(cfg, 7, "train"), build_library(cfg, 7, "train")
    c = build_library(cfg, 8, "train")
    assert [x.name for x in a] == [x.name for x in b] == [x.name for x in c]
    for x, y, z in zip(a, b, c):
        assert x.mesh.vertices.tobytes() == y.mesh.vertices.tobytes()
        assert np.array_equal(x.mesh.faces, y.mesh.faces)
        assert x.mesh.vertices.shape != z.mesh.vertices.shape or not np.allclose(x.mesh.vertices, z.mesh.vertices)


def test_library_models_match_a_fresh_process():
    code = ("import sys, hashlib; sys.modules['bpy'] = None\n"
            "from pipeline.core.scene.assets import build_library\n"
            "from pipeline.core.config.config import ObjectsConfig\n"
            "lib = build_library(ObjectsConfig(models_per_family=1), 3, 'val')\n"
            "print(hashlib.sha256(b''.join(a.mesh.vertices.tobytes() for a in lib)).hexdigest())\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    lib = build_library(ObjectsConfig(models_per_family=1), 3, "val")
    assert out.stdout.strip() == hashlib.sha256(b"".join(a.mesh.vertices.tobytes() for a in lib)).hexdigest()


def test_dropping_a_family_keeps_the_other_models():
    full = {a.name: a for a in build_library(ObjectsConfig(models_per_family=2), 1, "train")}
    some = build_library(ObjectsConfig(families=("mug", "can"), models_per_family=2), 1, "train")
    assert [a.family for a in some] == ["mug", "mug", "can", "can"]
    for a in some:
        assert np.array_equal(a.mesh.vertices, full[a.name].mesh.vertices)


def test_train_and_val_share_no_model():
    cfg = ObjectsConfig(models_per_family=3)
    train, val = build_library(cfg, 0, "train"), build_library(cfg, 0, "val")
    assert len(train) == len(val) == 3 * len(DEFAULT_FAMILIES)
    assert not {a.name for a in train} & {a.name for a in val}
    assert {a.split for a in train} == {"train"} and {a.split for a in val} == {"val"}
    fingerprints = lambda lib: {np.round(a.mesh.extents, 6).tobytes() for a in lib}
    assert not fingerprints(train) & fingerprints(val)


def test_asset_is_hashable_and_compares_by_name():
    cfg = ObjectsConfig(families=("box",), models_per_family=2)
    a, b = build_library(cfg, 0, "train"), build_library(cfg, 0, "train")
    assert a[0] == b[0] and a[0] != a[1]
    assert len({*a, *b}) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        a[0].name = "x"


def test_bad_split_is_rejected():
    with pytest.raises(ValueError, match="split"):
        build_library(ObjectsConfig(), 0, "test")


def _write_user_folder(folder):
    trimesh.creation.box(extents=(1.0, 2.0, 3.0)).export(folder / "a_box.obj")
    trimesh.creation.icosphere(subdivisions=2, radius=5.0).export(folder / "b_sphere.stl")
    trimesh.creation.cylinder(radius=0.5, height=2.0).export(folder / "c_cylinder.ply")
    trimesh.creation.capsule(height=1.0, radius=0.3).export(folder / "d_capsule.off")
    bowl = trimesh.creation.revolve([(0, 0), (3, 0), (4, 3), (3.6, 3), (2.7, 0.4), (0, 0.4)], sections=32)
    trimesh.Scene([bowl]).export(folder / "e_bowl.glb")
    (folder / "f_empty.stl").write_bytes(b"")
    (folder / "g_garbage.ply").write_bytes(np.random.default_rng(0).bytes(400))
    (folder / "readme.txt").write_text("not a mesh, ignored")
    return ["a_box.obj", "b_sphere.stl", "c_cylinder.ply", "d_capsule.off", "e_bowl.glb"]


def test_user_meshes_load_scaled_and_bad_files_are_named(tmp_path):
    good = _write_user_folder(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = [(m.path, m.mesh) for m in load_user_meshes(str(tmp_path), "fit", Range(0.06, 0.16), 0)]
    assert [os.path.basename(p) for p, _ in loaded] == good
    skipped = [str(w.message) for w in caught if issubclass(w.category, MeshSkippedWarning)]
    assert len(skipped) == 2
    assert any("f_empty.stl" in m for m in skipped) and any("g_garbage.ply" in m for m in skipped)
    for path, mesh in loaded:
        assert 0.06 - 1e-9 <= mesh.extents.max() <= 0.16 + 1e-9, path
        assert np.all(np.isfinite(mesh.vertices))
        solid = trimesh.Trimesh(mesh.vertices, mesh.faces)  # merged, as the file's solid
        assert np.linalg.norm(solid.center_mass if solid.is_watertight else solid.centroid) < 1e-6
    sizes = [m.extents.max() for _, m in loaded]
    assert len(set(np.round(sizes, 9))) == len(sizes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshSkippedWarning)
        again = load_user_meshes(str(tmp_path), "fit", Range(0.06, 0.16), 0)
    for (_, m1), m2 in zip(loaded, again):
        assert m1.vertices.tobytes() == m2.mesh.vertices.tobytes()


def test_degenerate_meshes_are_skipped(tmp_path):
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).export(tmp_path / "flat.stl")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    trimesh.creation.box().export(tmp_path / "ok.stl")
    with pytest.warns(MeshSkippedWarning) as caught:
        loaded = load_user_meshes(str(tmp_path), "fit", Range(0.1, 0.1), 0)
    assert [os.path.basename(m.path) for m in loaded] == ["ok.stl"]
    messages = " ".join(str(w.message) for w in caught)
    assert "flat.stl" in messages and "nan.obj" in messages
    assert "nan.obj: skipped: non-finite vertex coordinates (1 NaN of 4 vertices)" in messages


def test_empty_or_all_bad_folder_is_an_error_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=str(tmp_path)):
        load_user_meshes(str(tmp_path), "fit", Range(0.1, 0.1), 0)
    (tmp_path / "bad.obj").write_text("garbage")
    with pytest.warns(MeshSkippedWarning), pytest.raises(ConfigError, match=str(tmp_path)):
        load_user_meshes(str(tmp_path), "fit", Range(0.1, 0.1), 0)


def test_user_meshes_split_disjointly_into_the_library(tmp_path):
    _write_user_folder(tmp_path)
    cfg = ObjectsConfig(families=(), mesh_dir=str(tmp_path), val_fraction=0.3, mesh_units="fit")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshSkippedWarning)
        train, val = build_library(cfg, 0, "train"), build_library(cfg, 0, "val")
    assert len(train) + len(val) == 5 and len(val) == 2
    assert not {a.name for a in train} & {a.name for a in val}
    assert all(a.family == "user" and a.source.startswith(str(tmp_path)) for a in train + val)
    bowl = [a for a in train + val if a.name == "user_e_bowl"]
    assert len(bowl) == 1 and bowl[0].concave
    assert not any(a.concave for a in train + val if a.name != "user_e_bowl")


def _fake(i, signature):
    from pipeline.core.scene.user_meshes import UserMesh
    return UserMesh(path=f"/m/{i}.obj", rel=f"{i}.obj", mesh=None, look=None, volume_m3=1.0, concave=False,
                    signature=np.asarray(signature, float))


def test_split_gives_each_side_a_file_and_respects_zero():
    items = [_fake(i, [i + 1.0] * 8) for i in range(2)]
    halves = split_user_meshes(items, 0.1, 0)
    assert len(halves["train"]) == len(halves["val"]) == 1
    assert split_user_meshes(items, 0.0, 0)["val"] == []
    assert split_user_meshes(items[:1], 0.5, 0) == {"train": items[:1], "val": []}


def test_core_modules_import_without_bpy():
    code = ("import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
            "import pipeline.core.scene.assets, pipeline.core.scene.materials, pipeline.core.scene.user_meshes\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    subprocess.run([sys.executable, "-c", code], cwd=root, check=True)


def test_user_names_stay_unique_when_stems_repeat(tmp_path):
    trimesh.creation.box().export(tmp_path / "part.obj")
    trimesh.creation.icosphere().export(tmp_path / "part.stl")
    trimesh.creation.box(extents=(1, 2, 3)).export(tmp_path / "odd name!.ply")
    cfg = ObjectsConfig(families=(), mesh_dir=str(tmp_path), val_fraction=0.0)
    names = sorted(a.name for a in build_library(cfg, 0, "train"))
    assert names == ["user_odd_name_", "user_part_obj", "user_part_stl"]


def test_the_same_shape_under_other_names_and_formats_stays_in_one_split(tmp_path):
    from pipeline.core.scene.user_meshes import geometry_signature, same_geometry

    milk = trimesh.creation.revolve([(0, 0), (0.035, 0), (0.035, 0.15), (0.012, 0.19), (0, 0.19)], sections=28)
    milk.export(tmp_path / "milk.stl")
    moved = milk.copy()
    moved.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3)))
    moved.apply_scale(1000.0)  # the same shape saved in mm, rotated, with a ply's vertex order
    trimesh.Trimesh(moved.vertices[::-1], (len(moved.vertices) - 1 - moved.faces)).export(tmp_path / "lait.ply")
    trimesh.Scene([milk]).export(tmp_path / "zz_milk.glb")
    for i, extents in enumerate([(0.1, 0.06, 0.04), (0.08, 0.08, 0.02), (0.05, 0.05, 0.12), (0.1, 0.03, 0.03)]):
        trimesh.creation.box(extents=extents).export(tmp_path / f"box{i}.obj")
    loaded = load_user_meshes(str(tmp_path), "fit", Range(0.1, 0.1), 0, looks=False)
    milks = {"milk.stl", "lait.ply", "zz_milk.glb"}
    sigs = {os.path.basename(m.path): m.signature for m in loaded}
    assert all(same_geometry(sigs["milk.stl"], sigs[n]) for n in milks)
    assert not any(same_geometry(sigs["milk.stl"], sigs[f"box{i}.obj"]) for i in range(4))
    assert not same_geometry(sigs["box0.obj"], sigs["box3.obj"])
    for seed in range(12):
        halves = split_user_meshes(loaded, 0.5, seed)
        where = {os.path.basename(m.path): s for s, ms in halves.items() for m in ms}
        assert len({where[n] for n in milks}) == 1, (seed, where)
        assert halves["train"] and halves["val"]
    sphere = trimesh.creation.icosphere(subdivisions=2)
    assert same_geometry(geometry_signature(sphere.vertices, sphere.faces),
                         geometry_signature(sphere.vertices * 3 + 1, sphere.faces[:, [1, 2, 0]]))


def test_check_finds_one_shape_in_both_splits(tmp_path):
    import json

    from pipeline.core.checks.checks import check_disjoint_geometry, load_dataset

    (tmp_path / "meshes").mkdir()
    (tmp_path / "annotations").mkdir()
    shape = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=20)
    shape.export(tmp_path / "meshes" / "user_milk.ply")
    shape.copy().apply_scale(1.5).export(tmp_path / "meshes" / "user_other_milk.ply")
    trimesh.creation.box((0.1, 0.05, 0.02)).export(tmp_path / "meshes" / "user_box.ply")
    for split, files in (("train", ["user_milk.ply"]), ("val", ["user_box.ply"])):
        anns = [{"id": i, "image_id": 1, "mesh_file": f"meshes/{f}"} for i, f in enumerate(files)]
        (tmp_path / "annotations" / f"{split}.json").write_text(json.dumps({"images": [], "annotations": anns}))
    assert check_disjoint_geometry(load_dataset(str(tmp_path))) == []
    anns = [{"id": 5, "image_id": 1, "mesh_file": "meshes/user_box.ply"},
            {"id": 6, "image_id": 1, "mesh_file": "meshes/user_other_milk.ply"}]
    (tmp_path / "annotations" / "val.json").write_text(json.dumps({"images": [], "annotations": anns}))
    found = check_disjoint_geometry(load_dataset(str(tmp_path)))
    assert len(found) == 1 and "user_milk.ply" in found[0] and "user_other_milk.ply" in found[0]


def test_real_sizes_in_the_stated_unit_and_bop_folders_in_mm(tmp_path):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    from benchmarks.user_objects import MODELS, write_object_folder

    write_object_folder(str(tmp_path))
    loaded = {m.rel: m for m in load_user_meshes(str(tmp_path), "cm")}
    assert set(loaded) == set(MODELS)
    for rel, (_, longest) in MODELS.items():
        assert loaded[rel].mesh.extents.max() == pytest.approx(longest, rel=1e-6), rel
    assert loaded["bop/obj_000002.ply"].bop_obj_id == 2 and loaded["parts/ball.ply"].bop_obj_id is None
    with pytest.warns(MeshWarning, match="crate.obj: 12 m long read in m"):
        again = {m.rel: m for m in load_user_meshes(str(tmp_path), "m")}
    assert again["bop/obj_000001.ply"].mesh.extents.max() == pytest.approx(0.09)  # BOP: mm whatever the unit
    fitted = load_user_meshes(str(tmp_path), "fit", Range(0.05, 0.05), 0)
    assert all(m.mesh.extents.max() == pytest.approx(0.05) for m in fitted)
    # The library: categories per sub-folder, ids shared by both splits, BOP ids kept.
    cfg = ObjectsConfig(families=("can",), models_per_family=1, mesh_dir=str(tmp_path), mesh_units="cm",
                        categories="folder", val_fraction=0.4)
    lib = build_library(cfg, 0, "train") + build_library(cfg, 0, "val")
    cats = {a.category: a.category_id for a in lib}
    assert cats == {"bop": 1, "can": 2, "parts": 3}
    assert {a.bop_obj_id for a in lib if a.category == "bop"} <= {1, 2}


def test_own_looks_are_read_from_mtl_gltf_and_ply(tmp_path):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    from benchmarks.user_objects import MODELS, write_object_folder

    write_object_folder(str(tmp_path))
    loaded = {m.rel: m for m in load_user_meshes(str(tmp_path), "cm")}
    for rel, (rgb, _) in MODELS.items():
        look = loaded[rel].look
        assert look is not None, rel
        if rel.endswith((".obj", ".glb", "obj_000002.ply")):
            tex = look.base_color_texture
            assert look.uv is not None and look.uv.shape == (len(loaded[rel].mesh.vertices), 2)
            assert np.array_equal(tex[0, 0, :3], rgb), rel
        else:
            from pipeline.core.scene.materials import srgb_to_linear
            assert look.vertex_colors.shape == (len(loaded[rel].mesh.vertices), 4)
            assert np.allclose(look.vertex_colors[0, :3], srgb_to_linear(np.array(rgb) / 255.0), atol=1e-6)
    assert loaded["parts/bottle.glb"].look.roughness == pytest.approx(0.6)


def test_missing_mtl_or_texture_is_one_warning_naming_the_file(tmp_path):
    trimesh.creation.box((0.1, 0.1, 0.1)).export(tmp_path / "bare.obj")
    (tmp_path / "lost.obj").write_text("mtllib lost.mtl\n" + (tmp_path / "bare.obj").read_text())
    (tmp_path / "notex.mtl").write_text("newmtl m\nKd 1 0 0\nmap_Kd gone.png\n")
    (tmp_path / "notex.obj").write_text("mtllib notex.mtl\nusemtl m\n" + (tmp_path / "bare.obj").read_text())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_user_meshes(str(tmp_path), "m")
        load_user_meshes(str(tmp_path), "m")  # the second split's load: no second warning
    looks = [str(w.message) for w in caught if issubclass(w.category, MeshLookWarning)]
    assert len(looks) == 3, looks
    assert any("bare.obj: has no material library" in m for m in looks)
    assert any("lost.obj: names the material library lost.mtl" in m for m in looks)
    assert any("notex.obj: uses the texture gone.png" in m for m in looks)


def _textured_glb(rgb) -> bytes:
    from PIL import Image

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    texture = Image.fromarray(np.full((8, 8, 3), rgb, np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.PBRMaterial(
        baseColorTexture=texture))
    return trimesh.Scene([box]).export(file_type="glb")


def test_a_gltf_texture_that_is_missing_or_does_not_decode_is_one_warning_and_a_random_look(tmp_path):
    good = _textured_glb((200, 40, 40))
    (tmp_path / "good.glb").write_bytes(good)
    png = good.index(b"\x89PNG")
    (tmp_path / "cut.glb").write_bytes(good[:png + 40] + bytes(len(good) - png - 40))  # the PNG's data zeroed
    files = trimesh.exchange.gltf.export_gltf(trimesh.load(tmp_path / "good.glb"), embed_buffers=False)
    doc = json.loads(files.pop("model.gltf"))
    doc["images"] = [{"uri": "paint.png"}]  # a texture file beside the .gltf, which is not there
    (tmp_path / "split.gltf").write_text(json.dumps(doc))
    for name, blob in files.items():
        (tmp_path / name).write_bytes(blob)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = {m.rel: m for m in load_user_meshes(str(tmp_path), "m")}
    looks = sorted(str(w.message) for w in caught if issubclass(w.category, MeshLookWarning))
    assert len(looks) == 2, looks
    assert "cut.glb: uses the texture embedded image 0, which does not decode as an image" in looks[0]
    assert looks[0].endswith("it gets a random look")
    assert "split.gltf: uses the texture paint.png, which is not there" in looks[1]
    assert loaded["cut.glb"].look is None and loaded["split.gltf"].look is None
    assert np.array_equal(loaded["good.glb"].look.base_color_texture[0, 0, :3], (200, 40, 40))


def test_infinite_vertices_are_named_before_any_repair_and_big_meshes_are_decimated(tmp_path):
    (tmp_path / "inf.obj").write_text("v 0 0 0\nv 1 0 0\nv inf 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    big = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces
    big.export(tmp_path / "big.ply")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = load_user_meshes(str(tmp_path), "m", max_faces=2000)
    messages = [str(w.message) for w in caught]
    assert any("inf.obj: skipped: non-finite vertex coordinates (1 infinite of 4 vertices)" in m for m in messages)
    assert any("big.ply: 20480 faces is over the budget of 2000" in m for m in messages)
    (mesh,) = [m.mesh for m in loaded]
    assert 100 < len(mesh.faces) <= 2000
    assert mesh.extents.max() == pytest.approx(0.1, rel=0.05)


def test_each_mesh_warning_prints_once_as_one_line(tmp_path):
    trimesh.creation.box((0.1, 0.06, 0.04)).export(tmp_path / "good.stl")
    trimesh.creation.icosphere(radius=0.04).export(tmp_path / "ball.stl")
    (tmp_path / "broken.obj").write_text("this is not a mesh\n")
    code = ("import sys; sys.modules['bpy'] = None\n"
            "from pipeline.core.scene.user_meshes import show_mesh_warnings_plainly\n"
            "from pipeline.core.scene.assets import build_library\n"
            "from pipeline.core.config.config import ObjectsConfig\n"
            "show_mesh_warnings_plainly()\n"
            f"cfg = ObjectsConfig(families=(), mesh_dir={str(tmp_path)!r}, val_fraction=0.5)\n"
            "print(len(build_library(cfg, 0, 'train')) + len(build_library(cfg, 0, 'val')))\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "2"
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"warning: {tmp_path / 'broken.obj'}: skipped"), out.stderr


def test_masses_come_from_volume_and_the_material_density():
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    cereal = trimesh.creation.box((0.30, 0.20, 0.07))  # a real cereal box: 4.2 litres of mostly air
    can = trimesh.creation.cylinder(radius=0.033, height=0.115)  # a 400 ml food can, full
    lib = [Asset("cereal", "box", "train", cereal, False, volume_m3=cereal.volume),
           Asset("can", "can", "train", can, False, volume_m3=can.volume)]
    masses = {"cereal": [], "can": []}
    for seed in range(6):
        for o in sample_scene(SceneConfig(), lib, 1, "train", seed).objects:
            masses[o.asset.name].append(o.mass_kg)
    assert max(masses["cereal"]) < 0.6 and min(masses["can"]) > 0.35
    density = {k: np.mean(v) / {"cereal": cereal.volume, "can": can.volume}[k] for k, v in masses.items()}
    assert density["cereal"] < 150 < 900 < density["can"]


def test_scale_jitter_makes_exact_scaled_models(tmp_path):
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    trimesh.creation.box((0.1, 0.06, 0.04)).export(tmp_path / "block.stl")
    cfg = SceneConfig().replace(objects={"families": [], "mesh_dir": str(tmp_path), "val_fraction": 0.0,
                                         "scale_jitter": 0.2, "count": [8, 8]})
    lib = build_library(cfg.objects, 0, "train")
    objs = sample_scene(cfg, lib, 1, "train", 3).objects
    scales = {o.asset.scale for o in objs}
    assert len(scales) > 3 and all(0.8 <= s <= 1.2 for s in scales)
    for o in objs:
        assert o.asset.name == f"user_block_s{round(o.asset.scale * 1000):04d}"
        assert o.asset.mesh.extents.max() == pytest.approx(0.1 * o.asset.scale, rel=1e-6)
        assert o.asset.volume_m3 == pytest.approx(0.1 * 0.06 * 0.04 * o.asset.scale ** 3, rel=1e-6)
    plain = sample_scene(cfg.replace(objects={"scale_jitter": 0.0}), lib, 1, "train", 3).objects
    assert [o.position for o in plain] != [] and {o.asset.name for o in plain} == {"user_block"}


def test_largest_first_drop_spawns_the_big_footprints_lowest():
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    # Flat plates of known footprint: 20 x 20, 10 x 10 and 4 x 4 cm, each 1 cm thick.
    sides = {"big": 0.2, "mid": 0.1, "small": 0.04}
    assets = [Asset(k, "user", "train", trimesh.creation.box((s, s, 0.01)), False) for k, s in sides.items()]
    cfg = SceneConfig().replace(objects={"count": [18, 18]}, physics={"drop_order": "largest_first"},
                                lighting={"hdris": []})
    spec = sample_scene(cfg, assets, 1, "train", 3)
    side = [sides[o.asset.name] for o in spec.objects]
    assert side == sorted(side, reverse=True), "pass indices follow the footprint, largest first"
    # Each spawn layer starts where the previous one is full: the bottom of an object's
    # bounding sphere never lies below that of an object spawned before it.
    bottom = [o.position[2] - float(np.linalg.norm(o.asset.mesh.vertices, axis=1).max()) for o in spec.objects]
    assert all(b >= a - 1e-9 for a, b in zip(bottom, bottom[1:]))
    assert bottom[-1] > bottom[0], "the small ones spawn in a higher layer than the big ones"
    # The same draw with the random order holds the same models, mixed.
    mixed = sample_scene(cfg.replace(physics={"drop_order": "random"}), assets, 1, "train", 3)
    assert sorted(o.asset.name for o in mixed.objects) == sorted(o.asset.name for o in spec.objects)
    assert [sides[o.asset.name] for o in mixed.objects] != side


def test_family_scale_scales_procedural_instances_and_leaves_user_meshes():
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    box = trimesh.creation.box((0.1, 0.06, 0.04))
    assets = [Asset("box_train_00", "box", "train", box, False, volume_m3=box.volume),
              Asset("mine", "user", "train", box.copy(), False, volume_m3=box.volume)]
    cfg = SceneConfig().replace(objects={"count": [12, 12], "family_scale": [1.5, 2.0]}, lighting={"hdris": []})
    spec = sample_scene(cfg, assets, 1, "train", 4)
    for o in spec.objects:
        k = float(o.asset.mesh.extents[0] / 0.1)
        if o.asset.family == "user":
            assert o.asset.name == "mine" and k == pytest.approx(1.0)
        else:
            assert 1.5 - 1e-3 <= k <= 2.0 + 1e-3 and o.asset.name.startswith("box_train_00_s")
            assert o.asset.volume_m3 == pytest.approx(box.volume * k ** 3, rel=1e-6)
    assert {o.asset.family for o in spec.objects} == {"box", "user"}
    plain = sample_scene(cfg.replace(objects={"family_scale": [1.0, 1.0]}), assets, 1, "train", 4)
    assert all(o.asset in assets for o in plain.objects)


def test_drop_waves_split_the_drop_order_and_each_spawns_from_the_bottom_layer():
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    assets = [Asset(f"b{i}", "user", "train", trimesh.creation.box((0.05, 0.04, 0.03)), False) for i in range(3)]
    cfg = SceneConfig().replace(objects={"count": [17, 17]}, lighting={"hdris": []})
    once = sample_scene(cfg, assets, 1, "train", 3)
    assert {o.wave for o in once.objects} == {0}
    spec = sample_scene(cfg.replace(physics={"waves": 3}), assets, 1, "train", 3)
    waves = [o.wave for o in spec.objects]
    assert waves == sorted(waves) and [waves.count(w) for w in range(3)] == [6, 6, 5]
    # The same models in the same order; every wave's lowest object spawns at the bottom layer.
    assert [o.asset.name for o in spec.objects] == [o.asset.name for o in once.objects]
    radius = float(np.linalg.norm(assets[0].mesh.vertices, axis=1).max())
    lowest = [min(o.position[2] for o in spec.objects if o.wave == w) - radius for w in range(3)]
    assert max(lowest) - min(lowest) < 1e-9
    assert max(o.position[2] for o in spec.objects) < max(o.position[2] for o in once.objects)


def test_upright_spawns_stand_on_their_base_turned_about_the_vertical_only():
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import sample_scene

    assets = [Asset(f"c{i}", "user", "train", trimesh.creation.cylinder(0.03, 0.1), False) for i in range(2)]
    cfg = SceneConfig().replace(objects={"count": [12, 12]}, lighting={"hdris": []})
    tumbled = sample_scene(cfg, assets, 1, "train", 3)
    standing = sample_scene(cfg.replace(physics={"upright": 1.0}), assets, 1, "train", 3)
    for o in standing.objects:
        w, x, y, z = o.quaternion
        assert x == y == 0.0 and abs(w * w + z * z - 1.0) < 1e-9
    assert any(abs(o.quaternion[1]) > 1e-3 for o in tumbled.objects)
    # Everything else is drawn as before: models, spawn points, materials, masses.
    for a, b in zip(tumbled.objects, standing.objects):
        assert (a.asset.name, a.position, a.material, a.mass_kg) == (b.asset.name, b.position, b.material, b.mass_kg)
    half = sample_scene(cfg.replace(physics={"upright": 0.5}), assets, 1, "train", 3)
    n_up = sum(o.quaternion[1] == o.quaternion[2] == 0.0 for o in half.objects)
    assert 0 < n_up < 12


def test_family_weights_set_each_familys_share_of_the_instances(tmp_path):
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.sampling import family_draw_weights, sample_scene

    trimesh.creation.box((0.1, 0.06, 0.04)).export(tmp_path / "block.stl")
    cfg = SceneConfig().replace(objects={"families": ["can", "box"], "models_per_family": 3, "mesh_dir": str(tmp_path),
                                         "val_fraction": 0.0, "family_weights": [6, 3, 1], "count": [20, 20]})
    lib = build_library(cfg.objects, 0, "train")  # 3 cans, 3 boxes, 1 user block
    p = family_draw_weights(cfg.objects, lib)
    assert [round(float(x), 6) for x in p] == [0.2] * 3 + [0.1] * 3 + [0.1]
    drawn = [o.asset.family for seed in range(60) for o in sample_scene(cfg, lib, 1, "train", seed).objects]
    share = {f: drawn.count(f) / len(drawn) for f in ("can", "box", "user")}
    assert abs(share["can"] - 0.6) < 0.05 and abs(share["box"] - 0.3) < 0.05 and abs(share["user"] - 0.1) < 0.04, share
    # Without weights every model is drawn alike (3 / 7 cans): the unweighted draw is today's.
    alike = [o.asset.family for seed in range(60)
             for o in sample_scene(cfg.replace(objects={"family_weights": []}), lib, 1, "train", seed).objects]
    assert abs(alike.count("can") / len(alike) - 3 / 7) < 0.05
