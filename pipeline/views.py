"""One view of a drop, up to its annotations: build and settle the drop, render the label
passes, annotate.

Shared by the renderer (``generate``: the kept images, with their photoreal render) and the
occlusion target's candidate judge (``occlusion_run``: a drop judged from its mask pass alone),
so a candidate's counts are those of the image it would become.
"""

from __future__ import annotations

import numpy as np

from .core.annotation.annotations import ObjectFacts, build_annotations
from .core.annotation.masks import derive_masks
from .core.camera.distortion import distort_image, needs_remap
from .core.camera.geometry import project, world_to_camera
from .core.config.config import SceneConfig
from .core.scene.plan import ImageJob
from .core.scene.sampling import sample_view

__all__ = ["object_facts", "lens_distort", "build_and_drop", "label_passes", "annotate_view"]


def object_facts(spec, poses: dict, K, R_cw, t_cw, width, height) -> list:
    """The annotation facts (:class:`ObjectFacts`) of the objects of ``spec`` still in the scene."""
    facts = []
    for o in spec.objects:
        if o.pass_index not in poses:
            continue
        M = poses[o.pass_index]
        R, t = R_cw @ M[:3, :3], R_cw @ M[:3, 3] + t_cw
        v = o.asset.mesh.vertices @ R.T + t
        uv = project(v[v[:, 2] > 1e-6], K, spec.camera.dist if spec.camera.distortion_applied else None)
        truncated = bool((uv[:, 0] < -0.5).any() or (uv[:, 1] < -0.5).any()
                         or (uv[:, 0] > width - 0.5).any() or (uv[:, 1] > height - 0.5).any())
        facts.append(ObjectFacts(pass_index=o.pass_index, asset=o.asset.name, family=o.asset.family,
                                 mesh_file=f"meshes/{o.asset.name}.ply", material=o.material.kind,
                                 R_cam=R, t_cam=t, truncated=truncated, category_id=o.asset.category_id,
                                 category=o.asset.category, bop_obj_id=o.asset.bop_obj_id, scale=o.asset.scale))
    return facts


def lens_distort(cam, canvas: np.ndarray, mode: str = "nearest", fill=0, scale: int = 1) -> np.ndarray:
    """``canvas`` (rendered on ``cam.render_canvas()``, at ``scale`` times its resolution) as the stored
    image: remapped through the calibrated lens's distortion and focal lengths where the canvas
    differs, else as it is."""
    return distort_image(canvas, cam.K(), cam.dist, cam.width, cam.height, mode, fill, cam.distortion_applied, scale)


def build_and_drop(cfg: SceneConfig, libraries: dict, job: ImageJob, scene=None, pack_images: bool = False,
                   settled=None):
    """Sample one image's drop, build it in ``scene`` seen from the image's camera and let the
    objects settle.

    Args:
        settled: the drop's ``physics.SettledDrop`` from an earlier settle of the same job's
            drop in this process (an occlusion target's kept candidate): restored instead
            of simulated again, to the same state.

    Returns (SceneSpec of the image, BuiltScene, SettleResult); the add-on's Build Scene
    stops here, with ``pack_images`` (the labels' pixels then stay in a saved .blend).
    """
    from .blender.cycles import configure_look
    from .blender.physics import restore_drop, simulate_drop
    from .blender.scene import build_scene, pack_generated_images

    spec = sample_view(cfg, libraries[job.split], job)
    built = build_scene(spec, scene, world_map_px=cfg.render.world_map_px, sharp_edge_deg=cfg.render.sharp_edge_deg)
    if pack_images:
        pack_generated_images()
    # The photoreal render sets it again; here, so that an F12 render of the add-on's built
    # scene renders as the pipeline does.
    configure_look(built.scene, cfg.render)
    if settled is not None:
        return spec, built, restore_drop(built, settled, cfg.physics)
    return spec, built, simulate_drop(built, spec, cfg.physics)


def label_passes(cfg: SceneConfig, cam, built, amodal_method=None, photoreal=None) -> tuple:
    """(instance_ids, depth, pass_indices, amodal_masks) of a view at the stored image's pixels.

    Args:
        photoreal: (instance_ids, depth) of the view's photoreal render where its labels serve
            (no lens remap); None renders them apart, at pixel centres (a calibrated lens's
            supersampled canvas, or a candidate drop judged without its photoreal render).
    """
    from .blender.passes import render_amodal, render_labels, supersampled

    remap = needs_remap(cam.K(), cam.dist, cam.distortion_applied)
    scale = cfg.camera.label_supersampling if remap else 1
    with supersampled(built.scene, scale):  # labels from a finer canvas: edges within 0.5 / scale px
        ids, depth = render_labels(built, cfg.render) if photoreal is None else photoreal
        keys, amodal = render_amodal(built, cfg.render, amodal_method)
    ids, depth = lens_distort(cam, ids, scale=scale), lens_distort(cam, depth, fill=np.inf, scale=scale)
    amodal = np.ascontiguousarray(np.moveaxis(lens_distort(cam, np.moveaxis(amodal, 0, -1), scale=scale), -1, 0))
    return ids, depth, keys, amodal


def annotate_view(cfg: SceneConfig, spec, poses: dict, job: ImageJob, ids, keys, amodal) -> list:
    """The annotation records of one view from its label passes (:func:`label_passes`) and object poses."""
    cam = spec.camera
    R_cw, t_cw = world_to_camera(np.asarray(cam.R_world_from_cam), np.asarray(cam.position))
    facts = object_facts(spec, poses, cam.K(), R_cw, t_cw, cam.width, cam.height)
    by_index = {f.pass_index: f for f in facts}
    masks = derive_masks(ids, amodal, keys)
    return build_annotations(job.image_id, ids, masks, [by_index[k] for k in keys], cfg.objects.min_visible_px)
