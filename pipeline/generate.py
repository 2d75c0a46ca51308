"""Render a dataset: the one code path behind the command line and the add-on.

preset -> config -> scene spec (core) -> Blender scene and passes (blender layer)
-> masks and annotation records (core) -> files (core writer).
"""

from __future__ import annotations

import hashlib
import io
import os
import time
from dataclasses import dataclass

import numpy as np

from .core.annotation.annotations import build_image_record
from .core.base.fileio import atomic_write
from .core.camera.distortion import needs_remap
from .core.checks.checks import check_dataset
from .core.config.config import ConfigError, SceneConfig
from .core.folder import writer
from .core.folder.dataset import prepare_output
from .core.folder.layout import SPLITS, image_paths, record_ids, record_path
from .core.folder.lock import hold_folder
from .core.run.resume import inspect_finished
from .core.scene.assets import build_library
from .core.scene.plan import ImageJob, group_drops, plan_images
from .core.scene.sampling import sample_view
from .core.sensors.camera_effects import apply_camera_effects
from .core.sensors.depth_sensor import sensor_depth_png, sensor_record
from .views import annotate_view, build_and_drop, label_passes, lens_distort

__all__ = ["ImageResult", "renderer_fingerprint", "repair_finished", "check_resumed", "check_libraries",
           "load_libraries", "lens_distort", "build_and_drop", "render_scene", "render_drop", "write_image",
           "generate_dataset"]


@dataclass
class ImageResult:
    """One rendered scene: its spec, passes and annotation records (not yet on disk)."""

    spec: object
    passes: object  # blender.passes.RenderPasses
    poses: dict  # pass index -> (4, 4) object-to-world
    record: dict  # {"image": ..., "annotations": [...]}
    removed: tuple
    settle_frames: int
    seconds: dict  # wall time per stage: physics, photoreal, amodal


def load_libraries(cfg: SceneConfig) -> dict:
    """{split: [Asset]} with disjoint models per split."""
    libs = {s: build_library(cfg.objects, cfg.output.seed, s) for s in SPLITS}
    shared = {a.name for a in libs["train"]} & {a.name for a in libs["val"]}
    if shared:  # build_library draws disjoint seeds per split; this guards that promise
        raise RuntimeError(f"object models in both splits: {sorted(shared)}")
    return libs


def renderer_fingerprint() -> dict:
    """The renderer's identity, part of a dataset's fingerprint: what else shapes its pixels.

    Blender's version and build, and Cycles' build features that change images (OIDN
    denoising, Embree, OSL, path guiding).
    """
    import bpy

    info = {"blender": bpy.app.version_string,
            "build_hash": bpy.app.build_hash.decode(errors="replace") if isinstance(bpy.app.build_hash, bytes)
            else str(bpy.app.build_hash)}
    try:
        import _cycles

        for name in ("with_openimagedenoise", "with_embree", "with_osl", "with_path_guiding"):
            if hasattr(_cycles, name):
                info[name.removeprefix("with_")] = bool(getattr(_cycles, name))
    except ImportError:
        info["cycles"] = False
    return info


def render_scene(cfg: SceneConfig, libraries: dict, job: ImageJob, scene=None,
                 amodal_method: str | None = None) -> ImageResult:
    """Build, drop, render and annotate one image in ``scene`` (the current one if None)."""
    return next(render_drop(cfg, libraries, [job], scene, amodal_method))


def render_drop(cfg: SceneConfig, libraries: dict, jobs: list, scene=None, amodal_method: str | None = None,
                settled=None):
    """Build and settle the drop of ``jobs`` (views of one drop) once, then render and
    annotate each view: yields one :class:`ImageResult` per job, in order.

    Physics is deterministic from the drop's seed, so a resumed run that needs only some
    views of a drop settles it again to the same poses. ``settled`` (a
    ``physics.SettledDrop`` of this drop, from an occlusion target's candidate judged in this
    process) skips that simulation: the drop is built and put into the settled state.
    """
    from .blender.scene import place_camera

    if len({j.drop for j in jobs}) != 1:
        raise ValueError(f"render_drop: jobs of several drops {sorted({j.drop for j in jobs})}")
    t0 = time.perf_counter()
    spec, built, settle = build_and_drop(cfg, libraries, jobs[0], scene, settled=settled)
    physics = time.perf_counter() - t0
    for n, job in enumerate(jobs):
        if n:
            spec = sample_view(cfg, libraries[job.split], job)
            place_camera(built, spec.camera)
        yield _render_view(cfg, spec, built, settle, job, amodal_method, physics if n == 0 else 0.0)


def _render_view(cfg: SceneConfig, spec, built, settle, job: ImageJob, amodal_method, physics: float) -> ImageResult:
    from .blender.passes import RenderPasses, render_photoreal_passes
    from .blender.scene import object_poses
    from .blender.sensor_depth import render_sensor_depth, wants_sensor_passes

    cam = spec.camera
    t1 = time.perf_counter()
    rgb, channels = render_photoreal_passes(built, cfg.render, sensor=wants_sensor_passes(cfg))
    ids = np.rint(channels["Object Index.X"]).astype(np.int32)
    depth = channels["Depth.Z"].astype(np.float32)
    remap = needs_remap(cam.K(), cam.dist, cam.distortion_applied)
    # A calibrated lens: Blender rendered a pinhole canvas, which every pass is remapped from the same way.
    rgb = lens_distort(cam, rgb, "linear")
    t2 = time.perf_counter()
    # The depth sensor sees the pinhole canvas the photoreal passes cover; its depth is remapped like the ideal one.
    ir_pair = {} if cfg.depth_sensor.write_ir_pair else None
    sensor_depth = render_sensor_depth(built, spec, cfg, job.seed, channels, ir_pair)
    if ir_pair is not None and ir_pair.get("left") is None:
        ir_pair = None  # nothing in view: no IR pair to write
    if sensor_depth is not None:
        sensor_depth = lens_distort(cam, sensor_depth, fill=0.0)
    t_sensor = time.perf_counter()
    ids, depth, keys, amodal = label_passes(cfg, cam, built, amodal_method, None if remap else (ids, depth))
    t3 = time.perf_counter()
    # The camera's noise, blur and colour go on the RGB alone: masks come from the geometry.
    rgb = apply_camera_effects(rgb, depth, cam, cfg.sensor, job.seed)
    seconds = {"physics": physics, "photoreal": t2 - t1 + time.perf_counter() - t3, "sensor": t_sensor - t2,
               "amodal": t3 - t_sensor}
    poses = object_poses(built)
    passes = RenderPasses(rgb=rgb, instance_ids=ids, depth=depth, amodal_masks=amodal, pass_indices=keys,
                          sensor_depth=sensor_depth, ir_pair=ir_pair)

    K = cam.K()
    anns = annotate_view(cfg, spec, poses, job, ids, keys, amodal)
    paths = image_paths(job.split, job.image_id)
    image = build_image_record(job.image_id, job.split, paths["rgb"], cam.width, cam.height, K,
                               np.asarray(cam.R_world_from_cam), np.asarray(cam.position), paths["depth"],
                               cfg.output.depth_scale_mm, job.seed, anns)
    if cam.calibrated_K is not None:  # the file's numbers exactly, not rounded
        image["K"] = [list(row) for row in cam.calibrated_K]
        image["dist_coeffs"] = list(cam.dist)
        image["distortion_applied"] = cam.distortion_applied
        image["calibration_file"] = os.path.basename(cfg.camera.calibration)
        if needs_remap(cam.K(), cam.dist, cam.distortion_applied):  # labels resampled: the checker allows for it
            image["label_supersampling"] = cfg.camera.label_supersampling
    image["drop"], image["view"] = job.drop, job.view
    image["settle_frames"] = settle.frames
    image["settled"] = settle.settled  # False: physics.max_frames ran out before every object came to rest
    image["removed_outside_bin"] = len(settle.removed)
    image["removed_sunk"] = len(settle.sunk)
    if sensor_depth is not None:
        image["depth_sensor_file"] = paths["depth_sensor"]
        image["depth_sensor"] = sensor_record(cfg.depth_sensor)
    if passes.ir_pair is not None:  # the IR views the stereo depth was matched from, and their geometry
        image["ir_files"] = [paths["ir_left"], paths["ir_right"]]
        image["ir_K"] = np.asarray(passes.ir_pair["K"], float).tolist()
        image["ir_baseline_m"] = float(passes.ir_pair["baseline_m"])
    return ImageResult(spec=spec, passes=passes, poses=poses, record={"image": image, "annotations": anns},
                       removed=settle.removed, settle_frames=settle.frames, seconds=seconds)


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


_MESH_BYTES: dict = {}  # id(mesh) -> PLY bytes: each model is exported once per process


def _mesh_ply(mesh) -> bytes:
    key = id(mesh)
    if key not in _MESH_BYTES:
        _MESH_BYTES[key] = (mesh, mesh.export(file_type="ply"))  # the mesh is kept so its id stays its own
    return _MESH_BYTES[key][1]


def write_image(out_dir: str, result: ImageResult, depth_scale_mm: float) -> None:
    """Write the meshes, RGB, depth and sensor depth, then the record last (its presence marks the image done).

    The image entry's ``sha256`` lists every file the image uses with the SHA-256 of its
    bytes, so the checker can tell a damaged PNG or mesh from the one that was written; the
    record is sealed with the SHA-256 of its own content (``writer.write_record``).
    """
    image = result.record["image"]
    digests = {}
    for o in result.spec.objects:
        if o.pass_index not in result.poses:
            continue
        rel = f"meshes/{o.asset.name}.ply"
        data = _mesh_ply(o.asset.mesh)
        if not os.path.exists(os.path.join(out_dir, rel)):
            atomic_write(os.path.join(out_dir, rel), data)
        digests[rel] = hashlib.sha256(data).hexdigest()
    rgb = _png_bytes(result.passes.rgb)
    atomic_write(os.path.join(out_dir, image["file_name"]), rgb)
    depth_mm = np.where(np.isfinite(result.passes.depth) & (result.passes.depth < 1e9),
                        result.passes.depth * 1000.0 / depth_scale_mm, 0)
    depth = _png_bytes(np.clip(np.rint(depth_mm), 0, 65535).astype(np.uint16))
    atomic_write(os.path.join(out_dir, image["depth_file"]), depth)
    digests[image["file_name"]] = hashlib.sha256(rgb).hexdigest()
    digests[image["depth_file"]] = hashlib.sha256(depth).hexdigest()
    used = {a["mesh_file"] for a in result.record["annotations"]} | {image["file_name"], image["depth_file"]}
    if result.passes.sensor_depth is not None:
        sensor = _png_bytes(sensor_depth_png(result.passes.sensor_depth, depth_scale_mm))
        atomic_write(os.path.join(out_dir, image["depth_sensor_file"]), sensor)
        digests[image["depth_sensor_file"]] = hashlib.sha256(sensor).hexdigest()
        used.add(image["depth_sensor_file"])
    if result.passes.ir_pair is not None:
        for rel, side in zip(image["ir_files"], ("left", "right")):
            data = _png_bytes(result.passes.ir_pair[side])
            atomic_write(os.path.join(out_dir, rel), data)
            digests[rel] = hashlib.sha256(data).hexdigest()
            used.add(rel)
    image["sha256"] = {rel: digests[rel] for rel in sorted(digests) if rel in used}
    writer.write_record(out_dir, result.record)


def _fmt(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def check_libraries(cfg: SceneConfig, libraries: dict, jobs: list) -> None:
    """Every split that has images to render has object models; ConfigError (exit 2) before any render."""
    for split in SPLITS:
        if any(j.split == split for j in jobs) and not libraries.get(split):
            where = f" from {cfg.objects.mesh_dir}" if cfg.objects.mesh_dir else ""
            raise ConfigError(f"objects: no object models for the {split} split{where} "
                              f"({sum(j.split == split for j in jobs)} {split} images to render): add meshes "
                              f"(objects.val_fraction sends a share of them to val), add objects.families, "
                              f"or set output.num_{split} = 0")


def _model_bytes(cfg: SceneConfig, libraries: dict, job: ImageJob, rel: str) -> bytes | None:
    """The PLY bytes this run writes for mesh ``rel`` of ``job``'s scene, or None if the scene has no such model.

    Sampling a scene is pure and cheap (no Blender), and gives the exact models the image
    was rendered with, scaled variants included.
    """
    spec = sample_view(cfg, libraries[job.split], job)
    for o in spec.objects:
        if f"meshes/{o.asset.name}.ply" == rel:
            return _mesh_ply(o.asset.mesh)
    return None


def repair_finished(cfg: SceneConfig, libraries: dict, out_dir: str, jobs: list, log=print) -> int:
    """Verify every finished image of ``jobs`` and undo what damage it finds; returns how many are kept.

    A finished image whose record, RGB or depth is damaged or missing loses its record, so
    that the run renders it again (byte-identical: the render is deterministic per image).
    A damaged or missing mesh is rewritten from the regenerated model; the images whose
    records list other bytes for it are rendered again. One log line per image or mesh
    says which file and what is wrong. Call it while holding the folder.
    """
    state = inspect_finished(out_dir, jobs)
    again = dict(state.rerender)  # job -> why
    for rel, mesh in sorted(state.meshes.items()):
        data = next((d for d in (_model_bytes(cfg, libraries, job, rel) for job, _ in mesh.users) if d is not None),
                    None)
        digest = hashlib.sha256(data).hexdigest() if data is not None else None
        if data is not None:
            atomic_write(os.path.join(out_dir, rel), data)
            log(f"rewriting {rel}: it {mesh.why} (listed by {len(mesh.users)} finished images)")
        elif os.path.exists(os.path.join(out_dir, rel)):
            os.remove(os.path.join(out_dir, rel))  # no model of this run has the name: its images go
        for job, listed in mesh.users:
            if listed is not None and listed != digest:
                again.setdefault(job, f"{rel} {mesh.why}, and this run's model of it is not the one its record lists")
    for job, why in again.items():
        log(f"re-rendering {job.split} {job.image_id:06d}: {why}")
        os.remove(record_path(out_dir, job.split, job.image_id))  # first: a killed repair leaves it to render
    return sum(job not in again for job in state.keep)


def check_resumed(out_dir: str) -> None:
    """Refuse (ConfigError, exit 2) a resumed dataset that ``pipeline.check`` fails, naming what fails.

    Every finished image was verified and repaired before rendering; what still fails here
    (a file outside this run's images, a damaged image of another shard) re-rendering this
    run's images cannot fix.
    """
    report = check_dataset(out_dir)
    if not report.ok:
        vs = report.all_violations
        more = f"; and {len(vs) - 3} more" if len(vs) > 3 else ""
        raise ConfigError(f"{out_dir}: the resumed dataset fails pipeline.check ({'; '.join(vs[:3])}{more}), which "
                          f"re-rendering this run's images cannot fix; python -m pipeline.check {out_dir} lists "
                          f"every violation")


def generate_dataset(cfg: SceneConfig, out_dir: str, jobs: list | None = None, log=print,
                     amodal_method: str | None = None, header: str | None = None,
                     reuse_settled: bool = True) -> dict:
    """Render every missing image of ``jobs`` (default: the whole plan) and rebuild the split files.

    Finished images (their record exists) are verified against the sha256 their records
    list and kept, repaired or rendered again (:func:`repair_finished`), so rerunning a killed
    or damaged run resumes it; a resumed dataset must then pass ``pipeline.check``
    (:func:`check_resumed`). The folder is held for this process the whole time (a second run is
    refused, naming this one), and everything that can be refused (the folder, the
    inputs, the object models) is checked before anything is written.
    ``header`` is logged once the folder is held and accepted, so a refused run never announces itself.
    With an occlusion target, the kept candidate's photoreal render starts from the state its
    judging settled it in; ``reuse_settled=False`` simulates it again instead (the same
    files, slower: the tests compare the two).
    Returns {split: (images, instances)} of the split files.
    """
    import bpy

    jobs = plan_images(cfg) if jobs is None else jobs
    libraries = load_libraries(cfg)  # bad meshes are bad input: refused before the folder is touched
    check_libraries(cfg, libraries, jobs)
    chooser = None
    if cfg.occlusion.target:  # calibrated, or refused (exit 2), before the folder is touched
        from .occlusion_run import Chooser

        chooser = Chooser(cfg, libraries, out_dir, bpy.context.scene, log)
    with hold_folder(out_dir):
        info = prepare_output(cfg, out_dir, renderer_fingerprint(), log=log)
        if header:
            log(header)
        writer.remove_stray_temporaries(out_dir)
        resumed = any(record_ids(out_dir, split) for split in SPLITS)  # this run's images or another shard's
        recorded = jobs if chooser is None or not resumed else chooser.recorded_jobs(out_dir, jobs)
        kept = repair_finished(cfg, libraries, out_dir, recorded, log) if resumed else 0
        todo = [j for j in jobs if not os.path.exists(record_path(out_dir, j.split, j.image_id))]
        if resumed:
            log(f"resuming: {kept} of {len(jobs)} images already done")
        scene = bpy.context.scene
        t0 = time.perf_counter()
        n = reused = 0
        if chooser is not None:
            chooser.save(out_dir)
        drops = ((d, None) for d in group_drops(todo)) if chooser is None else chooser.chosen_drops(jobs, todo)
        for drop, settled in drops:
            t = time.perf_counter()
            settled = settled if reuse_settled else None
            reused += settled is not None
            for job, result in zip(drop, render_drop(cfg, libraries, drop, scene, amodal_method, settled)):
                so_far = chooser.note(result) if chooser is not None else None
                write_image(out_dir, result, cfg.output.depth_scale_mm)
                n += 1
                dt, elapsed = time.perf_counter() - t, time.perf_counter() - t0
                t = time.perf_counter()
                sec = result.seconds
                eta = elapsed / n * (len(todo) - n)
                view = f" (view {job.view + 1} of drop {job.drop})" if cfg.camera.views_per_scene > 1 else ""
                log(f"[{n}/{len(todo)}] {job.split} image {job.image_id:06d}{view}: "
                    f"{len(result.record['annotations'])} objects"
                    f" ({len(result.removed)} left the bin, {result.record['image']['removed_sunk']} removed for "
                    f"sinking in), {result.settle_frames} physics frames"
                    f"{'' if result.record['image']['settled'] else ' (frame limit reached before they settled)'};"
                    f" {dt:.1f} s/image (physics {sec['physics']:.1f}, render {sec['photoreal']:.1f},"
                    + (f" sensor {sec['sensor']:.1f}," if result.passes.sensor_depth is not None else "")
                    + f" masks {sec['amodal']:.1f}), ETA {_fmt(eta)}")
                if so_far:
                    log(so_far)
        counts = writer.write_split_files(out_dir, info)
        if resumed:
            check_resumed(out_dir)
    for split, (ni, na) in counts.items():
        log(f"{split}: {ni} images, {na} instances -> {os.path.join(out_dir, 'annotations', split + '.json')}")
    if chooser is not None:
        chooser.report(out_dir, whole=len(jobs) == len(plan_images(cfg)), reused=reused)
    return counts
