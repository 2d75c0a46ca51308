"""Build a core SceneSpec in Blender: bin, ground, objects, camera, lights and world.

Everything lives in one collection so the same code serves a throw-away batch scene and
the add-on's own scene in the artist's open file. Every data-block ``build_scene`` creates
(objects, meshes, materials, node groups, the world, a newly loaded HDRI, ...) is tagged
with the ID property ``MADE_TAG``; ``clear_scene`` removes exactly the tagged ones and the
rigid-body world only when the pipeline added it, so nothing of the artist's is purged.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from ..core.camera.geometry import BLENDER_FROM_CV, blender_lens, quaternion_to_matrix
from ..core.config.config import RenderConfig
from ..core.scene.contacts import bin_boxes, ground_box
from ..core.scene.shading import shade_mesh
from .materials import COLOR_ATTRIBUTE, UV_LAYER, empty_node_tree, make_material

__all__ = ["BuiltScene", "COLLECTION", "MADE_TAG", "build_scene", "clear_scene", "bin_mesh_parts", "boxes_mesh",
           "studio_light_path", "object_poses", "id_pointers", "tag_new_ids", "made_ids", "place_camera",
           "pack_generated_images"]

COLLECTION = "Amodal Studio"
MADE_TAG = "amodal_studio_made"  # ID property on every data-block the pipeline created
_RBW_TAG = "amodal_studio_rigidbody_world"  # scene property: the pipeline added its rigid-body world


def _id_collections():
    for prop in bpy.types.BlendData.bl_rna.properties:
        if prop.type == "COLLECTION" and prop.identifier not in ("window_managers", "screens", "workspaces",
                                                                  "libraries"):
            yield getattr(bpy.data, prop.identifier)


def id_pointers() -> set:
    """Memory addresses of every local data-block in the file (to tell new ones apart)."""
    return {ident.as_pointer() for coll in _id_collections() for ident in coll if ident.library is None}


def tag_new_ids(before: set) -> list:
    """Tag every data-block not in ``before`` (an ``id_pointers()`` result) as made by the pipeline."""
    new = [ident for coll in _id_collections() for ident in coll
           if ident.library is None and ident.as_pointer() not in before]
    for ident in new:
        ident[MADE_TAG] = 1
    return new


def made_ids() -> list:
    """Every data-block tagged as made by the pipeline."""
    return [ident for coll in _id_collections() for ident in coll if ident.get(MADE_TAG)]


@dataclass
class BuiltScene:
    """Handles to what build_scene made; ``objects`` maps pass index to Blender object."""

    scene: bpy.types.Scene
    collection: bpy.types.Collection
    objects: dict = field(default_factory=dict)
    specs: dict = field(default_factory=dict)
    statics: list = field(default_factory=list)  # bin and ground
    camera: object = None


def _mesh(name: str, vertices, faces, sharp_edge_deg: float | None = None, normals=None,
          look=None, uv=None) -> bpy.types.Mesh:
    """A triangle mesh shaded as ``pipeline.core.scene.shading`` decides: flat faces flat (Blender's
    ``sharp_face``), the rest smooth with the decided corner normals (custom split normals),
    so curved surfaces shade smooth and creases sharper than ``sharp_edge_deg`` (None: the
    ``render.sharp_edge_deg`` default) stay sharp; ``normals`` are the file's own (V, 3)
    vertex normals, kept; ``uv`` a printed label's (F, 3, 2) per-corner UVs. Every face's state is written: a mesh built through foreach_set
    has no ``sharp_face`` attribute, so Blender 4.1+ would shade every face smooth."""
    if sharp_edge_deg is None:
        sharp_edge_deg = RenderConfig().sharp_edge_deg
    me = bpy.data.meshes.new(name)
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int32)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(f.size)
    me.loops.foreach_set("vertex_index", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    if look is not None:
        _own_attributes(me, look, f)
    if uv is not None:  # per-corner UVs of a printed label (before validate, which keeps them aligned)
        me.uv_layers.new(name=UV_LAYER).data.foreach_set("uv", np.asarray(uv, np.float32).ravel())
    me.update(calc_edges=True)
    me.validate()
    # Shade the faces Blender kept (validate drops degenerate ones), in its loop order.
    kept = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", kept)
    shading = shade_mesh(v, kept.reshape(-1, 3), sharp_edge_deg, normals)
    me.polygons.foreach_set("use_smooth", ~shading.flat)
    if not shading.all_flat:
        me.normals_split_custom_set(shading.corner_normals.reshape(-1, 3))
    return me


def _own_attributes(me, look, faces) -> None:
    """Per-corner UVs and per-vertex colours of a file's own look (before validate, which keeps them aligned)."""
    if look.uv is not None:
        layer = me.uv_layers.new(name=UV_LAYER)
        layer.data.foreach_set("uv", np.asarray(look.uv, np.float32)[faces.ravel()].ravel())
    if look.vertex_colors is not None:
        attr = me.color_attributes.new(COLOR_ATTRIBUTE, "FLOAT_COLOR", "POINT")
        attr.data.foreach_set("color", np.asarray(look.vertex_colors, np.float32).ravel())


def _link(built: BuiltScene, name: str, data) -> bpy.types.Object:
    ob = bpy.data.objects.new(name, data)
    built.collection.objects.link(ob)
    return ob


def bin_mesh_parts(spec) -> list:
    """Boxes (centre xyz, size xyz) of the bin's floor and four walls, world metres."""
    return bin_boxes(spec)


def boxes_mesh(name, parts) -> bpy.types.Mesh:
    """One mesh of the boxes ``parts`` [(centre xyz, size xyz)], in its object's coordinates, flat-shaded."""
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    verts, faces = [], []
    for centre, size in parts:
        faces += [[i + len(verts) for i in t] for t in tris]
        verts += list(corners * np.asarray(size) + np.asarray(centre))
    return _mesh(name, verts, faces)


def studio_light_path(name: str) -> str:
    """Path of a studio-light HDRI shipped inside Blender (``city``, ``studio``, ...)."""
    folder = bpy.utils.system_resource("DATAFILES", path="studiolights/world")
    path = os.path.join(folder, f"{name}.exr") if folder else ""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"studio light {name!r} is not shipped with this Blender build")
    return path


def _world(scene, lighting, map_px: int) -> None:
    world = bpy.data.worlds.new("amodal_world")
    scene.world = world
    # Cycles' automatic importance map is rebuilt at the HDRI's full size on every render
    # (about 1.5 s each); a manual one has the size render.world_map_px gives it. The world
    # is built with it, so an F12 render of the built scene samples the world as the
    # pipeline does (configure_photoreal sets it again before each photoreal render).
    world.cycles.sampling_method = "MANUAL"
    world.cycles.sample_map_resolution = map_px
    nodes, links = empty_node_tree(world)
    out = nodes.new("ShaderNodeOutputWorld")
    bg = nodes.new("ShaderNodeBackground")
    bg.inputs["Strength"].default_value = lighting.hdri_strength
    if lighting.hdri:
        env = nodes.new("ShaderNodeTexEnvironment")
        env.image = bpy.data.images.load(studio_light_path(lighting.hdri), check_existing=True)
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value[2] = lighting.hdri_rotation_rad
        coord = nodes.new("ShaderNodeTexCoord")
        links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], env.inputs["Vector"])
        links.new(env.outputs["Color"], bg.inputs["Color"])
    else:
        bg.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    links.new(bg.outputs[0], out.inputs["Surface"])


def _camera(built: BuiltScene, spec) -> None:
    ob = _link(built, "Camera", bpy.data.cameras.new("amodal_camera"))
    built.scene.camera = ob
    built.camera = ob
    place_camera(built, spec)


def place_camera(built: BuiltScene, spec) -> None:
    """Set the built scene's camera to ``spec`` (a core CameraSpec): pose, lens, resolution.

    Another view of the same drop moves only the camera; the settled objects stay.
    """
    cam, ob = built.camera.data, built.camera
    K, width, height = spec.render_canvas()  # with lens distortion: the larger canvas it is remapped from
    lens = blender_lens(K, width, height, spec.sensor_width_mm)
    cam.type = "PERSP"
    cam.lens_unit = "MILLIMETERS"
    cam.lens = spec.focal_mm if spec.calibrated_K is None else lens["lens_mm"]
    cam.sensor_width = spec.sensor_width_mm
    cam.sensor_fit = "HORIZONTAL"
    cam.shift_x, cam.shift_y = lens["shift_x"], lens["shift_y"]
    cam.clip_start, cam.clip_end = 0.01, 100.0
    m = np.eye(4)
    m[:3, :3] = np.asarray(spec.R_world_from_cam) @ BLENDER_FROM_CV
    m[:3, 3] = spec.position
    ob.matrix_world = Matrix(m.tolist())
    r = built.scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x, r.pixel_aspect_y = lens["pixel_aspect_x"], lens["pixel_aspect_y"]


def build_scene(spec, scene: bpy.types.Scene | None = None, world_map_px: int | None = None,
                sharp_edge_deg: float | None = None) -> BuiltScene:
    """Create the scene's objects at their spawn poses (before physics).

    Args:
        spec: pipeline.core.scene.sampling.SceneSpec.
        scene: target scene; the current one when None.
        world_map_px: width of the HDRI world's importance map (``render.world_map_px``);
            None: that field's default.
        sharp_edge_deg: the angle above which an object's faces meet at a sharp edge
            (``render.sharp_edge_deg``); None: that field's default.
    """
    if world_map_px is None:
        world_map_px = RenderConfig().world_map_px
    scene = scene or bpy.context.scene
    clear_scene(scene)
    before = id_pointers()
    if scene.rigidbody_world is None:
        scene[_RBW_TAG] = 1  # the drop adds one: clear_scene may remove it
    coll = bpy.data.collections.new(COLLECTION)
    scene.collection.children.link(coll)
    built = BuiltScene(scene=scene, collection=coll)

    b = spec.bin
    bin_ob = _link(built, "Bin", boxes_mesh("bin", bin_mesh_parts(b)))
    bin_ob.data.materials.append(make_material(b.material, "bin"))
    # A thick slab, so nothing falling off the bin tunnels through the ground.
    ground = _link(built, "Ground", boxes_mesh("ground", [ground_box(b)]))
    ground.data.materials.append(make_material(b.floor_material, "ground"))
    built.statics = [bin_ob, ground]
    for ob in built.statics:
        ob.pass_index = 0

    for o in spec.objects:
        mesh = o.asset.mesh
        own = getattr(o.material, "own", None)
        label = getattr(o.material, "label", None)
        me = _mesh(o.asset.name, mesh.vertices, mesh.faces, sharp_edge_deg, getattr(o.asset, "normals", None), own,
                   None if label is None else label.uv)
        me.materials.append(make_material(o.material, f"{o.asset.name}_{o.pass_index}"))
        ob = _link(built, f"{o.pass_index:03d}_{o.asset.name}", me)
        m = np.eye(4)
        m[:3, :3] = quaternion_to_matrix(o.quaternion)
        m[:3, 3] = o.position
        ob.matrix_world = Matrix(m.tolist())
        ob.pass_index = o.pass_index
        built.objects[o.pass_index] = ob
        built.specs[o.pass_index] = o

    _camera(built, spec.camera)
    _world(scene, spec.lighting, world_map_px)
    for i, light in enumerate(spec.lighting.area_lights):
        data = bpy.data.lights.new(f"area_{i}", "AREA")
        data.size = light.size_m
        data.energy = light.power_w
        data.color = light.color
        ob = _link(built, f"Area light {i}", data)
        ob.location = light.position  # an area light faces -z, straight down, unrotated
    tag_new_ids(before)
    return built


def clear_scene(scene: bpy.types.Scene) -> None:
    """Remove what build_scene made (the data-blocks tagged ``MADE_TAG``) and nothing else.

    The rigid-body world goes only if the pipeline added it to ``scene``; data the artist
    made, orphans included, stays as it is.
    """
    made = made_ids()
    objects = [ident for ident in made if isinstance(ident, bpy.types.Object)]
    for ob in objects:
        bpy.data.objects.remove(ob, do_unlink=True)
    if scene.get(_RBW_TAG):
        rbw = scene.rigidbody_world
        if rbw is not None:
            group = rbw.collection
            with bpy.context.temp_override(scene=scene):
                bpy.ops.rigidbody.world_remove()
            if group is not None and group.users == 0:
                bpy.data.collections.remove(group)
        del scene[_RBW_TAG]
    rest = [ident for ident in made_ids() if not isinstance(ident, bpy.types.Scene)]
    if scene.world is not None and scene.world.get(MADE_TAG):
        scene.world = None
    if rest:
        bpy.data.batch_remove(rest)


def pack_generated_images() -> int:
    """Pack the images the pipeline generated and left unpacked (the printed labels) into the
    file, so that a saved .blend keeps them; returns how many. The batch renderer never saves
    and skips it."""
    images = [img for img in bpy.data.images
              if img.get(MADE_TAG) and img.packed_file is None and img.source == "GENERATED"]
    for img in images:
        img.pack()
    return len(images)


def object_poses(built) -> dict:
    """{pass index: (4, 4) object-to-world matrix} of the objects still in the scene."""
    return {k: np.array(ob.matrix_world) for k, ob in built.objects.items()}
