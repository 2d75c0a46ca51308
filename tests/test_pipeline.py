"""End-to-end: the CLI renders a dataset that stock pycocotools reads and whose masks,
poses, intrinsics and meshes agree with each other."""

import json
import os

import numpy as np
import pytest
import trimesh
from pycocotools.coco import COCO

from support import ROOT, render_cli
from pipeline.core.annotation.rle import decode_rle, mask_bbox
from pipeline.core.camera.geometry import rasterize_silhouette

pytestmark = pytest.mark.blender


def iou(a, b):
    union = (a | b).sum()
    return 1.0 if union == 0 else (a & b).sum() / union


def load(ds, split):
    return COCO(str(ds / "annotations" / f"{split}.json"))


@pytest.mark.parametrize("split", ["train", "val"])
def test_export_loads_in_pycocotools_and_masks_are_consistent(quick_dataset, split):
    coco = load(quick_dataset, split)
    assert coco.getImgIds() and coco.getAnnIds()
    assert coco.dataset["info"]["seed"] == 0
    for ann in coco.loadAnns(coco.getAnnIds()):
        img = coco.loadImgs(ann["image_id"])[0]
        amodal = coco.annToMask(ann).astype(bool)
        visible, occluded = decode_rle(ann["visible_mask"]), decode_rle(ann["occluded_mask"])
        assert amodal.shape == visible.shape == occluded.shape == (img["height"], img["width"])
        assert visible.any() and not (visible & ~amodal).any()
        assert np.array_equal(occluded, amodal & ~visible)
        assert np.array_equal(decode_rle(ann["inmodal_seg"]), visible)
        assert ann["area"] == amodal.sum() and ann["visible_area"] == visible.sum()
        assert ann["bbox"] == mask_bbox(amodal) and ann["visible_bbox"] == mask_bbox(visible)
        assert ann["inmodal_bbox"] == ann["visible_bbox"]
        assert ann["occlude_rate"] == pytest.approx(occluded.sum() / amodal.sum())
        assert os.path.isfile(quick_dataset / ann["mesh_file"])
    for img in coco.loadImgs(coco.getImgIds()):
        assert os.path.isfile(quick_dataset / img["file_name"]) and os.path.isfile(quick_dataset / img["depth_file"])
        orders = sorted(a["order"] for a in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])))
        assert orders == list(range(1, len(orders) + 1))
    # Results files load against it as a user's evaluation code would.
    ann = coco.loadAnns(coco.getAnnIds())[0]
    res = coco.loadRes([{"image_id": ann["image_id"], "category_id": 1, "segmentation": ann["segmentation"],
                         "score": 0.9}])
    assert len(res.getAnnIds()) == 1


def test_splits_use_disjoint_object_models(quick_dataset):
    names = {s: {a["asset"] for a in load(quick_dataset, s).dataset["annotations"]} for s in ("train", "val")}
    assert names["train"] and names["val"] and not names["train"] & names["val"]


def test_depth_map_agrees_with_object_poses(quick_dataset):
    from PIL import Image

    coco = load(quick_dataset, "train")
    img = coco.loadImgs(coco.getImgIds())[0]
    depth = np.array(Image.open(quick_dataset / img["depth_file"])).astype(float) * img["depth_scale_mm"] / 1000
    for ann in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
        visible = decode_rle(ann["visible_mask"])
        z = np.median(depth[visible])
        # Visible surface lies within the object's size of its centre's depth.
        assert abs(z - ann["pose"]["t_cam"][2]) < 0.15


def test_exported_intrinsics_poses_and_meshes_reproduce_the_amodal_masks(quick_dataset):
    checked = 0
    for split in ("train", "val"):
        coco = load(quick_dataset, split)
        for ann in coco.loadAnns(coco.getAnnIds()):
            img = coco.loadImgs(ann["image_id"])[0]
            mesh = trimesh.load(quick_dataset / ann["mesh_file"], force="mesh")
            R, t = np.array(ann["pose"]["R_cam"]), np.array(ann["pose"]["t_cam"])
            proj = rasterize_silhouette(mesh.vertices @ R.T + t, mesh.faces, np.array(img["K"]),
                                        img["height"], img["width"])
            score = iou(proj, coco.annToMask(ann).astype(bool))
            assert score >= 0.97, f"annotation {ann['id']} ({ann['asset']}): IoU {score:.3f}"
            checked += 1
    assert checked >= 10


def strip_time(ds):
    out = {}
    for split in ("train", "val"):
        data = json.loads((ds / "annotations" / f"{split}.json").read_text())
        data["info"].pop("date_created")
        out[split] = data
    return out


@pytest.mark.slow
def test_same_preset_and_seed_give_identical_annotations(quick_dataset, tmp_path):
    proc = render_cli(tmp_path / "again")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert strip_time(tmp_path / "again") == strip_time(quick_dataset)


@pytest.mark.slow
def test_another_seed_gives_another_dataset(quick_dataset, tmp_path):
    proc = render_cli(tmp_path / "seed1", "--seed", "1", "--num", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    other = json.loads((tmp_path / "seed1" / "annotations" / "train.json").read_text())
    mine = json.loads((quick_dataset / "annotations" / "train.json").read_text())
    assert other["images"][0]["seed"] != mine["images"][0]["seed"]
    assert other["annotations"][0]["segmentation"] != mine["annotations"][0]["segmentation"]


@pytest.mark.parametrize("text, expected", [
    ("[objects]\nshape = 'round'\n", "objects.shape: unknown key"),
    ("[render]\nsamples = 'lots'\n", "render.samples: expected a number"),
    ("[objects]\ncount = [20, 15]\n", "objects.count: min 20 > max 15"),
    ("[objects]\nmesh_dir = 'missing_meshes'\n", "objects.mesh_dir: folder"),
])
def test_bad_presets_exit_2_naming_the_problem_and_write_nothing(tmp_path, text, expected):
    preset = tmp_path / "bad.toml"
    preset.write_text(text)
    out = tmp_path / "out"
    proc = render_cli(out, preset=str(preset))
    assert proc.returncode == 2
    assert expected in proc.stderr and str(preset) in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("args, expected", [
    (["--set", "render.samples=0"], "render.samples: 0 is below the minimum 1"),
    (["--set", "render.nonsense=3"], "render.nonsense: unknown key"),
    (["--num", "0"], "--num: expected at least 1 image"),
    (["--shard", "3/2"], "--shard: need 1 <= K <= N"),
])
def test_bad_flags_exit_2_and_write_nothing(tmp_path, args, expected):
    out = tmp_path / "out"
    proc = render_cli(out, *args)
    assert proc.returncode == 2 and expected in proc.stderr
    assert not out.exists()


def test_missing_preset_file_exits_2(tmp_path):
    proc = render_cli(tmp_path / "out", preset=str(tmp_path / "nope.toml"))
    assert proc.returncode == 2 and "preset file not found" in proc.stderr


@pytest.mark.slow
def test_user_mesh_folder_renders_and_skips_bad_files(tmp_path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.08, 0.05, 0.03)).export(meshes / "block.stl")
    trimesh.creation.cylinder(radius=0.03, height=0.1, sections=24).export(meshes / "rod.obj")
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(meshes / "ball.ply")
    trimesh.creation.capsule(height=0.06, radius=0.02).export(meshes / "pill.off")
    (meshes / "broken.obj").write_text("this is not a mesh\n")
    preset = tmp_path / "user.toml"
    preset.write_text("[objects]\nfamilies = []\nmesh_dir = 'meshes'\ncount = [4, 5]\nval_fraction = 0.5\n"
                      "[camera]\nwidth_px = 96\nheight_px = 72\n[render]\nsamples = 2\ndenoise = false\n"
                      "[output]\nnum_train = 1\nnum_val = 1\n")
    proc = render_cli(tmp_path / "out", preset=str(preset))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "broken.obj" in proc.stderr + proc.stdout
    anns = {s: load(tmp_path / "out", s).dataset["annotations"] for s in ("train", "val")}
    assets = {s: {a["asset"] for a in anns[s]} for s in anns}
    assert all(a.startswith("user_") for s in assets for a in assets[s])
    assert assets["train"] and not assets["train"] & assets["val"]


@pytest.mark.parametrize("make", ["file", "foreign folder"])
def test_out_must_be_a_new_folder_or_a_dataset(tmp_path, make):
    out = tmp_path / "out"
    if make == "file":
        out.write_text("not a folder")
    else:
        out.mkdir()
        (out / "holiday.jpg").write_bytes(b"\xff\xd8")
    proc = render_cli(out, "--num", "1")
    assert proc.returncode == 2
    if make == "file":
        assert "is a file, not a dataset folder" in proc.stderr and out.read_text() == "not a folder"
    else:
        assert "holds no Amodal Studio dataset" in proc.stderr
        assert [p.name for p in out.iterdir()] == ["holiday.jpg"]


def test_cycles_gets_the_preset_sampling_or_the_measured_fallback_without_a_denoiser(bpy_module, monkeypatch):
    """With OpenImageDenoise: the preset's samples, threshold and minimum. Without it: the
    fallback's samples and threshold with Cycles' automatic minimum (as it was measured). The
    sampling is decided once (``photoreal_sampling``) and written as decided."""
    from pipeline.blender import cycles
    from pipeline.core.config.config import SceneConfig

    render = SceneConfig().replace(render={"adaptive_threshold": 0.07, "adaptive_min_samples": 16}).render
    scene = bpy_module.data.scenes.new("sampling_probe")
    try:
        monkeypatch.setattr(cycles, "denoiser_available", lambda: True)
        assert cycles.photoreal_sampling(render) == cycles.Sampling(64, 0.07, 16, "OPENIMAGEDENOISE")
        cycles.configure_photoreal(scene, render)
        c = scene.cycles
        assert (c.samples, c.adaptive_min_samples, c.use_denoising) == (64, 16, True)
        assert c.use_adaptive_sampling and abs(c.adaptive_threshold - 0.07) < 1e-6
        monkeypatch.setattr(cycles, "denoiser_available", lambda: False)
        monkeypatch.setattr(cycles, "pick_device", lambda device: "CPU")
        assert cycles.photoreal_sampling(render) == cycles.Sampling(1024, 0.01, 0, None)
        cycles.configure_photoreal(scene, render)
        assert (c.samples, c.adaptive_min_samples, c.use_denoising) == (1024, 0, False)
        assert abs(c.adaptive_threshold - 0.01) < 1e-6
        cycles.configure_sampling(scene, render, cycles.ONE_SAMPLE)
        assert (c.samples, c.use_adaptive_sampling, c.use_denoising) == (1, False, False)
        c.light_sampling_threshold = 0.5  # a scene (or a Blender) with another light threshold
        cycles.configure_photoreal(scene, render)
        assert abs(c.light_sampling_threshold - 0.01) < 1e-9  # set, not inherited
    finally:
        bpy_module.data.scenes.remove(scene)


def test_cycles_gets_the_preset_glossy_filter_path_guiding_and_sampling_pattern(bpy_module):
    """render.filter_glossy defaults to Cycles' own 1.0 (what the pipeline always rendered
    with) and, like render.path_guiding and render.sampling_pattern, reaches the scene as the
    preset says, whatever pattern the scene had (the factory start-up scene's is tabulated Sobol,
    a new scene's "automatic")."""
    from pipeline.blender import cycles
    from pipeline.core.config.config import SceneConfig

    scene = bpy_module.data.scenes.new("glossy_probe")
    try:
        scene.cycles.sampling_pattern = "TABULATED_SOBOL"
        cycles.configure_look(scene, SceneConfig().render)
        assert scene.cycles.blur_glossy == pytest.approx(1.0) and not scene.cycles.use_guiding
        assert scene.cycles.sampling_pattern == "BLUE_NOISE"  # the default preset's
        render = SceneConfig().replace(render={"filter_glossy": 0.0, "path_guiding": True,
                                               "sampling_pattern": "tabulated_sobol"}).render
        cycles.configure_look(scene, render)
        assert scene.cycles.blur_glossy == 0.0 and scene.cycles.use_guiding
        assert scene.cycles.sampling_pattern == "TABULATED_SOBOL"
    finally:
        bpy_module.data.scenes.remove(scene)


def test_the_pipelines_world_gets_the_preset_importance_map_and_an_artists_world_does_not(bpy_module):
    """render.world_map_px sizes the importance map of the HDRI world build_scene made; a
    world the pipeline did not make (an artist's) keeps its own."""
    from pipeline.blender import cycles
    from pipeline.blender.scene import MADE_TAG
    from pipeline.core.config.config import SceneConfig

    scene = bpy_module.data.scenes.new("world_map_probe")
    world = bpy_module.data.worlds.new("world_map_probe")
    try:
        scene.world = world
        world.cycles.sample_map_resolution = 300
        render = SceneConfig().replace(render={"world_map_px": 1024}).render
        cycles.configure_look(scene, render)
        assert world.cycles.sample_map_resolution == 300
        world[MADE_TAG] = 1
        cycles.configure_look(scene, render)
        assert world.cycles.sample_map_resolution == 1024
        cycles.configure_look(scene, SceneConfig().render)
        assert world.cycles.sample_map_resolution == SceneConfig().render.world_map_px
    finally:
        bpy_module.data.scenes.remove(scene)
        bpy_module.data.worlds.remove(world)
