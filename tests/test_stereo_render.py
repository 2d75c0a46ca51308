"""A small active-stereo render (pipeline/blender/ir_stereo.py): Cycles renders the IR pair of a
tiny scene lit by the projector, the matcher turns it into depth, and the depth is checked
against the renderer's own ideal depth of the same view; the failures on glass and a mirror
come from light transport alone (the scene keeps its BSDFs; nothing is masked), and the
photoreal image and the masks do not change when the stereo render runs."""

import types

import numpy as np
import pytest

pytestmark = pytest.mark.blender

RGB_W, RGB_H = 96, 72
HEIGHT_M = 0.5  # camera above the floor


def _profile():
    from pipeline.core.config import depth_profiles

    return depth_profiles.DepthSensorProfile(
        name="tiny_stereo", kind="active_stereo", width_px=240, height_px=180, hfov_deg=70.0, vfov_deg=56.0,
        min_depth_m=0.2, max_depth_m=3.0, baseline_m=0.05, projector_offset_m=(0.025, 0.0, 0.0),
        rgb_offset_m=(-0.015, 0.0, 0.0), dot_count=6000, num_disparities=32, block_size=5, subpixel_sigma_px=0.1)


def _object(bpy, coll, name, mesh_fn, material, location, index):
    import bmesh

    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    mesh_fn(bm)
    bm.to_mesh(me)
    bm.free()
    for p in me.polygons:
        p.use_smooth = True
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    ob.pass_index = index
    coll.objects.link(ob)
    return ob


def _scene(bpy):
    """A matte floor with a matte box, a glass ball and a mirror-like metal ball on it, a grey
    world and one lamp; the RGB camera looks straight down from HEIGHT_M."""
    import bmesh

    from pipeline.blender.materials import make_material
    from pipeline.core.scene.materials import MaterialSpec

    scene = bpy.data.scenes.new("stereo_test")
    coll = scene.collection
    matte = make_material(MaterialSpec("plastic", (0.5, 0.5, 0.5), roughness=1.0), "matte")
    glass = make_material(MaterialSpec("glass", (1.0, 1.0, 1.0), roughness=0.0, transmission=1.0, ior=1.5), "glass")
    metal = make_material(MaterialSpec("metal", (0.9, 0.9, 0.9), metallic=1.0, roughness=0.02), "metal")
    _object(bpy, coll, "floor", lambda bm: bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=1.0), matte,
            (0, 0, 0), 0)
    _object(bpy, coll, "box", lambda bm: bmesh.ops.create_cube(bm, size=0.1), matte, (-0.1, 0.06, 0.05), 1)
    sphere = lambda bm: bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=0.06)
    _object(bpy, coll, "glass", sphere, glass, (0.09, 0.06, 0.06), 2)
    _object(bpy, coll, "metal", sphere, metal, (0.0, -0.09, 0.06), 3)
    world = bpy.data.worlds.new("grey")
    from pipeline.blender.materials import empty_node_tree

    nodes, links = empty_node_tree(world)
    bg = nodes.new("ShaderNodeBackground")
    bg.inputs["Strength"].default_value = 0.5
    links.new(bg.outputs[0], nodes.new("ShaderNodeOutputWorld").inputs["Surface"])
    scene.world = world
    lamp = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "AREA"))
    lamp.data.energy, lamp.data.size = 60.0, 0.4
    lamp.location = (0.3, 0.2, 1.2)
    coll.objects.link(lamp)
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    coll.objects.link(cam)
    scene.camera = cam
    from pipeline.core.scene.sampling import CameraSpec

    spec_cam = CameraSpec(position=(0.0, 0.0, HEIGHT_M), R_world_from_cam=((1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)),
                          focal_mm=28.0, sensor_width_mm=36.0, width=RGB_W, height=RGB_H)
    built = types.SimpleNamespace(scene=scene, camera=cam, objects={}, statics=[], collection=coll)
    from pipeline.blender.scene import place_camera

    place_camera(built, spec_cam)
    return built, types.SimpleNamespace(camera=spec_cam)


def _render_cfg():
    from pipeline.core.config.config import RenderConfig

    return RenderConfig(samples=4, denoise=False, adaptive_threshold=0.0, world_map_px=64, device="cpu")


def _photoreal(built):
    from pipeline.blender.passes import render_photoreal

    return render_photoreal(built, _render_cfg())


def _state(bpy, scene) -> dict:
    from pipeline.blender.settings import settings_snapshot

    snap = settings_snapshot(scene)
    counts = {k: len(getattr(bpy.data, k)) for k in ("objects", "cameras", "lights", "images", "worlds",
                                                      "materials", "node_groups")}
    return {"structs": snap["structs"], "view_layers": snap["view_layers"], "camera": scene.camera.name,
            "world": scene.world.name, "counts": counts,
            "lamps": [(ob.name, ob.hide_render, ob.data.energy) for ob in scene.objects if ob.type == "LIGHT"]}


def _capture(bpy, profile):
    """Photoreal render, the stereo capture, the photoreal render again; the scene's state around the capture."""
    from pipeline.blender.ir_stereo import render_active_stereo

    built, spec = _scene(bpy)
    rgb, ids, depth = _photoreal(built)
    before = _state(bpy, built.scene)
    cfg = types.SimpleNamespace(render=_render_cfg(), depth_sensor=types.SimpleNamespace(ambient_light=0.3))
    cap = render_active_stereo(built, spec, profile, 11, cfg, rgb_depth=depth)
    after = _state(bpy, built.scene)
    rgb2, ids2, depth2 = _photoreal(built)
    again = render_active_stereo(built, spec, profile, 11, cfg, rgb_depth=depth)
    return built, types.SimpleNamespace(cap=cap, rgb=rgb, ids=ids, depth=depth, rgb2=rgb2, ids2=ids2,
                                        depth2=depth2, before=before, after=after, again=again)


@pytest.fixture(scope="module")
def capture(bpy_module):
    built, out = _capture(bpy_module, _profile())
    yield out
    bpy_module.data.scenes.remove(built.scene)


def _edges(depth, px=2, jump_m=0.01):
    """(H, W) bool: within ``px`` pixels of a depth jump above ``jump_m``."""
    z = np.where(np.isfinite(depth), depth, 100.0)
    jump = np.zeros(z.shape, bool)
    jump[:, 1:] |= np.abs(np.diff(z, axis=1)) > jump_m
    jump[1:, :] |= np.abs(np.diff(z, axis=0)) > jump_m
    out = jump.copy()
    for _ in range(px):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


def _ir_blind(profile, depth, K, margin_px):
    """(H, W) bool: RGB pixels the left IR camera sees left of column num_disparities + ``margin_px``;
    left of num_disparities no match can exist (every D4xx depth image has this invalid band on
    its left)."""
    from pipeline.core.sensors.stereo import rig_from_profile

    rig = rig_from_profile(profile)
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    X = (u - K[0, 2]) / K[0, 0] * depth - rig.left_in_rgb_m[0]
    u_ir = rig.fx_px * X / depth + rig.K[0, 2]
    return u_ir < rig.num_disparities + margin_px


def _shares(c, mask):
    """(invalid share, > 1 cm wrong share) of the sensor depth over ``mask``."""
    d, ideal = c.cap.depth, c.depth
    valid = d > 0
    wrong = valid & (np.abs(d - ideal) > 0.01)
    n = max(int(mask.sum()), 1)
    return float((mask & ~valid).sum() / n), float((mask & wrong).sum() / n)


def _regions(c):
    from pipeline.core.camera.geometry import intrinsics

    K = intrinsics(28.0, 36.0, RGB_W, RGB_H)
    keep = ~_edges(c.depth) & ~_ir_blind(_profile(), c.depth, K, _profile().block_size)
    return {name: keep & (c.ids == k) for k, name in ((0, "floor"), (1, "box"), (2, "glass"), (3, "metal"))}, keep


def test_matte_surfaces_measure_the_ideal_depth(capture):
    d = capture.cap.depth
    assert d.shape == capture.depth.shape and d.dtype == np.float32
    regions, _ = _regions(capture)
    matte = regions["floor"] | regions["box"]
    assert matte.sum() > 0.5 * matte.size
    invalid, wrong = _shares(capture, matte)
    assert invalid < 0.1 and wrong < 0.05, (invalid, wrong)
    err = np.abs(d - capture.depth)[matte & (d > 0)]
    # A 0.05 m baseline, f = 171 px at 0.5 m: 0.1 px of disparity is 3 mm of depth.
    assert np.median(err) < 0.004


def test_glass_and_mirror_fail_as_light_transport_makes_them(capture):
    regions, _ = _regions(capture)
    for name in ("glass", "metal"):
        assert regions[name].sum() > 50
        invalid, wrong = _shares(capture, regions[name])
        assert invalid + wrong > 0.5, (name, invalid, wrong)


def test_depth_edges_and_the_blind_band_lose_depth(capture):
    from pipeline.core.camera.geometry import intrinsics

    regions, keep = _regions(capture)
    matte_bad = sum(_shares(capture, regions["floor"] | regions["box"]))
    edges = _edges(capture.depth) & (capture.ids != 2) & (capture.ids != 3)  # edges of the matte box
    K = intrinsics(28.0, 36.0, RGB_W, RGB_H)
    edges &= ~_ir_blind(_profile(), capture.depth, K, _profile().block_size)
    assert sum(_shares(capture, edges)) > 3 * matte_bad + 0.1
    # An RGB pixel here is 2.3 IR pixels wide: 3 IR columns left of the band's edge, none can land.
    blind = _ir_blind(_profile(), capture.depth, K, -3)
    assert blind.sum() > 0 and _shares(capture, blind)[0] > 0.9


def test_the_photoreal_render_and_the_scene_are_unchanged(capture):
    assert np.array_equal(capture.rgb, capture.rgb2)
    assert np.array_equal(capture.ids, capture.ids2)
    assert np.array_equal(capture.depth, capture.depth2)
    before, after = capture.before, capture.after
    # White balance is off (colour.configure_colour); its three values are coupled (writing the
    # white point back recomputes temperature and tint), so they are compared through the flag.
    for state in (before, after):
        state["structs"]["view_settings"] = {k: v for k, v in state["structs"]["view_settings"].items()
                                             if not k.startswith("white_balance_")}
    assert before == after


def test_same_seed_same_sensor_depth(capture):
    # Across processes and shards: tests/test_stereo_output.py.
    again = capture.again
    assert np.array_equal(again.depth, capture.cap.depth)
    assert np.array_equal(again.left_ir, capture.cap.left_ir)
    assert np.array_equal(again.right_ir, capture.cap.right_ir)


def test_faint_dots_on_a_near_black_floor_are_rendered_and_matched(bpy_module):
    """A near-black floor returns dots far below Cycles' default light threshold (0.01). With that
    threshold the IR views came back as a speckle of a few equal bright samples, different in each
    camera, which the matcher turned into smooth, wrong depth; rendered with every photon (the auto
    exposure lifts the faint dots), the floor measures its depth."""
    import bmesh

    from pipeline.blender.ir_stereo import render_active_stereo
    from pipeline.blender.materials import make_material
    from pipeline.core.camera.geometry import intrinsics
    from pipeline.core.scene.materials import MaterialSpec
    from pipeline.core.scene.sampling import CameraSpec

    bpy = bpy_module
    scene = bpy.data.scenes.new("dark_floor")
    try:
        dark = make_material(MaterialSpec("rubber", (0.003, 0.003, 0.003), roughness=1.0), "near_black")
        _object(bpy, scene.collection, "floor", lambda bm: bmesh.ops.create_grid(bm, x_segments=1, y_segments=1,
                                                                                  size=1.0), dark, (0, 0, 0), 0)
        cam = CameraSpec(position=(0.0, 0.0, HEIGHT_M), R_world_from_cam=((1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)),
                         focal_mm=28.0, sensor_width_mm=36.0, width=RGB_W, height=RGB_H)
        depth = np.full((RGB_H, RGB_W), HEIGHT_M, np.float32)
        cfg = types.SimpleNamespace(render=_render_cfg(), depth_sensor=types.SimpleNamespace(ambient_light=0.0))
        cap = render_active_stereo(types.SimpleNamespace(scene=scene), types.SimpleNamespace(camera=cam), _profile(),
                                   5, cfg, rgb_depth=depth)
    finally:
        bpy.data.scenes.remove(scene)
    K = intrinsics(28.0, 36.0, RGB_W, RGB_H)
    seen = ~_ir_blind(_profile(), depth, K, _profile().block_size)
    seen[:3], seen[-3:], seen[:, -3:] = False, False, False
    d = cap.depth[seen]
    assert (d > 0).mean() > 0.9
    assert (np.abs(d[d > 0] - HEIGHT_M) > 0.01).mean() < 0.05
    assert np.median(np.abs(d[d > 0] - HEIGHT_M)) < 0.004
