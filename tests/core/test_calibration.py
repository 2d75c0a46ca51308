"""The user's calibrated camera, without Blender: reading OpenCV and ROS calibration files as their
own writers produce them, OpenCV's projection with distortion, the lens map that puts the
distortion on a pinhole render, and the config and fingerprint rules around the file."""

import os

import cv2
import numpy as np
import pytest
import trimesh

from pipeline.core.camera.distortion import (DistortionError, check_lens, distort_image, lens_map, render_canvas,
                                      undistort_normalized)
from pipeline.core.camera.geometry import (blender_lens, intrinsics, project, rasterize_silhouette, record_distortion)
from pipeline.core.config.calibration import load_calibration, parse_calibration_text
from pipeline.core.config.config import ConfigError, load_preset
from pipeline.core.folder.dataset import prepare_output

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLES = os.path.join(ROOT, "presets", "calibration")
K = np.array([[610.5, 0.0, 301.2], [0.0, 605.25, 255.7], [0.0, 0.0, 1.0]])
MODELS = {
    "k1k2p1p2": [-0.3, 0.1, 0.001, -0.002],
    "plumb_bob": [-0.3, 0.1, 0.001, -0.002, -0.02],
    "rational": [0.412, -0.105, 0.0004, -0.0009, -0.0032, 0.771, -0.066, -0.0187],
    "thin_prism": [-0.3, 0.1, 0.001, -0.002, -0.02, 0.0, 0.0, 0.0, 0.001, -0.002, 0.003, 0.0005],
}


@pytest.mark.parametrize("name", MODELS)
def test_project_matches_cv2_project_points(name):
    P = np.random.default_rng(0).uniform([-0.4, -0.3, 0.7], [0.4, 0.3, 1.3], (400, 3))
    theirs, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, np.array(MODELS[name]))
    assert np.abs(project(P, K, MODELS[name]) - theirs[:, 0]).max() < 1e-9
    pinhole, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, None)
    assert np.abs(project(P, K) - pinhole[:, 0]).max() < 1e-9


def _write_opencv(path, K, dist, size=(640, 480), k_name="camera_matrix", d_name="distortion_coefficients"):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "Fri 25 Dec 2026")
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write(k_name, np.asarray(K, float))
    fs.write(d_name, np.asarray(dist, float).reshape(1, -1))
    fs.write("avg_reprojection_error", 0.27)
    fs.write("extrinsic_parameters", np.random.default_rng(1).normal(size=(12, 6)))
    fs.release()
    return str(path)


@pytest.mark.parametrize("ext", ["yaml", "yml", "json"])
@pytest.mark.parametrize("names", [("camera_matrix", "distortion_coefficients"), ("cameraMatrix", "dist_coeffs")])
def test_reads_what_cv2_file_storage_writes_exactly(tmp_path, ext, names):
    K1 = np.array([[612.345678901234, 0.0, 318.123456789], [0.0, 611.98765432109, 247.5], [0.0, 0.0, 1.0]])
    dist = [-0.28123456789, 0.0912345, 0.000123, -0.000456, -0.0151]
    cal = load_calibration(_write_opencv(tmp_path / f"cal.{ext}", K1, dist, (1280, 720), *names))
    assert np.array_equal(cal.K_matrix, K1) and cal.dist == tuple(dist)
    assert (cal.width, cal.height, cal.model) == (1280, 720, "plumb_bob")


def test_shipped_examples_read_as_opencv_reads_them():
    cal = load_calibration(os.path.join(EXAMPLES, "opencv_calibrate_camera.yaml"))
    fs = cv2.FileStorage(cal.path, cv2.FILE_STORAGE_READ)
    assert np.array_equal(cal.K_matrix, fs.getNode("camera_matrix").mat())
    assert np.array_equal(np.array(cal.dist), fs.getNode("distortion_coefficients").mat().ravel())
    assert (cal.width, cal.height) == (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    ros = load_calibration(os.path.join(EXAMPLES, "ros_camera_info.yaml"))
    assert ros.model == "rational_polynomial" and len(ros.dist) == 8 and (ros.width, ros.height) == (640, 480)
    assert ros.K == ((452.31, 0.0, 317.85), (0.0, 451.77, 243.12), (0.0, 0.0, 1.0))


ROS = """image_width: 800
image_height: 600
camera_name: cell
camera_matrix:
  rows: 3
  cols: 3
  data: [700.5, 0, 390.25,
         0, 702.0, 310.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2, 0.05, 0.001, 0.0, 0.0]  # a comment
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
"""


def test_ros_camera_info_and_a_ros2_message_dump():
    cal = parse_calibration_text(ROS, "cell.yaml")
    assert cal.K == ((700.5, 0.0, 390.25), (0.0, 702.0, 310.5), (0.0, 0.0, 1.0))
    assert cal.dist == (-0.2, 0.05, 0.001, 0.0, 0.0) and (cal.width, cal.height) == (800, 600)
    ros2 = ("header:\n  frame_id: cam\nheight: 600\nwidth: 800\ndistortion_model: plumb_bob\n"
            "d:\n- -0.2\n- 0.05\n- 0.001\n- 0.0\n- 0.0\nk:\n- 700.5\n- 0.0\n- 390.25\n- 0.0\n- 702.0\n- 310.5\n"
            "- 0.0\n- 0.0\n- 1.0\n")
    assert parse_calibration_text(ros2, "info.yaml") == cal.__class__(**{**cal.__dict__, "path": "info.yaml"})


with open(os.path.join(EXAMPLES, "opencv_calibrate_camera.yaml")) as _fh:
    SHIPPED_OPENCV = _fh.read()
BAD = [
    (ROS.replace("camera_matrix:", "camera_matrx:"), "no camera matrix"),
    (ROS.replace("data: [700.5", "data: [-700.5"), "focal lengths fx = -700.5"),
    (ROS.replace("cols: 5\n  data: [-0.2, 0.05, 0.001, 0.0, 0.0]", "cols: 4\n  data: [-0.2, 0.05, 0.001, 0.0]"),
     "distortion_coefficients has 4 coefficients; distortion_model plumb_bob has 5"),
    (ROS.replace("distortion_model: plumb_bob\n", "").replace("cols: 5\n  data: [-0.2, 0.05, 0.001, 0.0, 0.0]",
                                                             "cols: 6\n  data: [-0.2, 0.05, 0.001, 0.0, 0.0, 0.1]"),
     "has 6 coefficients; OpenCV's models have 4, 5, 8, 12"),
    (ROS.replace("plumb_bob", "equidistant"), "distortion_model 'equidistant' is not one of"),
    (ROS.replace("image_width: 800", "image_width: 320"), "principal point (390.25, 310.5) lies outside the 320x600"),
    (ROS.replace("image_height: 600\n", ""), "no image height"),
    (ROS.replace("0, 702.0, 310.5, 0, 0, 1]", "0, 702.0, 310.5, 0, 0]"), "says 3x3 but holds 8 numbers"),
    ("camera_matrix: [1, 2\n", "never closed"),
    # OpenCV's calibration sample with its fisheye flag: k1-k4 of cv::fisheye would read as k1 k2 p1 p2
    (SHIPPED_OPENCV.replace("fisheye_model: 0", "fisheye_model: 1"), "fisheye_model is 1: a fisheye"),
    (ROS.replace("distortion_coefficients:", "distortion_coefficient:"),
     "distortion_model 'plumb_bob' but no distortion coefficients"),
    ("just some text\n", "not 'key: value'"),
]


@pytest.mark.parametrize("text,expected", BAD, ids=[b[1][:30] for b in BAD])
def test_bad_calibration_files_name_the_file_and_the_problem(tmp_path, text, expected):
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_calibration(str(path))
    assert str(path) in str(err.value) and expected in str(err.value), str(err.value)


def _preset(tmp_path, camera: str, cal_text=ROS, name="cell.yaml"):
    (tmp_path / "cal").mkdir(exist_ok=True)
    (tmp_path / "cal" / name).write_text(cal_text)
    p = tmp_path / "p.toml"
    p.write_text(f"[camera]\ncalibration = 'cal/{name}'\n{camera}")
    return str(p)


def test_preset_calibration_resolves_relative_to_the_preset_and_sets_the_size(tmp_path):
    cfg = load_preset(_preset(tmp_path, ""))
    assert cfg.camera.calibration == str(tmp_path / "cal" / "cell.yaml")
    assert (cfg.camera.width_px, cfg.camera.height_px) == (800, 600)
    assert load_preset(_preset(tmp_path, "width_px = 800\n")) == cfg  # repeating the file's size is fine
    with pytest.raises(ConfigError) as err:
        load_preset(_preset(tmp_path, "height_px = 480\n"))
    assert "camera.height_px = 480 contradicts the calibration" in str(err.value) and "800x600" in str(err.value)
    (tmp_path / "p.toml").write_text("[camera]\ncalibration = 'cal/none.yaml'\n")
    with pytest.raises(ConfigError, match="camera.calibration: file .*none.yaml.* does not exist"):
        load_preset(str(tmp_path / "p.toml"))


def test_a_distortion_that_folds_the_image_over_is_refused(tmp_path):
    folding = ROS.replace("[-0.2, 0.05, 0.001, 0.0, 0.0]", "[-1.6, 0.0, 0.0, 0.0, 0.0]")
    with pytest.raises(ConfigError) as err:
        load_preset(_preset(tmp_path, "", folding))
    assert "cell.yaml" in str(err.value) and "fold the image over" in str(err.value)
    # Rendered undistorted, the same file is fine: the record keeps its coefficients.
    assert load_preset(_preset(tmp_path, "distortion = 'undistorted'\n", folding)).camera.distortion == "undistorted"


def test_resume_refuses_a_calibration_file_whose_contents_changed(tmp_path):
    preset = _preset(tmp_path, "")
    out = str(tmp_path / "out")
    prepare_output(load_preset(preset), out, log=lambda *_: None)
    prepare_output(load_preset(preset), out, log=lambda *_: None)  # the same bytes: reopened
    (tmp_path / "cal" / "cell.yaml").write_text(ROS.replace("-0.2, 0.05", "-0.21, 0.05"))
    with pytest.raises(ConfigError) as err:
        prepare_output(load_preset(preset), out, log=lambda *_: None)
    assert "camera.calibration file cell.yaml changed since" in str(err.value)


@pytest.mark.parametrize("name", MODELS)
def test_lens_map_inverts_the_distortion_as_cv2_undistort_points_does(name):
    dist, Kh = MODELS[name], np.diag([0.5, 0.5, 1.0]) @ K  # the same lens on a 320x240 sensor
    m = lens_map(Kh, dist, 320, 240)
    f = max(Kh[0, 0], Kh[1, 1])
    xy = np.stack([(m.map_x - m.canvas_K[0, 2]) / f, (m.map_y - m.canvas_K[1, 2]) / f], -1).reshape(-1, 2)
    v, u = np.mgrid[0:240, 0:320]
    pixels = np.stack([u.ravel(), v.ravel()], 1).astype(float)
    assert np.abs(project(np.c_[xy, np.ones(len(xy))], Kh, dist) - pixels).max() < 1e-5
    theirs = cv2.undistortPointsIter(pixels[:, None], Kh, np.array(dist), None, None,
                                     (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14))[:, 0]
    assert np.abs(theirs - xy).max() < 1e-7
    # The canvas holds every ray with a margin, and its K has square pixels of the larger focal length.
    assert m.map_x.min() >= 1 and m.map_y.min() >= 1
    assert m.map_x.max() <= m.canvas_width - 2 and m.map_y.max() <= m.canvas_height - 2
    assert m.canvas_K[0, 0] == m.canvas_K[1, 1] == f


def test_remap_nearest_keeps_labels_and_linear_blends_rgb():
    dist = MODELS["plumb_bob"]
    Kc, wc, hc = render_canvas(K, dist, 640, 480)
    rng = np.random.default_rng(3)
    ids = np.repeat(np.repeat(rng.integers(0, 9, (hc // 8 + 1, wc // 8 + 1)), 8, 0), 8, 1)[:hc, :wc].astype(np.int32)
    out = distort_image(ids, K, dist, 640, 480)
    assert out.shape == (480, 640) and out.dtype == np.int32 and set(np.unique(out)) <= set(np.unique(ids))
    # A ray's label is the label at its nearest canvas pixel, where the camera model says the ray goes.
    m = lens_map(K, dist, 640, 480)
    pts = np.array([[5.0, 7.0, 1.0], [-0.3, 0.2, 1.1], [0.2, -0.25, 0.9]])
    for p in pts:
        u, v = project(p[None], K, dist)[0].round().astype(int)
        cu, cv = (Kc @ (p / p[2]))[:2]
        if 0 <= u < 640 and 0 <= v < 480:
            assert abs(m.map_x[v, u] - cu) < 1.5 and abs(m.map_y[v, u] - cv) < 1.5
    rgb = rng.integers(0, 256, (hc, wc, 3)).astype(np.uint8)
    lin = distort_image(rgb, K, dist, 640, 480, mode="linear")
    assert lin.dtype == np.uint8 and lin.shape == (480, 640, 3)
    x0, y0 = np.floor(m.map_x).astype(int), np.floor(m.map_y).astype(int)
    corners = np.stack([rgb[y0, x0], rgb[y0, x0 + 1], rgb[y0 + 1, x0], rgb[y0 + 1, x0 + 1]])
    assert (lin >= corners.min(0)).all() and (lin <= corners.max(0)).all()  # between the 4 canvas neighbours
    assert not np.array_equal(lin, distort_image(rgb, K, dist, 640, 480))
    # Without distortion and with square pixels the canvas is the image: nothing is resampled.
    Ks = K.copy()
    Ks[1, 1] = Ks[0, 0]
    assert render_canvas(Ks, [], 640, 480)[1:] == (640, 480) and distort_image(ids, Ks, [], 640, 480) is ids
    assert distort_image(ids, Ks, dist, 640, 480, apply=False) is ids


def test_blender_lens_is_the_inverse_of_intrinsics():
    for Kt in (K, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]),
               np.array([[500.0, 0, 100.25], [0, 530.0, 400.75], [0, 0, 1]])):
        b = blender_lens(Kt, 640, 480, 36.0)
        back = intrinsics(b["lens_mm"], 36.0, 640, 480, b["shift_x"], b["shift_y"],
                          (b["pixel_aspect_x"], b["pixel_aspect_y"]))
        assert np.allclose(back, Kt, atol=1e-9) and min(b["pixel_aspect_x"], b["pixel_aspect_y"]) == 1.0
    centred = blender_lens(np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), 640, 480, 36.0)
    assert centred["shift_x"] == 0.0 and centred["shift_y"] == 0.0  # an uncalibrated camera renders as before


def test_rasterize_with_distortion_matches_ray_casting_a_sphere():
    dist = MODELS["plumb_bob"]
    centre, radius = np.array([-0.28, 0.2, 0.9]), 0.09  # near a corner, where the lens bends most
    sphere = trimesh.creation.icosphere(4, radius=radius)
    drawn = rasterize_silhouette(sphere.vertices + centre, sphere.faces, K, 480, 640, dist=dist)
    m = lens_map(K, dist, 640, 480)
    f = m.canvas_K[0, 0]
    rays = np.stack([(m.map_x - m.canvas_K[0, 2]) / f, (m.map_y - m.canvas_K[1, 2]) / f, np.ones((480, 640))], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    along = rays @ centre
    hit = (along ** 2 - (centre @ centre - radius ** 2)) >= 0
    iou = (drawn & hit).sum() / (drawn | hit).sum()
    assert hit.sum() > 3000 and iou > 0.98, iou
    pinhole = rasterize_silhouette(sphere.vertices + centre, sphere.faces, K, 480, 640)
    assert (pinhole & hit).sum() / (pinhole | hit).sum() < 0.9  # the distortion is there to find


def test_record_distortion_applies_only_to_distorted_images():
    d = [-0.2, 0.05, 0.0, 0.0, 0.0]
    assert record_distortion({"dist_coeffs": d, "distortion_applied": True}) == d
    assert record_distortion({"dist_coeffs": d, "distortion_applied": False}) is None
    assert record_distortion({"dist_coeffs": [0.0] * 5, "distortion_applied": True}) is None
    assert record_distortion({}) is None


def test_check_lens_and_undistort_flag_what_has_no_inverse():
    with pytest.raises(DistortionError, match="fold the image over"):
        check_lens(K, [-1.6, 0.0, 0.0, 0.0, 0.0], 640, 480)
    _, found = undistort_normalized(np.array([[0.1, 0.1], [0.8, 0.6]]), [-1.6, 0.0, 0.0, 0.0, 0.0])
    assert found.tolist() == [True, False]


def test_resume_refuses_a_calibration_added_to_or_removed_from_a_dataset(tmp_path):
    preset = _preset(tmp_path, "")
    plain = tmp_path / "plain.toml"
    plain.write_text("[camera]\nwidth_px = 800\nheight_px = 600\n")
    for first, second, word in ((str(plain), preset, "added"), (preset, str(plain), "removed")):
        out = str(tmp_path / f"out_{word}")
        prepare_output(load_preset(first), out, log=lambda *_: None)
        with pytest.raises(ConfigError, match=f"camera.calibration file cell.yaml {word} since"):
            prepare_output(load_preset(second), out, log=lambda *_: None)


def test_the_checker_names_bad_distortion_numbers_and_allows_for_the_resampling():
    from pipeline.core.checks.checks import _check_image_numbers
    from pipeline.core.checks.geometry_checks import boundary_px, reprojection_tolerance

    base = {"id": 1, "width": 64, "height": 48}
    good = {**base, "dist_coeffs": [0.1, 0.0, 0.0, 0.0, 0.0], "distortion_applied": True, "label_supersampling": 2}
    assert _check_image_numbers("train", good) == []
    bad = _check_image_numbers("train", {**base, "dist_coeffs": [0.1] * 6, "distortion_applied": "yes",
                                         "label_supersampling": 9})
    assert [b.split(": ")[1].split(" ")[0] for b in bad] == ["dist_coeffs", "label_supersampling", "distortion_applied"]
    disc = np.hypot(*np.mgrid[-20:21, -20:21]) <= 15
    assert reprojection_tolerance(disc, 2) == 2 + int(0.35 * boundary_px(disc)) > reprojection_tolerance(disc)


def test_vignetting_of_a_calibrated_camera_centres_on_its_principal_point():
    import dataclasses

    from pipeline.core.sensors.camera_effects import apply_camera_effects
    from pipeline.core.config.config import SensorConfig
    from pipeline.core.scene.sampling import CameraSpec

    K1 = ((150.0, 0.0, 40.25), (0.0, 150.0, 70.5), (0.0, 0.0, 1.0))  # well left of and below the centre
    cam = CameraSpec(position=(0, 0, 1), R_world_from_cam=((1, 0, 0), (0, 1, 0), (0, 0, 1)), focal_mm=45.0,
                     sensor_width_mm=36.0, width=120, height=90, calibrated_K=K1)
    sensor = dataclasses.replace(SensorConfig(), noise=False, f_number=0.0, white_balance_error=0.0, vignetting=1.0)
    out = apply_camera_effects(np.full((90, 120, 3), 200, np.uint8), np.ones((90, 120)), cam, sensor, 0)[..., 1]
    y, x = np.argwhere(out == out.max()).mean(axis=0)  # the brightest plateau sits on the optical axis
    assert abs(x - 40.25) < 1.5 and abs(y - 70.5) < 1.5, (x, y)


def test_a_calibration_changes_the_lens_and_nothing_else_the_scene_draws(tmp_path):
    from pipeline.core.scene.assets import build_library
    from pipeline.core.scene.sampling import sample_scene

    objects = "[objects]\nfamilies = ['box']\nmodels_per_family = 1\ncount = [3, 4]\n"
    plain = tmp_path / "plain.toml"
    plain.write_text(objects + "[camera]\nwidth_px = 800\nheight_px = 600\n")
    calibrated = tmp_path / "cal.toml"
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "cell.yaml").write_text(ROS)
    calibrated.write_text(objects + "[camera]\ncalibration = 'cal/cell.yaml'\n")
    a, b = load_preset(str(plain)), load_preset(str(calibrated))
    library = build_library(a.objects, 0, "train")
    sa, sb = sample_scene(a, library, 1, "train", 123), sample_scene(b, library, 1, "train", 123)
    assert (sa.camera.position, sa.camera.R_world_from_cam) == (sb.camera.position, sb.camera.R_world_from_cam)
    assert sa.lighting == sb.lighting and [o.position for o in sa.objects] == [o.position for o in sb.objects]
    assert sa.camera.calibrated_K is None and sb.camera.calibrated_K == load_calibration(b.camera.calibration).K
    assert np.array_equal(sb.camera.K(), np.array(sb.camera.calibrated_K)) and sb.camera.distortion_applied
    assert sb.camera.K()[0, 0] == pytest.approx(sb.camera.focal_mm / sb.camera.sensor_width_mm * 800)
