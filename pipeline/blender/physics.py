"""Drop the objects into the bin with Blender's rigid-body physics and freeze the result."""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..core.scene.contacts import MeshProbe, bin_boxes, find_penetrations, ground_box
from .scene import boxes_mesh

__all__ = ["SettleResult", "SettledDrop", "simulate_drop", "settled_drop", "restore_drop", "repair_penetrations"]


@dataclass(frozen=True)
class SettleResult:
    frames: int  # frames simulated (all rounds)
    settled: bool  # all objects came to rest before the frame limit
    removed: tuple  # pass indices of objects that ended outside the bin
    sunk: tuple = ()  # pass indices removed for lying deeper than max_penetration_m inside something
    rounds: int = 0  # repair rounds run (re-settles after removing sunken objects)


@dataclass(frozen=True)
class SettledDrop:
    """A drop as :func:`simulate_drop` left it: what its render needs, without simulating again.

    An occlusion target judges a drop's candidates by their mask pass, each after its own
    physics; the kept candidate's photoreal render starts from this instead of a second
    identical simulation (``occlusion_run``).

    Attributes:
        poses: {pass index: (4, 4) object-to-world} of the objects left in the scene, the
            matrices the drop set (float32 values, as Blender holds them).
        settle: the drop's SettleResult (frames, settled, removed, sunk).
    """

    poses: dict
    settle: SettleResult


def _add_rigid_body(scene, ob, kind: str) -> None:
    with bpy.context.temp_override(scene=scene, object=ob, active_object=ob,
                                   selected_objects=[ob], selected_editable_objects=[ob]):
        bpy.ops.rigidbody.object_add(type=kind)


def _matrices(obs) -> np.ndarray:
    return np.array([np.array(ob.matrix_world) for ob in obs])


def _inside_bin(matrix: np.ndarray, b) -> bool:
    """Whether an object's centre of mass lies within the bin's walls, below a loose lid."""
    x, y, z = matrix[:3, 3]
    return bool(abs(x) <= b.inner_length / 2 + 0.01 and abs(y) <= b.inner_width / 2 + 0.01
                and -0.05 < z < b.wall_height + 0.5 * max(b.inner_length, b.inner_width))


def simulate_drop(built, spec, physics) -> SettleResult:
    """Drop, settle, then check and repair: no object may end deeper than
    ``physics.max_penetration_m`` inside the bin, the ground or another object.

    The check (pipeline.core.scene.contacts) reads only the meshes and the baked poses, what the
    dataset exports. Objects over the limit are removed (for a pair, the lighter one: the
    one that was pushed) and the rest settle again, up to ``physics.repair_rounds`` times;
    what still breaks the rule after the last round is removed without a re-settle.
    """
    frames, removed = 0, []
    waves = sorted({o.wave for o in built.specs.values()})
    for w in waves[:-1]:
        # Waves before the last settle with only the objects released so far; the next wave
        # is lifted clear of the pile first if its spawn would touch it.
        early = _settle(built, spec, physics, only={k for k, o in built.specs.items() if o.wave <= w})
        frames += early.frames
        removed += list(early.removed)
        pile = {k for k, o in built.specs.items() if o.wave <= w}  # what stayed in the bin
        _lift_clear(built, {k for k, o in built.specs.items() if o.wave == w + 1}, pile, physics.spawn_spacing_m)
    result = _settle(built, spec, physics)
    frames += result.frames
    removed += list(result.removed)
    settled, sunk, rounds = result.settled, [], 0
    while True:
        victims = repair_penetrations(built, spec, physics)
        if not victims:
            break
        sunk += victims
        if rounds >= physics.repair_rounds:
            break
        rounds += 1
        again = _settle(built, spec, physics)
        frames += again.frames
        settled = again.settled
        removed += list(again.removed)
    return SettleResult(frames=frames, settled=settled, removed=tuple(removed), sunk=tuple(sunk), rounds=rounds)


def settled_drop(built, settle: SettleResult) -> SettledDrop:
    """The state of ``built`` right after :func:`simulate_drop` returned ``settle`` (before any
    render: a render's evaluation writes back recomposed matrices)."""
    return SettledDrop(poses={k: np.array(ob.matrix_world) for k, ob in built.objects.items()}, settle=settle)


def restore_drop(built, state: SettledDrop, physics) -> SettleResult:
    """Put a freshly built drop (``build_scene`` of the same spec) into ``state``, as
    :func:`simulate_drop` would have left it: the objects it removed are removed, the others
    get its matrices, and the scene's frame settings are those a settle sets. Returns the
    drop's SettleResult."""
    gone = sorted(set(built.objects) - set(state.poses))
    unknown = sorted(set(state.poses) - set(built.objects))
    if unknown:
        raise ValueError(f"restore_drop: the settled drop has objects {unknown} this scene was not built with")
    for k in gone:
        bpy.data.objects.remove(built.objects.pop(k), do_unlink=True)
        built.specs.pop(k)
    scene = built.scene
    scene.render.fps = physics.fps
    scene.frame_start = 1
    scene.frame_end = physics.max_frames + 1
    scene.frame_set(1)
    for k in sorted(built.objects):
        built.objects[k].matrix_world = Matrix(state.poses[k].tolist())
    return state.settle


def _world_z(built, k: int) -> np.ndarray:
    """World heights of object ``k``'s vertices, from its model (the mesh the scene was built
    from and the contact check reads) and its pose."""
    m = np.array(built.objects[k].matrix_world)
    return np.asarray(built.specs[k].asset.mesh.vertices) @ m[2, :3] + m[2, 3]


def _lift_clear(built, wave: set, pile: set, spacing: float) -> None:
    """Raise the objects of ``wave`` together until their lowest point is ``spacing`` above
    the highest point of the objects in ``pile`` (no change when already clear)."""
    if not wave or not pile:
        return
    top = max(float(_world_z(built, k).max()) for k in pile)
    bottom = min(float(_world_z(built, k).min()) for k in wave)
    lift = top + spacing - bottom
    if lift > 0:
        for k in wave:
            built.objects[k].location.z += lift


_PROBES: dict = {}


def repair_penetrations(built, spec, physics) -> list:
    """Remove the objects that lie too deep inside something; returns their pass indices."""
    objects = {k: (built.specs[k].asset.mesh, np.array(ob.matrix_world)) for k, ob in built.objects.items()}
    if len(_PROBES) > 512:
        _PROBES.clear()
    probes = {}
    for k in objects:
        asset = built.specs[k].asset
        key = (asset.name, hash(np.asarray(asset.mesh.vertices).tobytes()))
        if key not in _PROBES:
            _PROBES[key] = MeshProbe(asset.mesh)
        probes[k] = _PROBES[key]
    found = find_penetrations(objects, spec.bin, physics.max_penetration_m, probes)
    victims = []
    for p in found:
        if p.pass_index in victims or (isinstance(p.other, int) and p.other in victims):
            continue
        k = p.pass_index
        if isinstance(p.other, int) and built.specs[p.other].mass_kg < built.specs[k].mass_kg:
            k = p.other
        victims.append(k)
    for k in victims:
        bpy.data.objects.remove(built.objects.pop(k), do_unlink=True)
        built.specs.pop(k)
    return victims


# The bin's floor collides as a slab this much deeper than the visible floor, down into the
# ground slab: an object knocked into the floor by one landing on it is pushed back up, where
# with the floor's true 1-2 cm it came out below it and lay on the ground.
_FLOOR_DEPTH_M = 0.1


def collider_boxes(b) -> list:
    """The boxes (centre xyz, size xyz) the drop collides with in place of the bin and ground
    meshes: the bin's walls exactly (``contacts.bin_boxes``, what the penetration check reads),
    its floor with the same top face but ``_FLOOR_DEPTH_M`` deeper, and the ground slab."""
    ((cx, cy, _), (sx, sy, t)), *walls = bin_boxes(b)
    floor = ((cx, cy, -(t + _FLOOR_DEPTH_M) / 2), (sx, sy, t + _FLOOR_DEPTH_M))
    return [floor, *walls, ground_box(b)]


def _add_colliders(built, b) -> list:
    """Temporary invisible passive boxes for one settle (``collider_boxes``).

    Bullet pushes an object out of a convex box through the box's nearest face; out of the
    bin's triangle mesh it pushed one knocked halfway into the thin floor out below it.
    """
    out = []
    try:
        for i, (centre, size) in enumerate(collider_boxes(b)):
            name = f"amodal_drop_collider_{i}"
            ob = bpy.data.objects.new(name, boxes_mesh(name, [((0, 0, 0), size)]))
            out.append(ob)
            ob.location = centre  # a BOX shape is centred on its object's origin
            ob.hide_render = True
            built.collection.objects.link(ob)
            _add_rigid_body(built.scene, ob, "PASSIVE")
            rb = ob.rigid_body
            rb.collision_shape = "BOX"
            rb.friction = 0.6
            rb.use_margin = True
            rb.collision_margin = 0.0005
    except BaseException:
        _remove_colliders(out)  # nothing of a failed drop's set-up stays in the scene
        raise
    return out


def _remove_colliders(colliders) -> None:
    for ob in colliders:
        mesh = ob.data
        bpy.data.objects.remove(ob, do_unlink=True)
        bpy.data.meshes.remove(mesh)


def _settle(built, spec, physics, only: set | None = None) -> SettleResult:
    """Run the simulation until every object rests or the frame limit, then bake the poses.

    Args:
        built: BuiltScene from build_scene.
        spec: the SceneSpec (bin size decides which objects count as outside).
        physics: PhysicsConfig (fps, substeps, thresholds, frame limit).
        only: pass indices that take part (a drop wave and those before it); the others
            stay where they are and collide with nothing. None: every object.
    """
    scene = built.scene
    added = scene.rigidbody_world is None
    if added:
        with bpy.context.temp_override(scene=scene):
            bpy.ops.rigidbody.world_add()
    world = scene.rigidbody_world
    world.substeps_per_frame = physics.substeps
    world.solver_iterations = physics.solver_iterations
    scene.render.fps = physics.fps
    scene.frame_start = 1
    scene.frame_end = physics.max_frames + 1
    world.point_cache.frame_start = 1
    world.point_cache.frame_end = physics.max_frames + 1

    colliders = _add_colliders(built, spec.bin)
    try:
        return _run_and_bake(built, spec, physics, only, added)
    finally:
        _remove_colliders(colliders)


def _run_and_bake(built, spec, physics, only, added: bool) -> SettleResult:
    """``_settle``'s simulation in the world it set up (``added``: it made the world)."""
    scene, world = built.scene, built.scene.rigidbody_world
    movers = [built.objects[k] for k in sorted(built.objects) if only is None or k in only]
    for ob in movers:
        o = built.specs[ob.pass_index]
        _add_rigid_body(scene, ob, "ACTIVE")
        rb = ob.rigid_body
        rb.collision_shape = "CONVEX_HULL" if o.collision == "convex_hull" else "MESH"
        rb.mass, rb.friction, rb.restitution = o.mass_kg, o.friction, o.restitution
        # Bullet's default 4 cm margin would float 5 cm items visibly above each other.
        rb.use_margin = True
        rb.collision_margin = 0.001
        rb.linear_damping, rb.angular_damping = physics.linear_damping, physics.angular_damping

    # An object counts as at rest when its net motion over the last settle_frames frames is
    # slow: averaging over a window ignores the solver's in-place jitter of light items.
    scene.frame_set(1)
    history = [_matrices(movers)]
    frame, settled, window = 1, False, physics.settle_frames
    span = window / physics.fps
    for frame in range(2, physics.max_frames + 2):
        scene.frame_set(frame)
        history.append(_matrices(movers))
        if len(history) <= window:
            continue
        old, cur = history[-window - 1], history[-1]
        history.pop(0)
        # Objects that left the bin are removed afterwards: don't wait for them to stop.
        keep = np.array([_inside_bin(m, spec.bin) for m in cur], bool)
        old, cur = old[keep], cur[keep]
        lin = np.linalg.norm(cur[:, :3, 3] - old[:, :3, 3], axis=1) / span
        rel = np.einsum("nji,njk->nik", old[:, :3, :3], cur[:, :3, :3])
        ang = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)) / span
        if lin.max(initial=0) < physics.linear_threshold_m_s and ang.max(initial=0) < physics.angular_threshold_rad_s:
            settled = True
            break

    final = {ob.pass_index: np.array(ob.matrix_world) for ob in movers}
    if added:  # a world the scene had before stays (clear_scene removes the objects from it)
        group = world.collection
        with bpy.context.temp_override(scene=scene):
            bpy.ops.rigidbody.world_remove()
        if group is not None and group.users == 0:
            bpy.data.collections.remove(group)  # the world's object group, orphaned by world_remove
    scene.frame_set(1)
    for ob in movers:
        ob.matrix_world = Matrix(final[ob.pass_index].tolist())

    removed = []
    for k, m in final.items():
        if not _inside_bin(m, spec.bin):
            removed.append(k)
            bpy.data.objects.remove(built.objects.pop(k), do_unlink=True)
            built.specs.pop(k)
    return SettleResult(frames=frame, settled=settled, removed=tuple(removed))
