"""The user's calibrated camera, rendered for real: Blender's image has exactly the file's K (an
off-centre principal point, fx != fy) and the lens distortion, on every output alike; the
records carry the file's numbers and the exported meshes, projected through them, find the
amodal masks."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image

from support import ROOT, dataset_files, render_cli
from benchmarks.calibrated_camera import mesh_ious
from pipeline.core.camera.geometry import project, record_distortion

# A strongly distorted (about 8 px of barrel at the corners), off-centre (8 px left, 7 px down) camera
# with fx != fy, as OpenCV's calibration sample writes it.
CALIBRATION = """%YAML:1.0
---
calibration_time: "Fri 25 Dec 2026 06:00:00 UTC"
image_width: 160
image_height: 120
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 300., 0., 71.3, 0., 306., 66.8, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.9, 0.7, 0.004, -0.006, 0. ]
avg_reprojection_error: 0.25
"""
PRESET = """[objects]
count = [8, 10]
models_per_family = 2
[camera]
calibration = "cal.yaml"
{camera}
[lighting]
hdris = []
area_lights = [1, 1]
[render]
samples = 4
denoise = false
[output]
num_train = 1
num_val = {num_val}
"""


def _preset(folder, camera="", num_val=1):
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "cal.yaml"), "w") as fh:
        fh.write(CALIBRATION)
    path = os.path.join(folder, "p.toml")
    with open(path, "w") as fh:
        fh.write(PRESET.format(camera=camera, num_val=num_val))
    return path


def _spheres_image(bpy, K, dist, width, height, n=14):
    """Render n small spheres through a camera with ``K`` and ``dist`` as the pipeline does; returns
    (visible ids of the stored image, the spheres' centres projected by the camera model)."""
    from pipeline.blender.passes import render_photoreal
    from pipeline.blender.scene import BuiltScene, _camera, _link, clear_scene
    from pipeline.core.config.config import RenderConfig
    from pipeline.core.camera.geometry import look_down_rotation, world_to_camera
    from pipeline.core.scene.sampling import CameraSpec
    from pipeline.generate import lens_distort

    scene = bpy.context.scene
    clear_scene(scene)
    for ob in [ob for ob in bpy.data.objects if ob.name.startswith("sphere")]:  # an earlier test's probe
        bpy.data.objects.remove(ob, do_unlink=True)
    coll = bpy.data.collections.new("probe")
    scene.collection.children.link(coll)
    scene.world = bpy.data.worlds.new("probe")
    built = BuiltScene(scene=scene, collection=coll)
    R = look_down_rotation(0.0, 0.0, 0.0)
    cam = CameraSpec(position=(0.0, 0.0, 1.0), R_world_from_cam=tuple(map(tuple, R.tolist())), focal_mm=1.0,
                     sensor_width_mm=36.0, width=width, height=height, calibrated_K=tuple(map(tuple, K)),
                     dist=tuple(dist), distortion_applied=bool(dist))
    _camera(built, cam)
    R_cw, t_cw = world_to_camera(R, np.array(cam.position))
    rng = np.random.default_rng(1)
    sphere = trimesh.creation.icosphere(3, radius=0.012)
    centres, pixels = [], []
    while len(centres) < n:  # apart on the image, so that no sphere hides part of another
        px = np.array([rng.uniform(10, width - 10), rng.uniform(10, height - 10)])
        if any(np.linalg.norm(px - q) < 16 for q in pixels):
            continue
        pixels.append(px)
        k = len(centres) + 1
        p = R @ (rng.uniform(0.8, 1.1) * np.linalg.inv(K) @ np.array([*px, 1.0])) + np.array(cam.position)
        me = bpy.data.meshes.new(f"sphere{k}")
        me.from_pydata((sphere.vertices + p).tolist(), [], sphere.faces.tolist())
        ob = _link(built, f"sphere{k}", me)
        ob.pass_index = k
        built.objects[k] = ob
        centres.append(p)
    _, ids, _ = render_photoreal(built, RenderConfig(samples=1, denoise=False))
    assert ids.shape == cam.render_canvas()[2:0:-1]
    return lens_distort(cam, ids), project(np.array(centres) @ R_cw.T + t_cw, K, dist or None)


@pytest.mark.parametrize("dist", [(), (-0.35, 0.12, 0.002, -0.003, -0.02)], ids=["pinhole", "distorted"])
def test_a_rendered_point_lands_where_K_says(bpy_module, dist):
    # Off-centre by 20 px left and 12 px down; fx != fy where the lens distorts, so the canvas path runs too.
    fy = 300.0 if not dist else 310.0
    K = np.array([[300.0, 0.0, 79.5], [0.0, fy, 86.5], [0.0, 0.0, 1.0]])
    ids, uv = _spheres_image(bpy_module, K, list(dist), 200, 150)
    assert ids.shape == (150, 200)
    errors = []
    for k, (u, v) in enumerate(uv, start=1):
        ys, xs = np.nonzero(ids == k)
        if len(xs) >= 20 and 6 < u < 193 and 6 < v < 143:
            errors.append((xs.mean() - u, ys.mean() - v))
    errors = np.abs(np.array(errors))
    assert len(errors) >= 10 and errors.mean() < 0.2 and errors.max() < 0.5, errors


@pytest.mark.slow  # guards the README's camera.calibration promise; about 50 s (three renders)
def test_a_distorted_off_centre_calibration_renders_and_the_meshes_find_the_amodal_masks(tmp_path):
    preset = _preset(str(tmp_path / "in"))
    out = tmp_path / "out"
    proc = render_cli(out, preset=preset)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for split in ("train", "val"):
        with open(out / "annotations" / f"{split}.json") as fh:
            im = json.load(fh)["images"][0]
        assert im["K"] == [[300.0, 0.0, 71.3], [0.0, 306.0, 66.8], [0.0, 0.0, 1.0]]  # the file's, exactly
        assert im["dist_coeffs"] == [-0.9, 0.7, 0.004, -0.006, 0.0] and im["distortion_applied"] is True
        assert (im["width"], im["height"]) == (160, 120) and im["calibration_file"] == "cal.yaml"
        for key in ("file_name", "depth_file"):
            assert Image.open(out / im[key]).size == (160, 120)
    ious = mesh_ious(str(out))
    assert len(ious) >= 8 and ious.min() >= 0.95, ious
    # The same meshes through a pinhole with the same K miss: the distortion is in the masks.
    assert mesh_ious(str(out), use_distortion=False).min() < 0.85
    check = subprocess.run([sys.executable, "-m", "pipeline.check", str(out), "--no-pictures"], capture_output=True,
                           text=True, cwd=ROOT, timeout=300)
    assert check.returncode == 0 and "reprojection" in check.stdout, check.stdout[-2000:] + check.stderr[-1000:]
    # Resumed after losing the val image (its record, RGB and depth): the same files again.
    again = tmp_path / "again"
    shutil.copytree(out, again, ignore=shutil.ignore_patterns("check"))
    for rel in ("records/val/000002.json", "images/val/000002.png", "depth/val/000002.png"):
        os.remove(again / rel)
    proc = render_cli(again, preset=preset)
    assert proc.returncode == 0 and "resuming: 1 of 2 images already done" in proc.stdout, proc.stderr[-2000:]
    assert dataset_files(again) == dataset_files(out)


@pytest.mark.slow  # a render, about 15 s
def test_undistorted_images_keep_the_file_K_and_say_so(tmp_path):
    out = tmp_path / "out"
    proc = render_cli(out, preset=_preset(str(tmp_path / "in"), 'distortion = "undistorted"', num_val=0))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    with open(out / "annotations" / "train.json") as fh:
        im = json.load(fh)["images"][0]
    assert im["distortion_applied"] is False and im["dist_coeffs"] == [-0.9, 0.7, 0.004, -0.006, 0.0]
    assert record_distortion(im) is None
    ious = mesh_ious(str(out))  # the record's distortion: none, as the images are undistorted
    assert len(ious) >= 3 and ious.min() >= 0.95, ious


# The CLI's path for one bad file; every kind of bad file is named by tests/core/test_calibration.py.
@pytest.mark.parametrize("change,expected", [
    (("   cols: 5\n   dt: d\n   data: [ -0.9, 0.7, 0.004, -0.006, 0. ]", "   cols: 3\n   dt: d\n   data: [ -0.9, 0.7, 0.004 ]"),
     "distortion_coefficients has 3 coefficients"),
])
def test_a_bad_calibration_file_is_one_error_line_and_exit_2(tmp_path, change, expected):
    preset = _preset(str(tmp_path / "in"))
    cal = tmp_path / "in" / "cal.yaml"
    cal.write_text(cal.read_text().replace(*change))
    proc = render_cli(tmp_path / "out", preset=preset)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert str(cal) in lines[0] and expected in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_a_size_that_contradicts_the_calibration_is_refused_naming_both(tmp_path):
    proc = render_cli(tmp_path / "out", "--set", "camera.width_px=320", preset=_preset(str(tmp_path / "in")))
    assert proc.returncode == 2 and "camera.width_px = 320 contradicts the calibration" in proc.stderr
    assert "160x120" in proc.stderr and not (tmp_path / "out").exists()
