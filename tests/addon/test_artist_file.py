"""The add-on leaves the artist's file as it found it.

An artist's .blend with its own objects, materials, orphan data, rigid-body world, render
and Cycles settings is opened; Build Scene, Render Preview, Generate Dataset and Remove
Built Scene run; afterwards every data-block and every setting is what it was. The
snapshot is this file's own RNA walk (not the pipeline's snapshot code), over every
data-block of the file.
"""

import math
import os

import pytest

from pipeline.core.config import config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
QUICK = os.path.join(ROOT, "presets", "quick.toml")
SKIP_IDS = ("window_managers", "screens", "workspaces", "libraries", "brushes", "palettes")


def _plain(struct, depth=0, seen=None) -> dict:
    """Every readable property of an RNA struct; nested structs walked (pointers to IDs by name)."""
    import bpy

    seen = set() if seen is None else seen
    try:
        if struct is None or struct.as_pointer() in seen or depth > 3:
            return {}
    except ReferenceError:
        return {}
    seen.add(struct.as_pointer())
    out = {}
    for p in struct.bl_rna.properties:
        k = p.identifier
        if k in ("rna_type", "is_evaluated", "original", "session_uid", "is_runtime_data", "users",
                 "is_missing", "is_embedded_data", "use_extra_user", "preview", "tag", "is_editmode",
                 "depsgraph", "use_nodes"):
            continue
        try:
            v = getattr(struct, k)
        except (AttributeError, RuntimeError):
            continue
        if p.type == "POINTER":
            if isinstance(v, bpy.types.ID):
                out[k] = ("ID", v.name)
            elif v is not None:
                out[k] = _plain(v, depth + 1, seen)
        elif p.type == "COLLECTION":
            if k in ("vertices", "polygons", "loops", "edges", "attributes", "color_attributes", "uv_layers"):
                out[k] = len(v)
            else:
                out[k] = [("ID", x.name) if isinstance(x, bpy.types.ID) else _plain(x, depth + 1, seen)
                          for x in list(v)[:50]]
        else:
            try:
                v = tuple(v) if not isinstance(v, (str, bytes, set)) and hasattr(v, "__len__") else v
            except TypeError:
                pass
            if isinstance(v, float) and math.isnan(v):
                v = "nan"
            out[k] = v
    return out


def snapshot() -> dict:
    """{(collection, name): (users, RNA values, own ID properties)} for every data-block, plus preferences."""
    import bpy

    snap = {}
    for prop in bpy.types.BlendData.bl_rna.properties:
        if prop.type != "COLLECTION" or prop.identifier in SKIP_IDS:
            continue
        for ident in getattr(bpy.data, prop.identifier):
            idprops = {k: str(ident[k]) for k in ident.keys() if not k.startswith("amodal_")}
            values = _plain(ident)
            for k in list(values):
                if k.startswith("amodal_"):  # the add-on's own panel state on a scene
                    del values[k]
            snap[(prop.identifier, ident.name)] = (ident.users, values, idprops)
    cycles = bpy.context.preferences.addons["cycles"].preferences
    snap[("preferences", "cycles")] = (cycles.compute_device_type,
                                       [(d.id, d.type, d.use) for d in cycles.devices])
    snap[("preferences", "system")] = _plain(bpy.context.preferences.system)
    return snap


def _diff(before: dict, after: dict) -> list:
    out = [f"gone: {k}" for k in before if k not in after] + [f"new: {k}" for k in after if k not in before]
    for k in before:
        if k in after and before[k] != after[k]:
            a, b = before[k], after[k]
            if isinstance(a, tuple) and len(a) == 3 and isinstance(a[1], dict):
                keys = [x for x in set(a[1]) | set(b[1]) if a[1].get(x) != b[1].get(x)]
                out.append(f"changed: {k}: users {a[0]}->{b[0]}, {sorted(keys)[:8]} {a[2] != b[2] and 'idprops'}")
            else:
                out.append(f"changed: {k}")
    return out


def _artist_file(bpy, path):
    """A file an artist might have: factory start-up plus own data and settings, saved and reopened."""
    bpy.ops.wm.read_factory_settings(use_empty=False)
    scene = bpy.context.scene
    cube = bpy.data.objects["Cube"]
    mat = bpy.data.materials.new("ArtistPaint")
    mat.diffuse_color = (0.8, 0.1, 0.1, 1.0)
    cube.data.materials.clear()
    cube.data.materials.append(mat)
    with bpy.context.temp_override(scene=scene):
        bpy.ops.rigidbody.world_add()
    scene.rigidbody_world.substeps_per_frame = 7
    scene.rigidbody_world.solver_iterations = 23
    with bpy.context.temp_override(scene=scene, object=cube, active_object=cube, selected_objects=[cube],
                                   selected_editable_objects=[cube]):
        bpy.ops.rigidbody.object_add(type="ACTIVE")
    cube.rigid_body.mass = 3.5
    world = bpy.data.worlds.new("ArtistWorld")
    scene.world = world
    r, c = scene.render, scene.cycles
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y, r.resolution_percentage = 1280, 720, 50
    r.film_transparent, r.filter_size, r.fps = True, 2.0, 30
    r.image_settings.file_format = "JPEG"
    c.samples, c.use_denoising, c.use_adaptive_sampling, c.adaptive_threshold = 77, True, True, 0.02
    c.max_bounces, c.seed, c.device = 5, 42, "CPU"
    scene.view_layers[0].use_pass_z = False
    scene.frame_current = 12
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    # Orphans of this session (a deleted object's mesh, ...): not saved yet, and a purge deletes them.
    bpy.data.meshes.new("OrphanMesh")
    bpy.data.materials.new("OrphanMaterial")
    bpy.data.worlds.new("OrphanWorld")


@pytest.fixture
def artist_file(addon, bpy_module, tmp_path):
    """The artist's file, open; afterwards an empty factory file again (later tests expect one)."""
    _artist_file(bpy_module, str(tmp_path / "artist.blend"))
    yield
    bpy_module.ops.wm.read_factory_settings(use_empty=True)


@pytest.mark.slow
def test_build_preview_generate_remove_leave_the_artist_file_unchanged(artist_file, bpy_module, tmp_path):
    bpy = bpy_module
    user_scene = bpy.context.scene
    before = snapshot()
    assert ("meshes", "OrphanMesh") in before and before[("meshes", "OrphanMesh")][0] == 0
    user_scene.cycles.samples += 1  # the snapshot sees a changed setting
    assert _diff(before, snapshot()) == ["changed: ('scenes', 'Scene'): users 1->1, ['cycles'] False"]
    user_scene.cycles.samples -= 1

    cfg = config.load_preset(QUICK).replace(camera={"width_px": 64, "height_px": 48}, objects={"count": [3, 4]},
                                            output={"num_train": 1, "num_val": 0, "seed": 3})
    user_scene.amodal_settings.from_config(cfg)
    user_scene.amodal_session.output_dir = str(tmp_path / "dataset")

    assert bpy.ops.amodal.build_scene() == {"FINISHED"}
    studio = bpy.context.scene
    assert studio is not user_scene and studio.name.startswith("Amodal Studio")
    assert studio.amodal_settings.to_config() == cfg  # the panel shows the same settings there
    during = snapshot()
    assert not _diff(before, {k: v for k, v in during.items() if k in before and k != ("scenes", studio.name)})

    assert bpy.ops.amodal.render_preview() == {"FINISHED"}
    assert bpy.context.window_manager.amodal_preview.status.startswith("4 objects") or \
        "objects" in bpy.context.window_manager.amodal_preview.status
    assert bpy.ops.amodal.generate_dataset() == {"FINISHED"}
    assert os.path.isfile(tmp_path / "dataset" / "annotations" / "train.json")
    during = snapshot()
    assert not _diff(before, {k: v for k, v in during.items() if k in before}), _diff(before, during)[:10]

    assert bpy.ops.amodal.remove_scene() == {"FINISHED"}
    assert bpy.context.scene == user_scene
    after = snapshot()
    assert not _diff(before, after), _diff(before, after)[:20]


def test_pick_device_leaves_preferences_when_no_gpu(bpy_module):
    """On a machine without a GPU, 'auto' finds none and writes nothing into the preferences."""
    from pipeline.blender import device as devices

    prefs = bpy_module.context.preferences.addons["cycles"].preferences
    before = (prefs.compute_device_type, {d.id: d.use for d in prefs.devices})
    devices.forget_device_choice()
    device = devices.pick_device("auto")
    if device == "GPU":
        pytest.skip("this machine has a GPU; the no-GPU path cannot be checked here")
    after = {d.id: d.use for d in prefs.devices}
    assert prefs.compute_device_type == before[0]
    # Devices Cycles lists when asked (a refresh) are no setting; none may have been switched on.
    assert {k: after[k] for k in before[1]} == before[1] and not any(v for k, v in after.items() if k not in before[1])
