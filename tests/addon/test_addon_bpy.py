"""The add-on under the bpy module: registration, the settings <-> preset mapping, and the operators
against the batch pipeline."""

import dataclasses
import os
import sys

import numpy as np
import pytest

from pipeline.core.config import config
from pipeline.core.config import depth_profiles as pipeline_profiles
from support import until_stopped

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
QUICK = os.path.join(ROOT, "presets", "quick.toml")
CALIBRATION = os.path.join(ROOT, "presets", "calibration", "opencv_calibrate_camera.yaml")


def test_register_and_unregister_twice(bpy_module):
    import blender_addon

    bpy = bpy_module
    names = ("AMODAL_OT_build_scene", "AMODAL_OT_render_preview",
             "AMODAL_OT_generate_dataset", "VIEW3D_PT_amodal_studio", "VIEW3D_PT_amodal_objects")
    for _ in range(2):
        blender_addon.register()
        assert all(hasattr(bpy.types, n) for n in names)
        assert blender_addon.props.AMODAL_PG_settings.is_registered
        assert bpy.context.scene.amodal_settings.objects.count[0] == config.ObjectsConfig().count.lo
        blender_addon.unregister()
        assert not any(hasattr(bpy.types, n) for n in names)
        assert not blender_addon.props.AMODAL_PG_settings.is_registered
        assert not hasattr(bpy.types.Scene, "amodal_settings")


def test_every_preset_key_is_one_property(addon, bpy_module):
    settings = bpy_module.context.scene.amodal_settings
    for (section, key), (doc, *_rest) in config.field_docs().items():
        prop = getattr(settings, section).bl_rna.properties[key]
        assert prop.description == doc[0].upper() + doc[1:]  # the doc, as a capitalised tooltip
    for section in addon.props.SECTIONS:
        names = {p.identifier for p in getattr(settings, section).bl_rna.properties} - {"rna_type", "name"}
        assert names == {k for s, k in config.field_docs() if s == section}


def test_labels_are_readable_and_carry_units(addon):
    fields = {(f.section, f.key): f for f in addon.props.FIELDS}
    labels = {k: f.label for k, f in fields.items()}
    assert labels[("physics", "fps")] == "Frame rate (fps)"
    assert labels[("lighting", "hdris")] == "HDRIs"
    assert labels[("output", "num_train")] == "Train images"
    assert labels[("camera", "xy_jitter_m")] == "XY jitter (m)"
    assert labels[("physics", "density_kg_m3")] == "Density (kg/m³)"
    assert len(set(labels.values())) == len(labels)  # no two fields look the same
    for (section, key), f in fields.items():
        label = labels[(section, key)]
        assert label[0].isupper() and "_" not in label, label
        unit = next((u for suffix, u in addon.props._UNITS if key.endswith(suffix)), None)
        if unit:  # a key with a unit suffix shows the unit
            assert label.endswith(f"({unit})"), (key, label)


def test_choice_labels_name_units_and_acronyms(addon, bpy_module):
    """Mesh units show "m", "cm", "mm", "fit" (not "M", "Cm"), each with its own description."""
    objects = bpy_module.context.scene.amodal_settings.objects
    items = objects.bl_rna.properties["mesh_units"].enum_items
    assert [i.name for i in items] == ["m", "cm", "mm", "fit"]
    assert len({i.description for i in items}) == 4 and "real size" in items["cm"].description
    device = bpy_module.context.scene.amodal_settings.render.bl_rna.properties["device"].enum_items
    assert [i.name for i in device] == ["Auto", "CPU", "GPU"]


def test_the_preset_dropdown_follows_the_loaded_preset(addon, bpy_module, tmp_path):
    """Loading quick.toml shows "quick", in the scene Build Scene makes too; a file of one's own shows its name."""
    bpy = bpy_module
    session = bpy.context.scene.amodal_session
    bundled = addon.props.bundled_presets()
    quick = next(p for p in bundled if p.endswith("quick.toml"))
    assert session.preset != quick
    assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"}
    assert session.preset == quick
    studio = addon.studio.ensure_studio(bpy.context.scene)
    addon.studio.copy_settings(bpy.context.scene, studio)
    assert studio.amodal_session.preset == quick
    mine = str(tmp_path / "my_bins.toml")
    assert bpy.ops.amodal.save_preset(filepath=mine) == {"FINISHED"}
    shown = bpy.types.UILayout.enum_item_name
    assert session.preset == mine and shown(session, "preset", session.preset) == "my_bins (file)"
    assert bpy.ops.amodal.load_preset(filepath=quick) == {"FINISHED"} and session.preset == quick
    assert shown(session, "preset", session.preset) == "quick"
    assert bpy.ops.amodal.load_preset(filepath=mine) == {"FINISHED"} and session.preset == mine


def _random_config(rng, mesh_dir):
    """A valid SceneConfig with every field drawn at random within its bounds (full float precision)."""
    data = {}
    for (section, key), (_doc, lo, hi, choices) in config.field_docs().items():
        field = {f.name: f for f in dataclasses.fields(type(getattr(config.SceneConfig(), section)))}[key]
        default = field.default
        if isinstance(default, config.IntRange):
            a, b = sorted(int(x) for x in rng.integers(lo, min(hi, lo + 50) + 1, 2))
            value = [a, b]
        elif isinstance(default, config.Range):
            value = sorted(float(x) for x in rng.uniform(lo, min(hi, lo + 10.0), 2))
        elif isinstance(default, bool):
            value = bool(rng.integers(2))
        elif isinstance(default, float):
            value = float(rng.uniform(lo, min(hi, lo + 10.0)))
        elif isinstance(default, int):
            value = int(rng.integers(lo, min(hi, 2**62) + 1)) if key == "seed" else int(rng.integers(lo, min(hi, lo + 99) + 1))
        elif isinstance(default, config.Weights):
            value = []  # one per family (and the user meshes): drawn below, once the families are
        elif isinstance(default, config.Shares):
            a, b = sorted(float(x) for x in rng.uniform(0.0, 100.0, 2))
            value = [] if rng.integers(4) == 0 else [a, b - a, 100.0 - b]
        elif isinstance(default, tuple):
            value = [str(c) for c in rng.permutation(choices)[:int(rng.integers(1, len(choices) + 1))]]
        elif choices:
            value = str(rng.choice(choices))
        elif (section, key) == ("camera", "calibration"):
            value = CALIBRATION
        else:
            value = mesh_dir
        data.setdefault(section, {})[key] = value
    data["camera"]["width_px"], data["camera"]["height_px"] = 640, 480  # the calibration's size
    # One weight per family, then one for the user meshes (config's cross-field rule).
    weighted = len(data["objects"]["families"]) + (1 if data["objects"].get("mesh_dir") else 0)
    data["objects"]["family_weights"] = [float(w) for w in rng.uniform(0.01, 1000.0, weighted)]
    if data["render"]["look"] == "punchy":  # a look of AgX alone (config's cross-field rule)
        data["render"]["view_transform"] = "agx"
    # The depth sensor's keys depend on each other (a profile of the kind, an IR pair for stereo only).
    kinds = [k for k in pipeline_profiles.AVAILABLE_KINDS if k != "ideal"]
    kind = str(rng.choice(kinds))
    data["depth_sensor"].update(kind=kind, profile=str(rng.choice(
        [n for n, p in pipeline_profiles.BUILTIN_PROFILES.items() if p.kind == kind])),
        write_ir_pair=bool(data["depth_sensor"]["write_ir_pair"]) and kind == "active_stereo")
    return config.config_from_dict(data)


@pytest.mark.parametrize("which", ["default", "quick", "random"])
def test_settings_preset_round_trip_is_lossless(addon, bpy_module, tmp_path, which):
    bpy = bpy_module
    mesh_dir = tmp_path / "meshes"
    mesh_dir.mkdir()
    cfg = {"default": config.SceneConfig(), "quick": config.load_preset(QUICK),
           "random": _random_config(np.random.default_rng(7), str(mesh_dir))}[which]
    settings = bpy.context.scene.amodal_settings
    settings.from_config(cfg)
    assert settings.to_config() == cfg

    path = str(tmp_path / "saved.toml")
    assert bpy.ops.amodal.save_preset(filepath=path) == {"FINISHED"}
    assert config.load_preset(path) == cfg  # the batch command reads what the panel saved

    settings.from_config(config.SceneConfig(objects=config.ObjectsConfig(count=config.IntRange(1, 1))))
    assert bpy.ops.amodal.load_preset(filepath=path) == {"FINISHED"}
    assert settings.to_config() == cfg


def test_typed_values_read_back_as_typed_and_lists_keep_their_order(addon, bpy_module):
    s = bpy_module.context.scene.amodal_settings
    s.bin.wall_thickness_m = 0.013  # stored as float32 by the widget
    s.camera.roll_deg = (-2.7, 4.1)
    s.bin.materials = {"wood", "plastic"}  # the default order is plastic, cardboard, metal
    cfg = s.to_config()
    assert cfg.bin.wall_thickness_m == 0.013
    assert cfg.camera.roll_deg == config.Range(-2.7, 4.1)
    assert cfg.bin.materials == ("plastic", "wood")
    s.output.seed = str(2**62 + 1)  # beyond Blender's 32-bit integers
    assert s.to_config().output.seed == 2**62 + 1


def test_bad_settings_are_errors_that_name_the_key(addon, bpy_module):
    s = bpy_module.context.scene.amodal_settings
    s.bin.inner_length_m = (0.5, 0.4)
    with pytest.raises(config.ConfigError, match=r"bin.inner_length_m: min 0.5 > max 0.4"):
        s.to_config()
    with pytest.raises(RuntimeError, match=r"inner_length_m"):  # the operator reports it as an error
        bpy_module.ops.amodal.build_scene()
    s.bin.inner_length_m = (0.4, 0.5)
    s.output.seed = "twelve"
    with pytest.raises(config.ConfigError, match=r"output.seed: expected an integer"):
        s.to_config()


def test_disabled_buttons_say_why(addon, bpy_module):
    ops = bpy_module.ops.amodal
    assert ops.build_scene.poll()
    assert not ops.render_preview.poll()  # nothing built yet
    assert not ops.generate_dataset.poll()  # no output folder
    bpy_module.context.scene.amodal_session.output_dir = "/tmp/somewhere"
    assert ops.generate_dataset.poll()
    assert not ops.cancel_dataset.poll()


def _small_config():
    return config.load_preset(QUICK).replace(camera={"width_px": 64, "height_px": 48}, objects={"count": [4, 5]},
                                             output={"num_train": 1, "num_val": 1, "seed": 3})


@pytest.mark.slow
def test_build_scene_and_render_preview_match_the_batch_pipeline(addon, bpy_module, monkeypatch):
    """The operators' scene and masks equal what generate.render_scene (the batch path) makes,
    and the built scene's world samples the HDRI by the preset's importance map, with the
    preset's sampling pattern, so that an F12 render of it samples as the pipeline does."""
    bpy = bpy_module
    from pipeline import generate
    from pipeline.blender.scene import COLLECTION
    from pipeline.core.annotation.annotations import annotation_id
    from pipeline.core.annotation.masks import derive_masks
    from pipeline.core.scene.plan import plan_images

    cfg = _small_config().replace(render={"world_map_px": 256, "sampling_pattern": "tabulated_sobol"})
    job = plan_images(cfg)[1]  # the val image
    batch = generate.render_scene(cfg, generate.load_libraries(cfg), job, bpy.context.scene)
    batch_masks = derive_masks(batch.passes.instance_ids, batch.passes.amodal_masks, batch.passes.pass_indices)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add(size=2.0)  # the artist's own object: left out of the preview render
    scene = bpy.context.scene
    scene.amodal_settings.from_config(cfg)
    scene.amodal_session.preview_image = job.image_id
    assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    coll = bpy.data.collections[COLLECTION]
    poses = {ob.pass_index: np.array(ob.matrix_world) for ob in coll.objects if ob.pass_index > 0}
    assert sorted(poses) == sorted(batch.poses)
    for k, pose in batch.poses.items():
        np.testing.assert_allclose(poses[k], pose, atol=1e-6)
    assert "Cube" in bpy.data.objects  # Build Scene replaced only its own collection
    assert addon.studio.find_studio().world.cycles.sample_map_resolution == 256
    assert addon.studio.find_studio().cycles.sampling_pattern == "TABULATED_SOBOL"  # not a new scene's

    started = []

    class Followed(addon.jobs.PreviewJob):  # the real job, its instance kept to read its output
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(self)
    monkeypatch.setattr(addon.jobs, "PreviewJob", Followed)
    assert bpy.ops.amodal.render_preview() == {"FINISHED"}
    (preview_job,) = started
    assert not [line for line in preview_job.lines if "Library file" in line], preview_job.lines
    result = addon.preview.last_preview()
    assert result.pass_indices == list(batch.passes.pass_indices)
    np.testing.assert_array_equal(result.instance_ids, batch.passes.instance_ids)
    for mine, theirs in zip(result.masks, batch_masks):
        for name in ("visible", "amodal", "occluded"):
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
    assert np.abs(result.rgb.astype(int) - batch.passes.rgb).max() <= 2
    assert not bpy.data.objects["Cube"].hide_render  # restored after the preview

    overlay_img = bpy.data.images[addon.preview.OVERLAY_IMAGE]
    assert tuple(overlay_img.size) == (512, 384)  # enlarged 8x, so the hatching stays legible
    pixels = np.array(overlay_img.pixels[:]).reshape(384, 512, 4)[::-1, :, :3]
    # Labelled with the annotation ids the dataset gives these objects (image_id * 1000 + pass index).
    assert result.ids == [annotation_id(job.image_id, k) for k in batch.passes.pass_indices]
    expected = addon.overlay.compose_overlay(result.rgb, result.masks, ids=result.ids)
    np.testing.assert_allclose(pixels * 255, expected, atol=0.51)
    rgb_img = bpy.data.images[addon.preview.RGB_IMAGE]
    np.testing.assert_allclose(np.array(rgb_img.pixels[:]).reshape(48, 64, 4)[::-1, :, :3] * 255, result.rgb,
                               atol=0.51)


@pytest.mark.slow
def test_render_preview_shows_the_sensor_depth_the_batch_run_writes(addon, bpy_module):
    """With a ToF [depth_sensor], Render Preview simulates the sensor from the same seed and passes
    as generate.render_scene and shows the ideal and sensor depth side by side."""
    bpy = bpy_module
    from pipeline import generate
    from pipeline.core.sensors.depth_sensor import INVALID_COLOUR
    from pipeline.core.scene.plan import plan_images

    cfg = _small_config().replace(depth_sensor={"kind": "tof"})
    job = plan_images(cfg)[0]
    batch = generate.render_scene(cfg, generate.load_libraries(cfg), job, bpy.context.scene)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.amodal_settings.from_config(cfg)
    scene.amodal_session.preview_image = job.image_id
    assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    assert bpy.ops.amodal.render_preview() == {"FINISHED"}
    result = addon.preview.last_preview()
    mine, theirs = result.sensor_depth, batch.passes.sensor_depth
    assert mine.shape == theirs.shape == (48, 64)
    assert ((mine > 0) == (theirs > 0)).mean() > 0.98
    both = (mine > 0) & (theirs > 0)
    assert both.mean() > 0.3 and np.median(np.abs(mine[both] - theirs[both])) < 0.001  # (black rubber ground: no return)
    img = bpy.data.images[addon.preview.SENSOR_IMAGE]
    assert tuple(img.size) == (128, 48)  # ideal | sensor
    pixels = np.rint(np.array(img.pixels[:]).reshape(48, 128, 4)[::-1, :, :3] * 255)
    invalid = (pixels[:, 64:] == INVALID_COLOUR).all(axis=-1)
    np.testing.assert_array_equal(invalid, mine <= 0)
    assert "sensor depth" in result.summary()


def test_dataset_command_is_the_batch_command(addon):
    jobs, where = addon.jobs, addon._pipeline
    script = where.render_script()
    assert os.path.isfile(script)
    assert jobs.dataset_command(script, "p.toml", "out", blender="/opt/blender") == [
        "/opt/blender", "-q", "-b", "--python-exit-code", "1", "--python", script, "--", "--preset", "p.toml", "--out", "out"]
    assert jobs.dataset_command(script, "p.toml", "out", extra=("--num", "1"), blender="") == [
        sys.executable, script, "--preset", "p.toml", "--out", "out", "--num", "1"]


def test_dataset_job_reports_bad_input(addon, tmp_path):
    jobs, where = addon.jobs, addon._pipeline
    argv = jobs.dataset_command(where.render_script(), QUICK, str(tmp_path / "ds"), extra=("--set", "camera.width_px=2"))
    job = jobs.DatasetJob(argv, cwd=where.ROOT)
    assert job.wait(120) == "failed"
    assert job.returncode == 2
    assert "width_px" in job.error_summary() and "below the minimum" in job.error_summary()
    assert job.status_line().startswith("Failed (exit 2)")


@pytest.mark.slow
def test_dataset_job_cancels_and_parses_progress(addon, bpy_module, tmp_path):
    """A running dataset job reports its progress, and the panel's Cancel button stops it."""
    jobs, where, background = addon.jobs, addon._pipeline, addon.background
    argv = jobs.dataset_command(where.render_script(), QUICK, str(tmp_path / "ds"),
                                extra=("--num", "3", "--set", "camera.width_px=64", "--set", "camera.height_px=48"))
    job = jobs.DatasetJob(argv, cwd=where.ROOT)
    while job.running and job.done < 1:
        job.wait(0.2)
    assert job.running, job.lines[-20:]
    assert (job.done, job.total) == (1, 3) and abs(job.fraction - 1 / 3) < 1e-9
    assert not bpy_module.ops.amodal.cancel_dataset.poll()  # not followed by the panel yet
    run = background.Run(background.DATASET, job, None)
    background.start(run)
    assert bpy_module.ops.amodal.cancel_dataset.poll()
    assert not bpy_module.ops.amodal.cancel_preview.poll()  # the other slot is idle
    assert bpy_module.ops.amodal.cancel_dataset() == {"FINISHED"}
    assert not os.path.exists(f"/proc/{job.pid}")  # stopped and reaped (a zombie stays listed) by Cancel
    assert background.wait(run, 30).startswith("Cancelled")
    assert job.state == "cancelled" and background.running(background.DATASET) is None
    assert not bpy_module.context.window_manager.amodal_job.running
    assert os.path.isfile(tmp_path / "ds" / "records" / "train" / "000001.json")  # kept for resuming


def test_long_panel_messages_wrap_to_the_sidebar_width(addon, bpy_module):
    """A status line longer than the sidebar is shown whole, on lines that each fit (a label cuts it)."""
    import blf

    text = "Cancelled: finished images are kept; Generate again to resume (3 of 50 images on disk)"
    for scale in (1.0, 2.0):
        lines = addon.panels.wrap_text(text, 200 * scale, scale)
        assert len(lines) >= 2 and " ".join(lines) == text
        blf.size(0, 11 * scale)
        assert all(blf.dimensions(0, line)[0] <= 200 * scale for line in lines), lines
    assert addon.panels.wrap_text("Done", 200) == ["Done"]


def test_target_like_a_file_sets_the_occlusion_target_and_the_job_shows_it(addon, bpy_module, tmp_path):
    """The Occlusion sub-panel's "Target Like a File" reads the file as --occlusion-like does, and a
    targeted Generate shows the distribution reached so far against the target in its status line."""
    import json

    rates = [0.0, 0.1, 0.3, 0.4, 0.45, 0.9, 0.6, 0.05]  # 3 low, 3 medium, 2 high
    anns = [{"id": i + 1, "image_id": 1, "category_id": 1, "iscrowd": 0, "area": 10, "bbox": [0, 0, 5, 2],
             "segmentation": [[0, 0, 5, 0, 5, 2, 0, 2]], "occlude_rate": r} for i, r in enumerate(rates)]
    path = tmp_path / "COCO_amodal_val2014_with_classes.json"
    path.write_text(json.dumps({"images": [{"id": 1, "width": 8, "height": 8, "file_name": "a.jpg"}],
                                "annotations": anns, "categories": [{"id": 1, "name": "thing"}]}))
    like = addon._pipeline.pipeline("core.targets.occlusion_like").distribution_from_file(str(path))
    assert bpy_module.ops.amodal.occlusion_like(filepath=str(path)) == {"FINISHED"}
    cfg = bpy_module.context.scene.amodal_settings.to_config()
    assert cfg.occlusion.target == pytest.approx(like.shares, abs=1e-4)
    assert cfg.occlusion.like == str(path)
    lines = ["Amodal Studio: 4 images (3 train + 1 val) -> x, Blender 5.0.1", "[1/4] train image 000001: 4 objects",
             "occlusion so far: 50.0 / 30.0 / 20.0 % over 4 instances (target 43.5 / 33.7 / 22.8 %)"]
    # A stand-in batch command that prints what a targeted run prints, then runs until the test is done.
    stop = tmp_path / "stop"
    job = addon.jobs.DatasetJob([sys.executable, "-c",
                                 until_stopped(stop, f"print('\\n'.join({lines!r}), flush=True)")])
    try:
        while job.running and not job.occlusion:
            job.wait(0.2)
        assert job.status_line() == ("Rendering image 2 of 4; occlusion 50.0 / 30.0 / 20.0 % over 4 instances "
                                     "(target 43.5 / 33.7 / 22.8 %)")
    finally:
        stop.write_text("done")
        job.cancel()


def test_picking_a_calibration_file_shows_its_size_and_the_panel_renders_with_it(addon, bpy_module, tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("image_width: 320\nimage_height: 240\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                    "  data: [300, 0, 150.5, 0, 301, 118.25, 0, 0, 1]\ndistortion_model: plumb_bob\n"
                    "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.2, 0.05, 0, 0, 0]\n")
    settings = bpy_module.context.scene.amodal_settings
    cam = settings.camera
    try:
        cam.calibration = str(path)  # what the file browser sets
        assert (cam.width_px, cam.height_px) == (320, 240)
        cfg = settings.to_config()
        assert cfg.camera.calibration == str(path) and (cfg.camera.width_px, cfg.camera.height_px) == (320, 240)
        cam.width_px = 640
        with pytest.raises(config.ConfigError, match="camera.width_px = 640 contradicts the calibration"):
            settings.to_config()
    finally:
        cam.calibration = ""
        cam.width_px, cam.height_px = 640, 480
