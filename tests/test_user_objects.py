"""Real object models end to end: their own looks render, their sizes and BOP ids survive
export, categories load in pycocotools, and settled objects do not sink into anything."""

import colorsys
import dataclasses
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image
from pycocotools.coco import COCO

from support import ROOT, render_cli
from benchmarks.user_objects import MODELS, write_object_folder
from pipeline.core.annotation.rle import decode_rle
from pipeline.core.camera.geometry import rasterize_silhouette
from pipeline.core.scene.contacts import find_penetrations

pytestmark = pytest.mark.blender

PRESET = """[objects]
families = []
mesh_dir = "objects"
mesh_units = "cm"
count = [6, 7]
val_fraction = 0.0
categories = "folder"
[camera]
width_px = 128
height_px = 96
[lighting]
hdris = []
color_temperature_k = 6500.0
area_power_w = 25.0  # dim enough that no colour saturates to white
[render]
samples = 4
denoise = false
[output]
num_train = 2
num_val = 0
"""


def _asset_rel(asset: str) -> str:
    for rel in MODELS:
        if asset == "user_" + re.sub(r"[^A-Za-z0-9_-]", "_", os.path.splitext(rel)[0]):
            return rel
    raise KeyError(asset)


@pytest.fixture(scope="module")
def objects_dataset(tmp_path_factory):
    pytest.importorskip("bpy", reason="bpy is not installed; `pip install bpy==5.0.1`")
    root = tmp_path_factory.mktemp("user_objects")
    write_object_folder(str(root / "objects"))
    (root / "objects.toml").write_text(PRESET)
    proc = render_cli(root / "out", preset=str(root / "objects.toml"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return root / "out", proc


def test_rendered_colour_of_unoccluded_objects_is_their_own(objects_dataset):
    from scipy.ndimage import distance_transform_edt

    out, _ = objects_dataset
    coco = COCO(str(out / "annotations" / "train.json"))
    checked = set()
    for ann in coco.loadAnns(coco.getAnnIds()):
        visible = decode_rle(ann["visible_mask"])
        if ann["occlude_rate"] > 0.02 or ann["truncated"] or visible.sum() < 25:
            continue
        img = coco.loadImgs(ann["image_id"])[0]
        rgb = np.asarray(Image.open(out / img["file_name"]).convert("RGB"), float) / 255.0
        inner = distance_transform_edt(visible) >= 2  # away from the silhouette's anti-aliased edge
        pixel = np.median(rgb[inner], axis=0)
        rel = _asset_rel(ann["asset"])
        want = colorsys.rgb_to_hsv(*(np.asarray(MODELS[rel][0]) / 255.0))
        got = colorsys.rgb_to_hsv(*pixel)
        hue_gap = min(abs(got[0] - want[0]), 1 - abs(got[0] - want[0])) * 360
        assert got[1] > 0.12 and hue_gap < 30, f"{rel}: rendered {np.round(pixel, 3)}, its look is {MODELS[rel][0]}"
        assert ann["material"] in ("own", "metal")
        checked.add(rel)
    assert len(checked) >= 3, checked


def test_exported_meshes_keep_the_file_sizes_and_reproject(objects_dataset):
    out, _ = objects_dataset
    coco = COCO(str(out / "annotations" / "train.json"))
    for ann in coco.loadAnns(coco.getAnnIds()):
        mesh = trimesh.load(out / ann["mesh_file"], force="mesh")
        assert mesh.extents.max() == pytest.approx(MODELS[_asset_rel(ann["asset"])][1], rel=1e-5)
        img = coco.loadImgs(ann["image_id"])[0]
        R, t = np.array(ann["pose"]["R_cam"]), np.array(ann["pose"]["t_cam"])
        proj = rasterize_silhouette(mesh.vertices @ R.T + t, mesh.faces, np.array(img["K"]), img["height"],
                                    img["width"])
        amodal = coco.annToMask(ann).astype(bool)
        iou = (proj & amodal).sum() / max((proj | amodal).sum(), 1)
        assert iou >= 0.9 if amodal.sum() < 60 else iou >= 0.97, (ann["asset"], iou)


def test_categories_bop_ids_and_the_checker(objects_dataset):
    out, proc = objects_dataset
    coco = COCO(str(out / "annotations" / "train.json"))
    names = {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())}
    assert set(names.values()) <= {"bop", "parts"} and len(names) == 2
    for ann in coco.loadAnns(coco.getAnnIds()):
        rel = _asset_rel(ann["asset"])
        assert names[ann["category_id"]] == rel.split("/")[0]
        if rel.startswith("bop/"):
            assert ann["bop_obj_id"] == int(rel[-10:-4])
        else:
            assert "bop_obj_id" not in ann
    check = subprocess.run([sys.executable, "-m", "pipeline.check", str(out), "--no-pictures",
                            "--target", "100,0,0"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stdout[-2000:] + check.stderr[-2000:]
    assert "ok   disjoint_geometry" in check.stdout
    rates = [a["occlude_rate"] for a in coco.loadAnns(coco.getAnnIds())]
    low = 100.0 * sum(r < 0.2 for r in rates) / len(rates)
    assert f"low {low:.2f} % (target 100.00, {low - 100:+.2f})" in check.stdout


def _heavy_box_over_plate(plate_m: float, plate_kg: float, heavy_kg: float, drop_z: float):
    """A 22 x 20 x 12 cm box of ``heavy_kg`` spawned at height ``drop_z`` over a 14 x 12 cm plate
    ``plate_m`` thick of ``plate_kg`` lying on the bin's floor: (spec, built scene)."""
    from pipeline.blender.scene import build_scene
    from pipeline.core.scene.assets import Asset
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.materials import MaterialSpec
    from pipeline.core.scene.sampling import sample_scene

    heavy = trimesh.creation.box((0.22, 0.2, 0.12))
    plate = trimesh.creation.box((0.14, 0.12, plate_m))
    assets = [Asset("heavy", "user", "train", heavy, False, volume_m3=heavy.volume),
              Asset("plate", "user", "train", plate, False, volume_m3=plate.volume)]
    cfg = SceneConfig().replace(objects={"count": [2, 2], "families": ["box"]}, lighting={"hdris": []})
    spec = sample_scene(cfg, assets, 1, "train", 5)
    look = MaterialSpec("plastic", (0.5, 0.5, 0.5))
    objs = (dataclasses.replace(spec.objects[0], asset=assets[1], position=(0.0, 0.0, plate_m / 2 + 0.001),
                                quaternion=(1.0, 0.0, 0.0, 0.0), mass_kg=plate_kg, material=look),
            dataclasses.replace(spec.objects[1], asset=assets[0], position=(0.01, 0.0, drop_z),
                                quaternion=(1.0, 0.0, 0.0, 0.0), mass_kg=heavy_kg, material=look))
    spec = dataclasses.replace(spec, objects=objs)
    return spec, build_scene(spec)


def test_heavy_object_dropped_on_a_thin_light_one_sinks_into_nothing(bpy_module):
    from pipeline.blender.physics import simulate_drop
    from pipeline.core.config.config import PhysicsConfig

    spec, built = _heavy_box_over_plate(0.004, 0.005, 40.0, 0.35)
    result = simulate_drop(built, spec, PhysicsConfig())
    poses = {k: (built.specs[k].asset.mesh, np.array(ob.matrix_world)) for k, ob in built.objects.items()}
    assert find_penetrations(poses, spec.bin, 0.002) == []
    # Both either rest on top of each other, or the one that sank in was removed and counted.
    assert set(poses) | set(result.sunk) | set(result.removed) == {1, 2}
    assert 2 in poses and poses[2][1][2, 3] < 0.1, "the heavy box did not come to rest in the bin"


def test_a_light_plate_hit_from_above_is_not_knocked_through_the_floor(bpy_module):
    """A 5 kg box falling 60 cm onto a 20 g, 2 cm plate lying on the floor: the plate stays on
    top of the floor. The drop collided with the bin's own triangle mesh before, and the plate
    came out below its 12 mm floor, onto the ground, and was removed as sunk."""
    from pipeline.blender.physics import simulate_drop
    from pipeline.core.config.config import PhysicsConfig

    spec, built = _heavy_box_over_plate(0.02, 0.02, 5.0, 0.6)
    objects_before = set(bpy_module.data.objects)
    result = simulate_drop(built, spec, PhysicsConfig())
    assert result.sunk == () and result.removed == ()
    z = {k: float(np.array(ob.matrix_world)[2, 3]) for k, ob in built.objects.items()}
    assert abs(z[1] - 0.01) < 0.002, f"the plate lies at z = {z[1]:.4f} m, not on the floor (0.01)"
    assert z[2] > 0.06, "the heavy box did not land on the plate"
    # The drop's collision boxes are gone with it, and the bin and ground got no rigid body.
    assert set(bpy_module.data.objects) == objects_before
    assert all(ob.rigid_body is None for ob in built.statics)


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_default_scenes_that_sank_objects_into_the_floor_now_keep_them(bpy_module):
    """Four default-preset scenes in which objects landing on a cup or mug knocked it through
    the bin's floor (6 objects in 12 scenes were removed so): they now keep every object in
    the bin, none deeper than the tolerance anywhere."""
    from pipeline.blender.physics import simulate_drop
    from pipeline.blender.scene import build_scene
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries

    cfg = load_preset(os.path.join(ROOT, "presets", "default.toml"))
    libraries = load_libraries(cfg)
    jobs = plan_images(cfg.replace(output={"num_train": 10, "num_val": 0}))
    for n in (1, 2, 4, 9):
        job = jobs[n]
        spec = sample_scene(cfg, libraries[job.split], job.image_id, job.split, job.seed)
        built = build_scene(spec)
        result = simulate_drop(built, spec, cfg.physics)
        assert result.sunk == (), f"scene {n}: objects {result.sunk} sank into something"
        poses = {k: (built.specs[k].asset.mesh, np.array(ob.matrix_world)) for k, ob in built.objects.items()}
        assert find_penetrations(poses, spec.bin, cfg.physics.max_penetration_m) == []


def _two_plate_scene(waves, tall=False):
    from pipeline.blender.scene import build_scene
    from pipeline.core.scene.assets import Asset
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.materials import MaterialSpec
    from pipeline.core.scene.sampling import sample_scene

    a_mesh = trimesh.creation.box((0.22, 0.22, 0.12) if tall else (0.12, 0.12, 0.01))
    b_mesh = trimesh.creation.box((0.15, 0.15, 0.01))
    assets = [Asset("a", "user", "train", a_mesh, False, volume_m3=a_mesh.volume),
              Asset("b", "user", "train", b_mesh, False, volume_m3=b_mesh.volume)]
    spec = sample_scene(SceneConfig().replace(objects={"count": [2, 2]}, lighting={"hdris": []}),
                        assets, 1, "train", 5)
    look = MaterialSpec("plastic", (0.5, 0.5, 0.5))
    # "a" spawns high, "b" low, right below it: dropped together, b lands first.
    objs = (dataclasses.replace(spec.objects[0], asset=assets[0], position=(0.0, 0.0, 0.35),
                                quaternion=(1.0, 0.0, 0.0, 0.0), mass_kg=0.3, material=look, wave=0),
            dataclasses.replace(spec.objects[1], asset=assets[1], position=(0.0, 0.0, 0.05 if tall else 0.15),
                                quaternion=(1.0, 0.0, 0.0, 0.0), mass_kg=0.3, material=look, wave=waves - 1))
    spec = dataclasses.replace(spec, objects=objs)
    return spec, build_scene(spec)


@pytest.mark.parametrize("case", ["together", "waves", "waves_lifted"])
def test_drop_waves_release_a_wave_after_the_previous_one_settled(bpy_module, case):
    """Waves decide who lands first whatever the spawn heights, and a wave whose spawn would
    touch the settled pile is lifted clear of it first."""
    from pipeline.blender.physics import simulate_drop
    from pipeline.core.config.config import PhysicsConfig

    spec, built = _two_plate_scene(waves=1 if case == "together" else 2, tall=case == "waves_lifted")
    result = simulate_drop(built, spec, PhysicsConfig())
    assert result.settled and not result.removed and not result.sunk
    z = {k: float(np.array(ob.matrix_world)[2, 3]) for k, ob in built.objects.items()}
    poses = {k: (built.specs[k].asset.mesh, np.array(ob.matrix_world)) for k, ob in built.objects.items()}
    assert find_penetrations(poses, spec.bin, 0.002) == []
    if case == "together":
        assert z[1] > z[2], "dropped together, the lower-spawned plate lands first, under the other"
    else:
        assert z[2] > z[1], "in the second wave, the plate lands on the first wave's object"
    if case == "waves_lifted":
        # b spawned inside where the 12 cm high block came to rest; lifted clear, it lies on top.
        assert z[2] > 0.12
