"""Render a dataset: the one code path behind the command line and the add-on.

preset -> config -> scene spec (core) -> Blender scene and passes (blender layer)
-> masks and annotation records (core) -> files (core writer).
"""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import dataclass

import numpy as np

from .core import writer
from .core.annotations import ObjectFacts, build_annotations, build_image_record
from .core.assets import build_library
from .core.config import ConfigError, SceneConfig, config_from_dict, config_to_dict, dump_toml
from .core.geometry import intrinsics, project, world_to_camera
from .core.masks import derive_masks
from .core.plan import ImageJob, plan_images
from .core.sampling import sample_scene

__all__ = ["ImageResult", "prepare_output", "load_libraries", "build_and_drop", "render_scene", "write_image",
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
    libs = {s: build_library(cfg.objects, cfg.output.seed, s) for s in writer.SPLITS}
    shared = {a.name for a in libs["train"]} & {a.name for a in libs["val"]}
    if shared:  # build_library draws disjoint seeds per split; this guards that promise
        raise RuntimeError(f"object models in both splits: {sorted(shared)}")
    return libs


def prepare_output(cfg: SceneConfig, out_dir: str) -> dict:
    """Create or reopen a dataset folder; refuse one made from another preset or seed.

    The image counts may differ as long as no image already there changes its id: image
    ids run through train then val, so a new train count renumbers the val images.
    Returns the dataset ``info`` dict.
    """
    path = os.path.join(out_dir, "config.toml")
    mine = config_to_dict(cfg)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ConfigError(f"{out_dir}: is a file, not a dataset folder")
    if os.path.isdir(out_dir) and not os.path.exists(path):
        # Temporaries of a killed first run and a farm's shards/ folder are a dataset in the making.
        others = [f for f in os.listdir(out_dir) if not f.startswith(writer.TMP_PREFIX) and f != "shards"]
        if others:
            raise ConfigError(f"{out_dir}: is not empty and holds no Amodal Studio dataset "
                              f"(no config.toml; found {', '.join(sorted(others)[:3])}); use a new --out folder")
    if os.path.exists(path):
        import tomllib

        with open(path, "rb") as fh:
            theirs = tomllib.load(fh)
        created = theirs.pop("created", "")
        old_cfg = config_from_dict(theirs, source=path)
        theirs = config_to_dict(old_cfg)
        for d in (theirs, mine):
            d["output"] = {k: v for k, v in d["output"].items() if k not in ("num_train", "num_val")}
        if theirs != mine:
            diff = [f"{s}.{k} = {_toml(theirs.get(s, {}).get(k))} there, {_toml(mine[s][k])} here"
                    for s in mine for k in mine[s] if theirs.get(s, {}).get(k) != mine[s][k]]
            more = f"; and {len(diff) - 4} more" if len(diff) > 4 else ""
            raise ConfigError(f"{out_dir}: holds a dataset made with another preset or seed "
                              f"({'; '.join(diff[:4])}{more}); use a new --out folder")
        _check_numbering(out_dir, old_cfg, cfg)
    else:
        created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        os.makedirs(out_dir, exist_ok=True)
    text = dump_toml(cfg, header=f"Resolved preset written by Amodal Studio; seed {cfg.output.seed}.")
    writer.atomic_write(path, (f'created = "{created}"\n' + text).encode())
    return {"description": "Amodal Studio synthetic bin-picking dataset (COCOA-style amodal masks)",
            "version": "1.0", "date_created": created, "seed": cfg.output.seed,
            "contributor": "Amodal Studio", "url": ""}


def _toml(value) -> str:
    return json.dumps(value)  # numbers, strings, booleans and lists read the same as in TOML


def _check_numbering(out_dir: str, old_cfg: SceneConfig, cfg: SceneConfig) -> None:
    """Refuse image counts that would give images already rendered in ``out_dir`` other ids."""
    o, n = old_cfg.output, cfg.output
    if (o.num_train, o.num_val) == (n.num_train, n.num_val):
        return
    old = {(j.split, j.image_id): j.seed for j in plan_images(old_cfg)}
    new = {(j.split, j.image_id): j.seed for j in plan_images(cfg)}
    for split in writer.SPLITS:
        folder = os.path.join(out_dir, "records", split)
        names = sorted(f for f in os.listdir(folder) if f.endswith(".json")) if os.path.isdir(folder) else []
        for name in names:
            key = (split, int(name.split(".")[0]))
            if key not in new or old.get(key) != new[key]:
                raise ConfigError(
                    f"{out_dir}: holds images numbered for {o.num_train} train + {o.num_val} val; "
                    f"{n.num_train} train + {n.num_val} val would renumber its {split} image {key[1]:06d} "
                    f"(val ids follow the train ids); rerun with --num {o.num_train + o.num_val} "
                    f"or use a new --out folder")


def _object_facts(spec, poses: dict, K, R_cw, t_cw, width, height) -> list:
    facts = []
    for o in spec.objects:
        if o.pass_index not in poses:
            continue
        M = poses[o.pass_index]
        R, t = R_cw @ M[:3, :3], R_cw @ M[:3, 3] + t_cw
        v = o.asset.mesh.vertices @ R.T + t
        uv = project(v[v[:, 2] > 1e-6], K)
        truncated = bool((uv[:, 0] < -0.5).any() or (uv[:, 1] < -0.5).any()
                         or (uv[:, 0] > width - 0.5).any() or (uv[:, 1] > height - 0.5).any())
        facts.append(ObjectFacts(pass_index=o.pass_index, asset=o.asset.name, family=o.asset.family,
                                 mesh_file=f"meshes/{o.asset.name}.ply", material=o.material.kind,
                                 R_cam=R, t_cam=t, truncated=truncated, category_id=o.asset.category_id,
                                 category=o.asset.category, bop_obj_id=o.asset.bop_obj_id, scale=o.asset.scale))
    return facts


def build_and_drop(cfg: SceneConfig, libraries: dict, job: ImageJob, scene=None):
    """Sample one image's scene, build it in ``scene`` and let the objects settle.

    Returns (SceneSpec, BuiltScene, SettleResult); the add-on's Build Scene stops here.
    """
    from .blender.physics import simulate_drop
    from .blender.scene import build_scene

    spec = sample_scene(cfg, libraries[job.split], job.image_id, job.split, job.seed)
    built = build_scene(spec, scene)
    return spec, built, simulate_drop(built, spec, cfg.physics)


def render_scene(cfg: SceneConfig, libraries: dict, job: ImageJob, scene=None,
                 amodal_method: str | None = None) -> ImageResult:
    """Build, drop, render and annotate one scene in ``scene`` (the current one if None)."""
    from .blender.passes import RenderPasses, render_amodal, render_photoreal
    from .blender.scene import object_poses

    t0 = time.perf_counter()
    spec, built, settle = build_and_drop(cfg, libraries, job, scene)
    t1 = time.perf_counter()
    rgb, ids, depth = render_photoreal(built, cfg.render)
    t2 = time.perf_counter()
    keys, amodal = render_amodal(built, cfg.render, amodal_method)
    seconds = {"physics": t1 - t0, "photoreal": t2 - t1, "amodal": time.perf_counter() - t2}
    poses = object_poses(built)
    passes = RenderPasses(rgb=rgb, instance_ids=ids, depth=depth, amodal_masks=amodal, pass_indices=keys)

    cam = spec.camera
    K = intrinsics(cam.focal_mm, cam.sensor_width_mm, cam.width, cam.height)
    R_cw, t_cw = world_to_camera(np.asarray(cam.R_world_from_cam), np.asarray(cam.position))
    facts = _object_facts(spec, poses, K, R_cw, t_cw, cam.width, cam.height)
    by_index = {f.pass_index: f for f in facts}
    masks = derive_masks(ids, amodal, keys)
    anns = build_annotations(job.image_id, ids, masks, [by_index[k] for k in keys], cfg.objects.min_visible_px)
    paths = writer.image_paths(job.split, job.image_id)
    image = build_image_record(job.image_id, job.split, paths["rgb"], cam.width, cam.height, K,
                               np.asarray(cam.R_world_from_cam), np.asarray(cam.position), paths["depth"],
                               cfg.output.depth_scale_mm, job.seed, anns)
    image["settle_frames"] = settle.frames
    image["removed_outside_bin"] = len(settle.removed)
    image["removed_sunk"] = len(settle.sunk)
    return ImageResult(spec=spec, passes=passes, poses=poses, record={"image": image, "annotations": anns},
                       removed=settle.removed, settle_frames=settle.frames, seconds=seconds)


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def write_image(out_dir: str, result: ImageResult, depth_scale_mm: float) -> None:
    """Write the meshes, RGB and depth, then the record last (its presence marks the image done)."""
    for o in result.spec.objects:
        mesh_path = os.path.join(out_dir, "meshes", f"{o.asset.name}.ply")
        if o.pass_index in result.poses and not os.path.exists(mesh_path):
            writer.atomic_write(mesh_path, o.asset.mesh.export(file_type="ply"))
    image = result.record["image"]
    writer.atomic_write(os.path.join(out_dir, image["file_name"]), _png_bytes(result.passes.rgb))
    depth_mm = np.where(np.isfinite(result.passes.depth) & (result.passes.depth < 1e9),
                        result.passes.depth * 1000.0 / depth_scale_mm, 0)
    depth = np.clip(np.rint(depth_mm), 0, 65535).astype(np.uint16)
    writer.atomic_write(os.path.join(out_dir, image["depth_file"]), _png_bytes(depth))
    writer.write_json(os.path.join(out_dir, writer.image_paths(image["split"], image["id"])["record"]),
                      result.record)


def _fmt(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def generate_dataset(cfg: SceneConfig, out_dir: str, jobs: list | None = None, log=print,
                     amodal_method: str | None = None) -> dict:
    """Render every missing image of ``jobs`` (default: the whole plan) and rebuild the split files.

    Finished images (their record exists) are skipped, so rerunning a killed command
    resumes it. Returns {split: (images, instances)} of the split files.
    """
    import bpy

    info = prepare_output(cfg, out_dir)
    writer.remove_stray_temporaries(out_dir)
    jobs = plan_images(cfg) if jobs is None else jobs
    todo = [j for j in jobs if not os.path.exists(writer.record_path(out_dir, j.split, j.image_id))]
    if len(todo) < len(jobs):
        log(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} images already done")
    libraries = load_libraries(cfg)
    scene = bpy.context.scene
    t0 = time.perf_counter()
    for n, job in enumerate(todo, 1):
        t = time.perf_counter()
        result = render_scene(cfg, libraries, job, scene, amodal_method)
        write_image(out_dir, result, cfg.output.depth_scale_mm)
        dt, elapsed = time.perf_counter() - t, time.perf_counter() - t0
        sec = result.seconds
        eta = elapsed / n * (len(todo) - n)
        log(f"[{n}/{len(todo)}] {job.split} image {job.image_id:06d}: {len(result.record['annotations'])} objects"
            f" ({len(result.removed)} left the bin, {result.record['image']['removed_sunk']} removed for sinking in),"
            f" {result.settle_frames} physics frames;"
            f" {dt:.1f} s/image (physics {sec['physics']:.1f}, render {sec['photoreal']:.1f},"
            f" masks {sec['amodal']:.1f}), ETA {_fmt(eta)}")
    counts = writer.write_split_files(out_dir, info)
    for split, (ni, na) in counts.items():
        log(f"{split}: {ni} images, {na} instances -> {os.path.join(out_dir, 'annotations', split + '.json')}")
    return counts
