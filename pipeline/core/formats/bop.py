"""BOP scene-wise datasets (bop_toolkit ``docs/bop_datasets_format.md``) from an exported dataset.

The layout BlenderProc's ``write_bop`` gives, read by the BOP toolkit (``bop_toolkit_lib``),
its scripts (``calc_gt_coco.py``, ``eval_bop22_coco.py``, the pose-error scripts) and the pose
estimators built on it::

    camera.json                              fx, fy, cx, cy, width, height, depth_scale
    models/obj_OBJID.ply, models_info.json   one model per mesh file, millimetres
    models_eval/                             the same models, which the error scripts load
    test_targets_bop19.json                  every annotated instance of the test split
    bop_toolkit_dataset_params.txt           the lines that register the dataset in dataset_params.py
    source_map.json                          obj id -> source mesh; scene/image -> source image, annotations
    FOLDER/SCENE/rgb/IMID.jpg|png            FOLDER: train_pbr for train, test for val (``--bop-split``)
                 depth/IMID.png              the uint16 depth: depth_mm = value * depth_scale
                      mask/IMID_GTID.png     full silhouette = the amodal mask, 0 / 255
                      mask_visib/IMID_GTID.png   the visible mask
                      scene_camera.json, scene_gt.json, scene_gt_info.json, scene_gt_coco.json

Decisions, each forced by the format or the data:

- **Split folders** are named as the toolkit's ``dataset_params.get_split_params`` builds
  them, ``{split}`` or ``{split}_{split type}``: our train split goes to ``train_pbr`` (BOP's
  own PBR training sets), val to ``test``, the split its evaluation scripts score. A split
  type must not hold ``_`` or ``-``: result file names are parsed on them.
- **RGB** is JPEG (quality 95, as BlenderProc writes BOP's PBR sets) in ``*_pbr`` folders and
  PNG elsewhere, because ``dataset_params`` expects ``.jpg`` exactly when the split type is
  ``pbr``; ``--bop-rgb png`` keeps the rendered PNG bytes everywhere (then set ``rgb_ext``).
- **test_targets_bop19.json** lists, per test image and object id, how many instances are
  annotated (``inst_count``): every instance, as with the toolkit's ``--use_all_gt``.

- **Scenes**: each split's images, in image-id order, fill scenes of ``SCENE_SIZE`` (1000)
  images, ``im_id`` 0..999 inside a scene, as BlenderProc writes PBR chunks. BOP scenes of PBR
  data are chunks, not static scenes: every image carries its own ``cam_R_w2c`` /
  ``cam_t_w2c``, so images of one drop rendered from several views stay correct wherever the
  chunk boundary falls (they are consecutive ids, so they share a scene but at a boundary).
- **Models**: one ``obj_id`` per distinct mesh file of the converted splits, in split order
  (train, then val) and then by file name, or the source's own BOP ids when every model came
  one-to-one from a BOP model folder. A scaled instance (``scale`` != 1) is rendered from its
  own, already scaled mesh file (``assets.scaled_variant``), so each (mesh, scale) pair is its
  own model and every pose stays rigid. Vertices go to millimetres and are re-centred on their
  3D bounding box (BOP's model frame; ``source_map.json`` gives that centre in the source
  mesh's millimetres: ``X_bop = 1000 * X_source - origin_mm``); poses are moved to match.
  Vertex normals are trimesh's angle-weighted ones (as MeshLab's that BOP uses); vertex colours
  and per-vertex texture coordinates are written where the source PLY has them.
- **PLY files** are binary little-endian with only the types and properties that bop_toolkit's
  strict ``inout.load_ply`` reads: ``float`` x y z nx ny nz [texture_u texture_v], ``uchar``
  red green blue, one face property ``list uchar int vertex_indices``, triangles only.
- **models_info.json**: ``diameter`` is the largest distance between two vertices, exact (over
  the convex hull's vertices); ``min_*`` / ``size_*`` the bounding box, all in mm.
- **scene_gt_info.json** follows ``scripts/calc_gt_info.py``: ``px_count_all`` counts the whole
  silhouette, the part beyond the image border included (that part is rasterised from the
  model; inside the image the rendered amodal mask counts), ``bbox_obj`` bounds it (it may
  leave the image) and ``bbox_*`` are ``calc_2d_bbox`` boxes (``w = x_max - x_min``), both
  ``[-1, -1, -1, -1]`` when nothing is visible; ``px_count_valid`` = silhouette pixels with
  depth > 0; ``visib_fract = px_count_visib / px_count_all``.
- **scene_gt_coco.json** follows ``scripts/calc_gt_coco.py``: visible masks as uncompressed
  RLE, ``bbox`` of the full mask (``w = x_max - x_min + 1``, COCO), ``category_id`` = obj id,
  ``ignore`` when ``visib_fract < 0.1``.
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..camera.geometry import rasterize_silhouette, record_distortion
from ..scene.hull import convex_hull
from .convert import BadInput, decoded_instances

__all__ = ["SCENE_SIZE", "DEFAULT_SPLITS", "BOP_RGB_CHOICES", "TARGETS_NAME", "DATASET_PARAMS_NAME", "BopOptions",
           "bop_split_names", "rgb_extension", "scene_and_image", "assign_obj_ids", "read_model", "ply_bytes",
           "model_info", "gt_info", "test_targets", "dataset_params_lines", "write_bop"]

SCENE_SIZE = 1000
_BRUTE_FORCE_VERTICES = 4000  # up to this many vertices the diameter compares every pair directly
DEFAULT_SPLITS = {"train": "train_pbr", "val": "test"}
BOP_RGB_CHOICES = ("auto", "jpg", "png")
TARGETS_NAME = "test_targets_bop19.json"
DATASET_PARAMS_NAME = "bop_toolkit_dataset_params.txt"
JPEG_QUALITY = 95  # BlenderProc's write_bop default for BOP's PBR sets
_SPLIT_NAME = re.compile(r"(train|val|test)(_[a-z0-9]+)?")


@dataclass(frozen=True)
class BopOptions:
    """How ``write_bop`` names and fills the folder.

    Attributes:
        splits: {our split: BOP split folder}.
        rgb: one of ``BOP_RGB_CHOICES``.
        depth: ``ideal`` (``depth_file``) or ``sensor`` (``depth_sensor_file``).
        name: the dataset name (the folder's name under the toolkit's ``BOP_PATH``).
    """

    splits: dict = field(default_factory=lambda: dict(DEFAULT_SPLITS))
    rgb: str = "auto"
    depth: str = "ideal"
    name: str = "amodalstudio"


def bop_split_names(given: dict | None) -> dict:
    """{our split: BOP split folder}: ``DEFAULT_SPLITS`` updated with ``given``, checked.

    Raises:
        BadInput: naming ``--bop-split`` for a folder name the toolkit cannot parse or two splits in one folder.
    """
    names = dict(DEFAULT_SPLITS, **(given or {}))
    for ours, folder in names.items():
        if not _SPLIT_NAME.fullmatch(folder):
            raise BadInput(f"--bop-split {ours}={folder}: a BOP split folder is train, val or test, optionally "
                           f"followed by _ and a split type of lower-case letters and digits (e.g. train_pbr)")
    clash = [f for f in set(names.values()) if list(names.values()).count(f) > 1]
    if clash:
        raise BadInput(f"--bop-split: two splits would share the folder {clash[0]}")
    return names


def rgb_extension(folder: str, rgb: str) -> str:
    """``.jpg`` or ``.png`` for the RGB images of a split folder (module docstring)."""
    if rgb == "auto":
        return ".jpg" if folder.endswith("_pbr") else ".png"
    return "." + rgb


def scene_and_image(rank: int) -> tuple[int, int]:
    """(scene id, im id) of the ``rank``-th image (0-based, image-id order) of a split."""
    return rank // SCENE_SIZE, rank % SCENE_SIZE


def assign_obj_ids(view, splits) -> dict:
    """{mesh_file: (obj_id, split, first annotation using it)} over the converted splits (module docstring)."""
    found = {}
    for split in splits:
        for a in view.annotations(split):
            if not isinstance(a.get("mesh_file"), str):
                raise BadInput(f"{split} annotation {a.get('id')} has no mesh_file; run python -m pipeline.check")
            found.setdefault(a["mesh_file"], (split, a))
    own = [found[m][1].get("bop_obj_id") for m in found]
    if own and all(type(i) is int and i > 0 for i in own) and len(set(own)) == len(own):
        return {m: (found[m][1]["bop_obj_id"], *found[m]) for m in found}
    order = sorted(found, key=lambda m: (list(splits).index(found[m][0]), m))
    return {m: (k + 1, *found[m]) for k, m in enumerate(order)}


def read_model(path: str) -> dict:
    """A source mesh file as arrays: ``vertices`` (V, 3) m, ``faces`` (F, 3), ``normals``, and
    ``colors`` (V, 3) uint8 / ``uv`` (V, 2) where the file has them.

    Raises:
        BadInput: the file is missing, unreadable or has no triangles.
    """
    import trimesh

    if not os.path.isfile(path):
        raise BadInput(f"mesh {path} is missing; run python -m pipeline.check")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for a damaged file
        raise BadInput(f"mesh {path} cannot be read ({exc})") from None
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
        raise BadInput(f"mesh {path} has no triangles")
    model = {"vertices": np.asarray(mesh.vertices, np.float64), "faces": faces,
             "normals": np.asarray(mesh.vertex_normals, np.float64)}
    visual = getattr(mesh, "visual", None)
    if getattr(visual, "kind", None) == "vertex":
        model["colors"] = np.asarray(visual.vertex_colors, np.uint8)[:, :3]
    uv = getattr(visual, "uv", None)
    if uv is not None and np.shape(uv) == (len(model["vertices"]), 2):
        model["uv"] = np.asarray(uv, np.float64)
    return model


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, colors=None, uv=None,
              comments=()) -> bytes:
    """A binary little-endian PLY that bop_toolkit's ``inout.load_ply`` reads (module docstring)."""
    fields = [("x", "<f4", "float"), ("y", "<f4", "float"), ("z", "<f4", "float"),
              ("nx", "<f4", "float"), ("ny", "<f4", "float"), ("nz", "<f4", "float")]
    columns = [vertices[:, 0], vertices[:, 1], vertices[:, 2], normals[:, 0], normals[:, 1], normals[:, 2]]
    if colors is not None:
        fields += [("red", "u1", "uchar"), ("green", "u1", "uchar"), ("blue", "u1", "uchar")]
        columns += [colors[:, 0], colors[:, 1], colors[:, 2]]
    if uv is not None:
        fields += [("texture_u", "<f4", "float"), ("texture_v", "<f4", "float")]
        columns += [uv[:, 0], uv[:, 1]]
    vert = np.zeros(len(vertices), dtype=[(n, t) for n, t, _ in fields])
    for (name, _, _), col in zip(fields, columns):
        vert[name] = col
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, faces
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(vertices)}", *(f"property {ply} {n}" for n, _, ply in fields),
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def model_info(vertices_mm: np.ndarray) -> dict:
    """``models_info.json`` entry: exact ``diameter`` (largest vertex distance) and the bounding box, mm."""
    v = np.asarray(vertices_mm, np.float64)
    pts = v
    if len(v) > _BRUTE_FORCE_VERTICES:  # the farthest pair are hull vertices
        try:
            pts = convex_hull(v)[0]
        except ValueError:  # flat or degenerate: every vertex stays a candidate
            pass
    diameter = 0.0
    for start in range(0, len(pts), 1024):
        d = ((pts[start:start + 1024, None, :] - pts[None, :, :]) ** 2).sum(-1)
        diameter = max(diameter, float(d.max()))
    lo, hi = v.min(0), v.max(0)
    return {"diameter": float(np.sqrt(diameter)), "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}


def _bbox_2d(xs, ys) -> list[int]:
    """bop_toolkit ``misc.calc_2d_bbox``: ``[x_min, y_min, x_max - x_min, y_max - y_min]``."""
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _outside_silhouette(model_mm: dict, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray, h: int, w: int):
    """Pixel (xs, ys) of the silhouette beyond the image border, rasterised on a canvas 3x the image."""
    cam = model_mm["vertices"] @ R.T + t_mm
    K_big = np.array(K, float)
    K_big[0, 2] += w
    K_big[1, 2] += h
    big = rasterize_silhouette(cam, model_mm["faces"], K_big, 3 * h, 3 * w)
    big[h:2 * h, w:2 * w] = False
    ys, xs = np.nonzero(big)
    return xs - w, ys - h


def gt_info(amodal: np.ndarray, visible: np.ndarray, depth: np.ndarray, outside=None) -> dict:
    """One ``scene_gt_info.json`` entry (module docstring).

    Args:
        amodal, visible: (H, W) bool masks inside the image.
        depth: (H, W) depth image (0 = no measurement).
        outside: (xs, ys) of silhouette pixels beyond the image border, or None.
    """
    ys, xs = np.nonzero(amodal)
    if outside is not None and len(outside[0]):
        xs, ys = np.concatenate([xs, outside[0]]), np.concatenate([ys, outside[1]])
    px_all, px_visib = int(len(xs)), int(visible.sum())
    vys, vxs = np.nonzero(visible)
    return {"bbox_obj": _bbox_2d(xs, ys) if px_visib else [-1, -1, -1, -1],
            "bbox_visib": _bbox_2d(vxs, vys) if px_visib else [-1, -1, -1, -1],
            "px_count_all": px_all, "px_count_valid": int(np.count_nonzero(depth[amodal] > 0)),
            "px_count_visib": px_visib, "visib_fract": float(px_visib / px_all) if px_all else 0.0}


def _png(mask: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(mask.astype(np.uint8) * 255, mode="L").save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def _read_depth(path: str, h: int, w: int) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            depth = np.array(im)
    except (OSError, ValueError) as exc:
        raise BadInput(f"depth image {path} cannot be read ({exc}); run python -m pipeline.check") from None
    if depth.shape != (h, w) or depth.dtype != np.uint16:
        raise BadInput(f"depth image {path} is {depth.dtype} {depth.shape}, not uint16 ({h}, {w}); "
                       f"run python -m pipeline.check")
    return depth


def _uncompressed_rle(mask: np.ndarray) -> dict:
    """COCO RLE with list counts (column-major runs, zeros first), as bop_toolkit's ``binary_mask_to_rle``."""
    flat = mask.ravel(order="F").astype(np.int8)
    edges = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
    counts = np.diff(edges).tolist()
    return {"counts": ([0] + counts) if flat.size and flat[0] else counts, "size": [int(mask.shape[0]), int(mask.shape[1])]}


def _coco_bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def _flat(m) -> list[float]:
    return [float(v) for v in np.asarray(m, float).reshape(-1)]


def _pose(a: dict):
    pose = a.get("pose") if isinstance(a.get("pose"), dict) else {}
    R, t = np.asarray(pose.get("R_cam"), float), np.asarray(pose.get("t_cam"), float)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise BadInput(f"annotation {a.get('id')} has no usable pose (R_cam 3x3, t_cam 3); run python -m pipeline.check")
    return R, t


def write_models(root: str, objs: dict, out, log=None) -> dict:
    """Write ``models/`` and ``models_eval/`` and return {mesh_file: BOP-frame model (mm) with ``obj_id`` and ``origin_mm``}.

    ``models_eval/`` holds the same meshes: the pose-error scripts load it (``model_type="eval"``);
    BOP's own sets resample their scans there, ours are the meshes that were rendered.
    """
    models, infos = {}, {}
    for mesh_file, (obj_id, split, a) in sorted(objs.items(), key=lambda kv: kv[1][0]):
        src = read_model(os.path.join(root, mesh_file))
        mm = src["vertices"] * 1000.0
        origin = (mm.min(0) + mm.max(0)) / 2.0
        verts = (mm - origin).astype(np.float32)
        normals = src["normals"] / np.maximum(np.linalg.norm(src["normals"], axis=1, keepdims=True), 1e-12)
        ply = ply_bytes(verts, src["faces"], normals, src.get("colors"), src.get("uv"),
                        comments=(f"{mesh_file} in millimetres, origin at its bounding-box centre",))
        for folder in ("models", "models_eval"):
            out.write(f"{folder}/obj_{obj_id:06d}.ply", ply)
        infos[str(obj_id)] = model_info(verts)
        models[mesh_file] = {"obj_id": obj_id, "origin_mm": origin, "vertices": verts.astype(np.float64),
                             "faces": src["faces"], "split": split, "annotation": a}
    for folder in ("models", "models_eval"):
        out.write(f"{folder}/models_info.json", infos)
    if log:
        log(f"models: {len(models)} meshes -> models/ and models_eval/ obj_*.ply, models_info.json")
    return models


def test_targets(scene_gt: dict) -> list[dict]:
    """``test_targets_bop19.json`` entries: per image and object id, how many instances are annotated.

    Args:
        scene_gt: {scene id: {im id: [{"obj_id": ...}, ...]}}.
    """
    out = []
    for scene_id in sorted(scene_gt):
        for im_id in sorted(scene_gt[scene_id]):
            counts = {}
            for gt in scene_gt[scene_id][im_id]:
                counts[gt["obj_id"]] = counts.get(gt["obj_id"], 0) + 1
            out += [{"im_id": im_id, "inst_count": n, "obj_id": obj_id, "scene_id": scene_id}
                    for obj_id, n in sorted(counts.items())]
    return out


def dataset_params_lines(name: str, obj_ids: list[int], scenes: dict, size: tuple[int, int]) -> str:
    """The text of ``DATASET_PARAMS_NAME``: what to add to bop_toolkit's ``bop_toolkit_lib/dataset_params.py``.

    Args:
        name: the dataset name (its folder under ``BOP_PATH``).
        obj_ids: every object id.
        scenes: {BOP split (the part before ``_``): [scene ids]}.
        size: (width, height) px.
    """
    split_scenes = ", ".join(f'"{k}": {v!r}' for k, v in sorted(scenes.items()))
    return "\n".join([
        f"# Register the dataset {name!r} in bop_toolkit_lib/dataset_params.py (bop_toolkit commit cea62d6).",
        f"# Put this folder at $BOP_PATH/{name}.",
        "# 1. get_model_params: one entry in the obj_ids dict, one in the symmetric_obj_ids dict",
        "#    (no symmetries are known for these meshes: give their ids there to score them with ADI):",
        f'        "{name}": {obj_ids!r},',
        f'        "{name}": [],',
        "# 2. get_split_params: a branch before the final `else: raise ValueError(\"Unknown BOP dataset\")`",
        "#    (for a *_pbr split the toolkit replaces scene_ids by range(50) after this branch):",
        f'    elif dataset_name == "{name}":',
        f"        p[\"scene_ids\"] = {{{split_scenes}}}[split]",
        f"        p[\"im_size\"] = ({size[0]}, {size[1]})",
        "",
    ])


def write_bop(view, splits, out, options: BopOptions | None = None, log=None, warnings=None) -> None:
    """Write the BOP dataset of ``splits`` into ``out`` (module docstring).

    Args:
        view: the loaded dataset (``dataset.load_dataset``).
        splits: our split names to convert.
        out: the folder being built: ``place(src, rel)`` for images, ``write(rel, content, listed=True)``.
        options: split folders, RGB format, depth source, dataset name (default ``BopOptions()``).
        warnings: a list that gets what a user of the toolkit should know.

    Raises:
        BadInput: a missing file, a mask, depth image or mesh that does not decode, a missing pose.
    """
    options = options or BopOptions()
    root = view.root
    for s in splits:
        lensed = [im.get("id") for im in view.images(s) if record_distortion(im) is not None]
        if lensed:
            # BOP's camera has no distortion field and the toolkit renders pinhole models:
            # its masks and pose errors would disagree with these pixels at every edge.
            raise BadInput(f"{s} image {lensed[0]} (and {len(lensed) - 1} more) carries lens distortion "
                           f"(distortion_applied with dist_coeffs); BOP has no distortion field: render the "
                           f"dataset with camera.distortion = \"undistorted\" for --to bop")
    objs = assign_obj_ids(view, splits)
    models = write_models(root, objs, out, log)
    first = next(im for s in splits for im in view.images(s))
    K0 = np.asarray(first["K"], float)
    out.write("camera.json", {"cx": float(K0[0, 2]), "cy": float(K0[1, 2]), "depth_scale": float(first["depth_scale_mm"]),
                              "fx": float(K0[0, 0]), "fy": float(K0[1, 1]), "height": int(first["height"]),
                              "width": int(first["width"])})
    source = {"converted_from": os.path.abspath(root), "scene_size": SCENE_SIZE, "depth": options.depth,
              "splits": {s: options.splits[s] for s in splits},
              "models": {str(m["obj_id"]): {"mesh_file": f, "asset": m["annotation"].get("asset"),
                                            "family": m["annotation"].get("family"),
                                            "category": m["annotation"].get("category"),
                                            "category_id": m["annotation"].get("category_id"),
                                            "scale": m["annotation"].get("scale", 1.0), "split": m["split"],
                                            "origin_mm": _flat(m["origin_mm"])}
                         for f, m in sorted(models.items(), key=lambda kv: kv[1]["obj_id"])},
              "scenes": {}}
    categories = [{"id": m["obj_id"], "name": str(m["obj_id"]), "supercategory": options.name}
                  for m in sorted(models.values(), key=lambda m: m["obj_id"])]
    scene_ids, test_gt = {}, None
    for split in splits:
        folder = options.splits[split]
        ext = rgb_extension(folder, options.rgb)
        scene, n_images, n_gt, split_gt = None, 0, 0, {}
        for rank, (im, rows) in enumerate(decoded_instances(view, split)):
            scene_id, im_id = scene_and_image(rank)
            if scene is None or scene["id"] != scene_id:
                if scene is not None:
                    _write_scene(folder, scene, categories, source, out)
                scene = {"id": scene_id, "camera": {}, "gt": {}, "info": {}, "coco_images": [], "coco_anns": [],
                         "source": {}}
                split_gt[scene_id] = {}
            split_gt[scene_id][im_id] = _write_image(root, folder, ext, options.depth, scene_id, im_id, im, rows,
                                                     models, scene, out)
            n_images, n_gt = n_images + 1, n_gt + len(rows)
        if scene is not None:
            _write_scene(folder, scene, categories, source, out)
        scene_ids[folder.split("_")[0]] = sorted(split_gt)
        if folder == "test":
            test_gt = split_gt
        if log:
            log(f"{split}: {n_images} images, {n_gt} annotations -> {folder}/ ({len(split_gt)} scene"
                f"{'s' if len(split_gt) != 1 else ''}, RGB {ext[1:].upper()})")
    if test_gt is not None:
        out.write(TARGETS_NAME, test_targets(test_gt))
    elif warnings is not None:
        warnings.append(f"no split was written to test/, so there is no {TARGETS_NAME}: bop_toolkit's "
                        f"calc_gt_coco.py and evaluation scripts open it (--bop-split val=test)")
    if warnings is not None and not re.fullmatch(r"[a-z0-9]+", options.name):
        warnings.append(f"dataset name {options.name!r} (the folder's name): bop_toolkit parses result file names "
                        f"on '_' and '-'; rename the folder to lower-case letters and digits for its scripts")
    out.write(DATASET_PARAMS_NAME, dataset_params_lines(options.name, sorted(m["obj_id"] for m in models.values()),
                                                        scene_ids, (int(first["width"]), int(first["height"]))))
    out.write("source_map.json", source)


def _write_scene(split_folder, scene, categories, source, out) -> None:
    folder = f"{split_folder}/{scene['id']:06d}"
    out.write(f"{folder}/scene_camera.json", scene["camera"])
    out.write(f"{folder}/scene_gt.json", scene["gt"])
    out.write(f"{folder}/scene_gt_info.json", scene["info"])
    out.write(f"{folder}/scene_gt_coco.json",
              {"info": {"description": f"Amodal Studio {folder}", "version": "1.0"}, "licenses": [],
               "categories": categories, "images": scene["coco_images"], "annotations": scene["coco_anns"]})
    source["scenes"][folder] = scene["source"]


def _jpeg(path: str) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    with Image.open(path) as im:
        im.convert("RGB").save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def _write_image(root, split_folder, ext, depth_source, scene_id, im_id, im, rows, models, scene, out) -> list:
    """Write one image's files and scene entries; returns its scene_gt list."""
    h, w = int(im["height"]), int(im["width"])
    folder = f"{split_folder}/{scene_id:06d}"
    K = np.asarray(im.get("K"), float)
    Rwc, pos = np.asarray(im.get("cam_R_world_from_cam"), float), np.asarray(im.get("cam_position"), float)
    if K.shape != (3, 3) or Rwc.shape != (3, 3) or pos.shape != (3,):
        raise BadInput(f"{split_folder} image {im.get('id')}: K, cam_R_world_from_cam or cam_position is missing; "
                       f"run python -m pipeline.check")
    depth_key = "depth_sensor_file" if depth_source == "sensor" else "depth_file"
    for key in ("file_name", depth_key):
        src = os.path.join(root, str(im.get(key)))
        if not os.path.isfile(src):
            raise BadInput(f"{split_folder} image {im.get('id')}: {src} is missing; run python -m pipeline.check")
    rgb_src = os.path.join(root, im["file_name"])
    if ext == ".jpg":
        out.write_image(f"{folder}/rgb/{im_id:06d}.jpg", _jpeg(rgb_src))
    else:
        out.place(rgb_src, f"{folder}/rgb/{im_id:06d}.png")
    out.place(os.path.join(root, im[depth_key]), f"{folder}/depth/{im_id:06d}.png")
    depth = _read_depth(os.path.join(root, im[depth_key]), h, w)
    R_w2c = Rwc.T
    scene["camera"][str(im_id)] = {"cam_K": _flat(K), "depth_scale": float(im["depth_scale_mm"]),
                                   "cam_R_w2c": _flat(R_w2c), "cam_t_w2c": _flat(-R_w2c @ pos * 1000.0)}
    gts, infos = [], []
    scene["coco_images"].append({"id": im_id, "file_name": f"rgb/{im_id:06d}{ext}", "width": w, "height": h})
    for gt_id, (a, amodal, visible) in enumerate(rows):
        model = models[a["mesh_file"]]
        R, t = _pose(a)
        t_mm = t * 1000.0 + R @ model["origin_mm"]
        gts.append({"obj_id": model["obj_id"], "cam_R_m2c": _flat(R), "cam_t_m2c": _flat(t_mm)})
        outside = _outside_silhouette(model, R, t_mm, K, h, w) if a.get("truncated") else None
        info = gt_info(amodal, visible, depth, outside)
        infos.append(info)
        out.write(f"{folder}/mask/{im_id:06d}_{gt_id:06d}.png", _png(amodal), listed=False)
        out.write(f"{folder}/mask_visib/{im_id:06d}_{gt_id:06d}.png", _png(visible), listed=False)
        if visible.any():
            scene["coco_anns"].append({"id": len(scene["coco_anns"]) + 1, "image_id": im_id,
                                       "category_id": model["obj_id"], "iscrowd": 0, "area": int(visible.sum()),
                                       "bbox": _coco_bbox(amodal), "segmentation": _uncompressed_rle(visible),
                                       "width": w, "height": h, "ignore": bool(info["visib_fract"] < 0.1)})
    scene["gt"][str(im_id)] = gts
    scene["info"][str(im_id)] = infos
    scene["source"][str(im_id)] = {"image_id": im["id"], "file_name": im["file_name"],
                                   "annotation_ids": [a["id"] for a, _, _ in rows]}
    return gts
