"""--to bop, --to yolo-seg and a moved --to c2f-cocoa folder, checked against what their readers do.

The expectations are written down from the readers' own documentation and code, not imported
from the converter:

- BOP: thodan/bop_toolkit ``docs/bop_datasets_format.md`` (files, fields, units, 6-digit
  names, ``IMID_GTID`` masks), ``bop_toolkit_lib/inout.py`` (``load_ply``'s header rules,
  ``load_scene_gt`` / ``load_scene_camera`` reshape the flat lists row-major),
  ``scripts/calc_gt_info.py`` (``px_count_*``, ``visib_fract``, ``misc.calc_2d_bbox`` boxes).
- Ultralytics: ``docs/en/datasets/segment/index.md`` (``<class> <x1> <y1> ...`` normalised,
  one object per line, labels beside images with ``images`` -> ``labels``), ``data.yaml`` keys
  read by ``ultralytics/data/utils.py`` ``check_det_dataset``.
- C2F-Seg (amazon-science/c2f-seg at 817d656) ``data/dataloader_COCOA.py``: ``COCOA_Fusion_dataset``
  resolves a three-field line ``<dataset>,<image id>,<index>`` to
  ``root_path/{train,val}2014/COCO_{train,val}2014_<12-digit id>.jpg`` (PIL) and
  ``fusion[f"{dataset}_{image id}"][index]``; ``COCOA_VQ_dataset`` hands the path of a
  ``<index>,<path>`` line to ``cv2.imread`` as it is.
"""

import json
import os
import pickle
import re
import shutil
import struct
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image
from pycocotools import mask as mask_utils

from pipeline.core.annotation.rle import decode_rle, polygons_to_rle
from pipeline.core.camera.geometry import rasterize_silhouette
from pipeline.core.formats.convert import mask_to_polygons
from pipeline.core.formats.convert_targets import BadInput, convert_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIX = re.compile(r"^\d{6}$")


def source(root, split):
    with open(os.path.join(root, "annotations", f"{split}.json")) as fh:
        data = json.load(fh)
    anns = {a["id"]: a for a in data["annotations"]}
    return {im["id"]: im for im in data["images"]}, anns


def read_ply_strict(path):
    """A PLY reader with bop_toolkit ``inout.load_ply``'s rules, refusing what it would misread.

    load_ply knows the types float, double, int, uint and uchar only (binary: native order,
    so little-endian here), reads vertex x y z [nx ny nz] [red green blue] [texture_u
    texture_v], and in the face element only list properties ``vertex_indices`` /
    ``vertex_index`` (and ``texcoord``) of triangles; the vertex element must come first.
    """
    sizes = {"float": ("<f", 4), "double": ("<d", 8), "int": ("<i", 4), "uint": ("<I", 4), "uchar": ("<B", 1)}
    with open(path, "rb") as fh:
        assert fh.readline() == b"ply\n"
        elements, binary = [], None
        while True:
            line = fh.readline().decode("ascii").rstrip("\n")
            words = line.split()
            if line == "end_header":
                break
            if words[0] == "format":
                assert words[1] in ("ascii", "binary_little_endian"), line
                binary = words[1] != "ascii"
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property":
                assert elements, "property before any element"
                if words[1] == "list":
                    assert elements[-1][0] == "face" and words[-1] in ("vertex_indices", "vertex_index", "texcoord")
                    assert words[2] in sizes and words[3] in sizes, line
                    elements[-1][2].append(("list", words[2], words[3], words[4]))
                else:
                    assert elements[-1][0] == "vertex", f"load_ply skips non-list face properties: {line}"
                    assert words[1] in sizes, f"load_ply cannot read type {words[1]}"
                    elements[-1][2].append(("scalar", words[1], words[2]))
            else:
                assert words[0] == "comment", line
        assert [e[0] for e in elements[:2]] == ["vertex", "face"], "vertex element first, then faces"
        (_, n_v, v_props), (_, n_f, f_props) = elements[:2]
        names = [p[2] for p in v_props]
        assert names[:3] == ["x", "y", "z"]
        out = {}
        if binary:
            fmt = "<" + "".join(sizes[p[1]][0][1] for p in v_props)
            raw = np.frombuffer(fh.read(struct.calcsize(fmt) * n_v), dtype=np.dtype([(n, sizes[p[1]][0]) for n, p in
                                                                                   zip(names, v_props)]))
            cols = {n: raw[n].astype(float) for n in names}
            faces = []
            for _ in range(n_f):
                (count,) = struct.unpack(sizes[f_props[0][1]][0], fh.read(sizes[f_props[0][1]][1]))
                assert count == 3, "load_ply: only triangular faces"
                faces.append(struct.unpack("<" + sizes[f_props[0][2]][0][1] * 3, fh.read(3 * sizes[f_props[0][2]][1])))
        else:
            rows = [fh.readline().split() for _ in range(n_v)]
            cols = {n: np.array([float(r[k]) for r in rows]) for k, n in enumerate(names)}
            faces = []
            for _ in range(n_f):
                r = fh.readline().split()
                assert r[0] == b"3"
                faces.append(tuple(int(x) for x in r[1:4]))
    out["pts"] = np.stack([cols["x"], cols["y"], cols["z"]], 1)
    if {"nx", "ny", "nz"} <= set(cols):
        out["normals"] = np.stack([cols["nx"], cols["ny"], cols["nz"]], 1)
    if {"red", "green", "blue"} <= set(cols):
        out["colors"] = np.stack([cols["red"], cols["green"], cols["blue"]], 1)
    out["faces"] = np.array(faces, int)
    return out


def png_mask(path):
    im = Image.open(path)
    assert im.mode == "L", f"{path}: 8-bit single channel"
    a = np.array(im)
    assert set(np.unique(a)) <= {0, 255}, f"{path}: 0 / 255"
    return a > 0


def is_rotation(R):
    return np.allclose(R @ R.T, np.eye(3), atol=1e-6) and abs(np.linalg.det(R) - 1) < 1e-6


@pytest.fixture(scope="module")
def bop(quick_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("bop") / "amodal"
    done = convert_dataset(str(quick_dataset), "bop", str(out))
    return out, done


def test_bop_layout_fields_and_units(quick_dataset, bop):
    """Every file and field of the BOP format, 6-digit names, row-major rotations, mm, and the
    models in their poses projecting onto the full-silhouette masks."""
    out, done = bop
    assert set(os.listdir(out)) == {"camera.json", "models", "models_eval", "source_map.json", "train_pbr", "test",
                                    "test_targets_bop19.json", "bop_toolkit_dataset_params.txt",
                                    "amodal_studio_manifest.json"}
    for name in os.listdir(out / "models"):  # the error scripts load models_eval/ (model_type="eval")
        assert (out / "models_eval" / name).read_bytes() == (out / "models" / name).read_bytes()
    assert sorted(os.listdir(out / "models_eval")) == sorted(os.listdir(out / "models"))
    info = json.loads((out / "models" / "models_info.json").read_text())
    mapping = json.loads((out / "source_map.json").read_text())
    assert sorted(os.listdir(out / "models")) == ["models_info.json"] + [f"obj_{int(i):06d}.ply" for i in sorted(info, key=int)]
    models = {}
    for key, entry in info.items():
        assert set(entry) == {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}
        model = models[int(key)] = read_ply_strict(out / "models" / f"obj_{int(key):06d}.ply")
        pts = model["pts"]
        assert np.allclose(pts.min(0), [entry["min_x"], entry["min_y"], entry["min_z"]], atol=1e-4)
        assert np.allclose(np.ptp(pts, 0), [entry["size_x"], entry["size_y"], entry["size_z"]], atol=1e-4)
        far = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1).max())  # brute force, every pair
        assert abs(entry["diameter"] - far) < 1e-3
        assert np.allclose(np.linalg.norm(model["normals"], axis=1), 1, atol=1e-4)
        assert np.allclose(pts.min(0) + pts.max(0), 0, atol=1e-3), "origin at the bounding-box centre"
        src = mapping["models"][key]
        mine = trimesh.load(quick_dataset / src["mesh_file"], process=False)
        assert np.allclose(np.asarray(mine.vertices) * 1000 - src["origin_mm"], pts, atol=1e-3), "mm"
        assert 10 < entry["diameter"] < 1000, "millimetres for bin objects"

    cam = json.loads((out / "camera.json").read_text())
    assert set(cam) == {"cx", "cy", "depth_scale", "fx", "fy", "height", "width"}
    splits = {s: source(quick_dataset, s) for s in ("train", "val")}
    used_by_split = {"train": set(), "val": set()}
    checked = 0
    folders = {"train": ("train_pbr", ".jpg"), "val": ("test", ".png")}  # as dataset_params builds their paths
    for split, (images, anns) in splits.items():
        folder, ext = out / folders[split][0], folders[split][1]
        scenes = sorted(os.listdir(folder))
        assert scenes == ["000000"] and all(SIX.match(s) for s in scenes)
        scene = folder / "000000"
        assert set(os.listdir(scene)) == {"rgb", "depth", "mask", "mask_visib", "scene_camera.json", "scene_gt.json",
                                          "scene_gt_info.json", "scene_gt_coco.json"}
        cams = json.loads((scene / "scene_camera.json").read_text())
        gts = json.loads((scene / "scene_gt.json").read_text())
        gt_infos = json.loads((scene / "scene_gt_info.json").read_text())
        where = mapping["scenes"][f"{folders[split][0]}/000000"]
        assert sorted(cams, key=int) == sorted(gts, key=int) == sorted(gt_infos, key=int) == sorted(where, key=int)
        assert sorted(where[k]["image_id"] for k in where) == sorted(images)
        assert sorted(os.listdir(scene / "rgb")) == [f"{int(k):06d}{ext}" for k in sorted(cams, key=int)]
        assert sorted(os.listdir(scene / "depth")) == [f"{int(k):06d}.png" for k in sorted(cams, key=int)]
        masks = sorted(os.listdir(scene / "mask"))
        assert masks == sorted(os.listdir(scene / "mask_visib")) == sorted(
            f"{int(k):06d}_{g:06d}.png" for k in gts for g in range(len(gts[k])))
        for k in cams:
            im = images[where[k]["image_id"]]
            c, K = cams[k], np.array(cams[k]["cam_K"]).reshape(3, 3)  # row-wise, as load_scene_camera reads it
            assert set(c) == {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
            assert np.allclose(K, im["K"]) and c["depth_scale"] == im["depth_scale_mm"]
            R_w2c = np.array(c["cam_R_w2c"]).reshape(3, 3)
            assert is_rotation(R_w2c)
            assert np.allclose(-R_w2c.T @ np.array(c["cam_t_w2c"]), np.array(im["cam_position"]) * 1000, atol=1e-3)
            rgb = scene / "rgb" / f"{int(k):06d}{ext}"
            if ext == ".png":
                assert rgb.read_bytes() == (quick_dataset / im["file_name"]).read_bytes()
            else:  # JPEG quality 95, as BlenderProc writes BOP's PBR sets: close to the rendered pixels
                with Image.open(rgb) as jpg, Image.open(quick_dataset / im["file_name"]) as png:
                    assert jpg.format == "JPEG" and jpg.size == png.size
                    err = np.abs(np.asarray(jpg, float) - np.asarray(png.convert("RGB"), float))
                assert err.mean() < 3, err.mean()
            depth = np.array(Image.open(scene / "depth" / f"{int(k):06d}.png"))
            assert depth.dtype == np.uint16
            assert len(gts[k]) == len(gt_infos[k]) == len(where[k]["annotation_ids"])
            for g, (gt, gi, ann_id) in enumerate(zip(gts[k], gt_infos[k], where[k]["annotation_ids"])):
                a = anns[ann_id]
                assert set(gt) == {"obj_id", "cam_R_m2c", "cam_t_m2c"} and type(gt["obj_id"]) is int
                assert mapping["models"][str(gt["obj_id"])]["mesh_file"] == a["mesh_file"]
                used_by_split[split].add(gt["obj_id"])
                R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
                assert is_rotation(R)
                assert abs(t[2] - a["pose"]["t_cam"][2] * 1000) < 200, "cam_t_m2c is in mm"
                amodal, visible = decode_rle(a["segmentation"]), decode_rle(a["visible_mask"])
                stem = f"{int(k):06d}_{g:06d}.png"
                assert np.array_equal(png_mask(scene / "mask" / stem), amodal), f"mask/{stem} = amodal of {ann_id}"
                assert np.array_equal(png_mask(scene / "mask_visib" / stem), visible)
                assert set(gi) == {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib",
                                   "visib_fract"}
                assert gi["px_count_visib"] == visible.sum() and gi["px_count_valid"] == (amodal & (depth > 0)).sum()
                assert gi["px_count_all"] >= amodal.sum(), "the silhouette beyond the border counts too"
                if not a["truncated"]:
                    assert gi["px_count_all"] == amodal.sum()
                assert abs(gi["visib_fract"] - gi["px_count_visib"] / gi["px_count_all"]) < 1e-12
                ys, xs = np.nonzero(visible)  # calc_2d_bbox: w = x_max - x_min
                assert gi["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
                if not a["truncated"]:
                    ys, xs = np.nonzero(amodal)
                    assert gi["bbox_obj"] == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
                # Units and frames: the model in its pose covers exactly the full silhouette.
                model = models[gt["obj_id"]]
                cam_pts = model["pts"] @ R.T + t
                drawn = rasterize_silhouette(cam_pts, model["faces"], K, *amodal.shape)
                assert (drawn & amodal).sum() / (drawn | amodal).sum() >= 0.99, f"annotation {ann_id}"
                rng = np.random.default_rng(ann_id)
                f = model["faces"][rng.integers(0, len(model["faces"]), 500)]
                w = rng.dirichlet([1, 1, 1], 500)
                samples = np.einsum("nk,nkd->nd", w, cam_pts[f])
                uv = samples @ K.T
                u, v = np.floor(uv[:, :2] / uv[:, 2:] + 0.5).astype(int).T
                ok = (u >= 0) & (v >= 0) & (u < amodal.shape[1]) & (v < amodal.shape[0])
                near = amodal.copy()  # within a pixel of the silhouette: samples on its rim round either way
                near[1:] |= amodal[:-1]
                near[:-1] |= amodal[1:]
                near[:, 1:] |= near[:, :-1].copy()
                near[:, :-1] |= near[:, 1:].copy()
                assert near[v[ok], u[ok]].mean() >= 0.95, f"annotation {ann_id}"
                checked += 1
        coco = json.loads((scene / "scene_gt_coco.json").read_text())
        assert {c["id"] for c in coco["categories"]} == {int(i) for i in info}
        expected = [(int(k), g) for k in sorted(gts, key=int) for g in range(len(gts[k]))]  # all have visible pixels
        assert len(coco["annotations"]) == len(expected)
        for a, (k, g) in zip(coco["annotations"], expected):  # calc_gt_coco.py: visible mask, list-count RLE
            assert isinstance(a["segmentation"]["counts"], list)
            m = mask_utils.decode(mask_utils.frPyObjects(a["segmentation"], *a["segmentation"]["size"])).astype(bool)
            assert np.array_equal(m, png_mask(scene / "mask_visib" / f"{k:06d}_{g:06d}.png")) and m.sum() == a["area"]
            assert a["image_id"] == k and a["category_id"] == gts[str(k)][g]["obj_id"]
            assert a["ignore"] == (gt_infos[str(k)][g]["visib_fract"] < 0.1)
    assert checked == sum(len(a) for _, a in splits.values())
    assert not used_by_split["train"] & used_by_split["val"], "train and val models stay apart"
    assert {int(k) for k, m in mapping["models"].items() if m["split"] == "train"} == used_by_split["train"]


def test_bop_files_the_toolkit_scripts_open(quick_dataset, bop):
    """What bop_toolkit's calc_gt_coco.py / create_coco_results_file_from_gt.py / eval_bop22_coco.py
    open besides the scenes (commit cea62d6; the scripts themselves run in
    benchmarks/bop_toolkit_roundtrip.py, which needs a toolkit checkout): the targets file of the
    test split holds every annotated instance, grouped per image and object as
    misc.reorganize_targets reads it; the split folders are what dataset_params.get_split_params
    builds ({split} or {split}_{type}, .jpg RGB exactly for type pbr); the registration lines
    name every object id, the scene ids present and the image size."""
    out, _ = bop
    targets = json.loads((out / "test_targets_bop19.json").read_text())
    gts = json.loads((out / "test" / "000000" / "scene_gt.json").read_text())
    assert all(set(t) == {"im_id", "obj_id", "inst_count", "scene_id"} for t in targets)
    counted = {}
    for k, rows in gts.items():
        for gt in rows:
            key = (0, int(k), gt["obj_id"])
            counted[key] = counted.get(key, 0) + 1
    assert {(t["scene_id"], t["im_id"], t["obj_id"]): t["inst_count"] for t in targets} == counted
    assert len(targets) == len(counted), "one entry per image and object"
    _, val_anns = source(quick_dataset, "val")
    assert sum(t["inst_count"] for t in targets) == len(val_anns), "every annotated instance of the test split"
    for folder, ext in (("train_pbr", ".jpg"), ("test", ".png")):
        split, _, split_type = folder.partition("_")
        assert split in ("train", "val", "test") and "-" not in folder and "_" not in split_type
        assert ext == (".jpg" if split_type == "pbr" else ".png")  # get_split_params' rgb_ext rule
        rgb = sorted((out / folder).glob("*/rgb/*"))
        assert rgb and all(p.suffix == ext for p in rgb)
    text = (out / "bop_toolkit_dataset_params.txt").read_text()
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert f'"amodal": {sorted(int(i) for i in info)!r},' in text
    assert 'elif dataset_name == "amodal":' in text and 'p["scene_ids"] = {"test": [0], "train": [0]}[split]' in text
    cam = json.loads((out / "camera.json").read_text())
    assert f'p["im_size"] = ({cam["width"]}, {cam["height"]})' in text


def test_bop_toolkit_header_rules_refuse_what_they_would_misread(tmp_path):
    """The strict reader above is no rubber stamp: types and layouts load_ply misreads fail it."""
    from pipeline.core.formats.bop import ply_bytes

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    good = ply_bytes(v, np.array([[0, 1, 2]]), np.tile([0, 0, 1.0], (3, 1)), colors=np.full((3, 3), 200, np.uint8))
    (tmp_path / "good.ply").write_bytes(good)
    model = read_ply_strict(tmp_path / "good.ply")
    assert np.allclose(model["pts"], v) and model["faces"].tolist() == [[0, 1, 2]] and (model["colors"] == 200).all()
    for bad in (good.replace(b"property float x", b"property float32 x"),
                good.replace(b"binary_little_endian", b"binary_big_endian"),
                good.replace(b"property list uchar int vertex_indices",
                             b"property list uchar int vertex_indices\nproperty uchar red")):
        (tmp_path / "bad.ply").write_bytes(bad)
        with pytest.raises(AssertionError):
            read_ply_strict(tmp_path / "bad.ply")


def test_bop_models_keep_vertex_colours(tmp_path):
    """A source PLY with vertex colours keeps them; the diameter and extents are exact."""
    from pipeline.core.formats.bop import model_info, ply_bytes, read_model

    box = trimesh.creation.box((0.1, 0.05, 0.02))
    box.visual.vertex_colors = np.tile([10, 20, 30, 255], (len(box.vertices), 1)).astype(np.uint8)
    path = tmp_path / "coloured.ply"
    path.write_bytes(box.export(file_type="ply"))
    model = read_model(str(path))
    assert (model["colors"] == [10, 20, 30]).all()
    info = model_info(model["vertices"] * 1000)
    assert abs(info["diameter"] - np.sqrt(100 ** 2 + 50 ** 2 + 20 ** 2)) < 1e-4
    assert abs(info["size_x"] - 100) < 1e-4 and abs(info["min_z"] + 10) < 1e-4
    (tmp_path / "obj_000001.ply").write_bytes(ply_bytes(model["vertices"] * 1000, model["faces"], model["normals"],
                                                        model["colors"]))
    back = read_ply_strict(tmp_path / "obj_000001.ply")
    assert (back["colors"] == [10, 20, 30]).all() and np.allclose(back["pts"], model["vertices"] * 1000, atol=1e-4)


def ultralytics_masks(label_text: str, h: int, w: int, downsample_ratio: int = 1) -> list[np.ndarray]:
    """The training masks Ultralytics 8.4.190 makes of a label file, step by step as its code does
    (a re-implementation: Ultralytics itself cannot be installed beside bpy, see docs/dataset.md):
    ``data/utils.py verify_image_label`` reads the polygon as float32, ``YOLODataset.update_labels_info``
    resamples it to 1000 points (``utils/ops.py resample_segments``, which keeps the original
    vertices when there are fewer), ``Instances.denormalize`` scales it by (w, h), and
    ``data/utils.py polygon2mask`` casts to int32, fills with ``cv2.fillPoly`` and resizes."""
    import cv2

    out = []
    for line in label_text.splitlines():
        s = np.array(line.split()[1:], dtype=np.float32).reshape(-1, 2)
        n = 1000
        if len(s) != n:
            s = np.concatenate((s, s[0:1, :]), axis=0)
            x = np.linspace(0, len(s) - 1, n - len(s) if len(s) < n else n)
            xp = np.arange(len(s))
            x = np.insert(x, np.searchsorted(x, xp), xp) if len(s) < n else x
            s = np.concatenate([np.interp(x, xp, s[:, i]) for i in range(2)], dtype=np.float32).reshape(2, -1).T
        s = s * np.array([w, h], np.float32)
        mask = np.zeros((h, w), dtype=np.uint8)
        poly = np.asarray([s.reshape(-1)], dtype=np.int32)
        cv2.fillPoly(mask, poly.reshape((poly.shape[0], -1, 2)), color=1)
        out.append(cv2.resize(mask, (w // downsample_ratio, h // downsample_ratio)).astype(bool))
    return out


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_yolo_seg_labels_rasterise_back_to_the_masks(quick_dataset, tmp_path):
    """Ultralytics' layout and a data.yaml relative to itself; each line's polygon, filled the way
    Ultralytics fills it (``polygon2mask``: int32, ``cv2.fillPoly``), reproduces its mask (median
    IoU >= 0.97, min >= 0.93 over instances of >= 400 px, here and 4x upscaled; every one-part
    mask exactly), at
    Ultralytics' default mask ratio 4 too; filled by pycocotools it is exactly the mask."""
    from pipeline.core.formats.yolo import join_rings, label_line

    ious = []
    for kind, key in (("visible", "visible_mask"), ("amodal", "segmentation")):
        out = tmp_path / kind
        convert_dataset(str(quick_dataset), "yolo-seg", str(out), yolo_masks=None if kind == "visible" else kind)
        text = (out / "data.yaml").read_text()
        assert "path:" not in text and 'train: "images/train"' in text and 'val: "images/val"' in text
        assert re.search(r'names:\n  0: "object"\n', text)
        assert set(os.listdir(out)) == {"data.yaml", "images", "labels", "amodal_studio_manifest.json"}
        for split in ("train", "val"):
            images, anns = source(quick_dataset, split)
            by_image = {}
            for a in sorted(anns.values(), key=lambda a: a["id"]):
                by_image.setdefault(a["image_id"], []).append(a)
            names = sorted(os.listdir(out / "images" / split))
            assert names == sorted(os.path.basename(im["file_name"]) for im in images.values())
            assert sorted(os.listdir(out / "labels" / split)) == sorted(n.replace(".png", ".txt") for n in names)
            for im in images.values():
                h, w = im["height"], im["width"]
                stem = os.path.basename(im["file_name"])[:-4]
                text = (out / "labels" / split / f"{stem}.txt").read_text()
                lines = text.splitlines()
                assert len(lines) == len(by_image.get(im["id"], []))
                filled_cv2 = ultralytics_masks(text, h, w)
                filled_cv2_r4 = ultralytics_masks(text, h, w, downsample_ratio=4)
                for line, a, by_cv2, by_cv2_r4 in zip(lines, by_image.get(im["id"], []), filled_cv2, filled_cv2_r4):
                    cls, *xy = line.split()
                    assert cls == "0" and len(xy) % 2 == 0 and len(xy) >= 6
                    xy = np.array([float(v) for v in xy]).reshape(-1, 2)
                    assert (xy >= 0).all() and (xy <= 1).all(), "normalised (verify_image_label refuses > 1)"
                    mask = decode_rle(a[key])
                    by_coco = decode_rle(polygons_to_rle([(xy * [w, h]).reshape(-1).tolist()], h, w))
                    assert np.array_equal(by_coco, mask), f"{kind} annotation {a['id']}: pycocotools"
                    if mask.sum() >= 400:
                        ious.append(iou(by_cv2, mask))
                    if len(mask_to_polygons(mask)) == 1:
                        assert np.array_equal(by_cv2, mask), f"{kind} annotation {a['id']}: cv2.fillPoly"
                    import cv2
                    want_r4 = cv2.resize(mask.astype(np.uint8), (w // 4, h // 4)).astype(bool)  # polygon2mask's resize
                    assert iou(by_cv2_r4, want_r4) >= (0.9 if want_r4.sum() >= 25 else 0.0), a["id"]
            # The same masks at 4x the size (nearest): instances of >= 400 px, as in a full-size render.
            for a in anns.values():
                mask = np.kron(decode_rle(a[key]), np.ones((4, 4), bool))
                if mask.sum() >= 400:
                    h, w = mask.shape
                    ious.append(iou(ultralytics_masks(label_line(0, join_rings(mask)[0], w, h), h, w)[0], mask))
        # The folder moves: every path in data.yaml is relative to the yaml's own folder.
        moved = tmp_path / "moved" / kind
        moved.parent.mkdir(exist_ok=True)
        os.rename(out, moved)
        for line in (moved / "data.yaml").read_text().splitlines():
            if line.startswith(("train:", "val:")):
                folder = moved / json.loads(line.split(":", 1)[1])
                assert folder.is_dir() and sorted(os.listdir(folder))
    assert ious, "instances of >= 400 px"
    assert np.median(ious) >= 0.97 and min(ious) >= 0.93, (np.median(ious), min(ious))


def test_yolo_polygons_for_fillpoly_parts_and_holes():
    """Synthetic masks with holes, islands in holes and several parts: one-part masks come back
    exactly under Ultralytics' fill and pycocotools'; several parts cost their bridges' pixels
    under fillPoly (none missed) and nothing under pycocotools, unless a part smaller than its
    bridge is left out, which join_rings counts."""
    from pipeline.core.formats.convert import mask_to_polygons
    from pipeline.core.formats.yolo import join_rings, label_line, mask_to_yolo_polygon

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[:96, :128]
    ious = []
    for trial in range(150):
        mask = np.zeros((96, 128), bool)
        for _ in range(rng.integers(1, 4)):
            cx, cy, rx, ry = rng.uniform(10, 118), rng.uniform(10, 86), rng.uniform(4, 30), rng.uniform(4, 30)
            mask |= ((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 < 1
        for _ in range(rng.integers(0, 3)):  # holes (or bites)
            cx, cy = rng.uniform(10, 118), rng.uniform(10, 86)
            mask &= ~(((xx - cx) / rng.uniform(2, 8)) ** 2 + ((yy - cy) / rng.uniform(2, 8)) ** 2 < 1)
        if not mask.any():
            continue
        polygon, dropped = join_rings(mask)
        line = label_line(0, polygon, 128, 96)
        by_cv2 = ultralytics_masks(line, 96, 128)[0]
        by_coco = decode_rle(polygons_to_rle([(polygon).reshape(-1).tolist()], 96, 128))
        parts = len(mask_to_polygons(mask))
        if parts == 1:
            assert np.array_equal(by_cv2, mask) and np.array_equal(by_coco, mask), trial
        elif not dropped:
            assert np.array_equal(by_coco, mask) and (by_cv2 >= mask).all(), trial
        else:
            assert (by_coco <= mask).all() and (by_cv2 & mask).sum() < mask.sum(), trial
        if mask.sum() >= 400:
            ious.append(iou(by_cv2, mask))
    assert np.median(ious) >= 0.97, np.median(ious)
    ring = np.zeros((20, 20), bool)
    ring[2:18, 2:18], ring[6:14, 6:14], ring[9:11, 9:11] = True, False, True  # a hole with an island in it
    polygon, dropped = join_rings(ring)
    assert dropped == 0
    assert np.array_equal(decode_rle(polygons_to_rle([polygon.reshape(-1).tolist()], 20, 20)), ring)
    by_cv2 = ultralytics_masks(label_line(0, polygon, 20, 20), 20, 20)[0]
    assert (by_cv2 >= ring).all() and (by_cv2 & ~ring).sum() <= 3, "the island's bridge crosses the hole"
    speck = np.zeros((40, 40), bool)
    speck[5:25, 5:25], speck[35, 35] = True, True  # a one-pixel part 10 px away is not worth its bridge
    polygon, dropped = join_rings(speck)
    assert np.array_equal(decode_rle(polygons_to_rle([mask_to_yolo_polygon(speck, drop_small_parts=False).reshape(-1)
                                                      .tolist()], 40, 40)), speck), "every part kept on request"
    assert dropped == 1 and np.array_equal(ultralytics_masks(label_line(0, polygon, 40, 40), 40, 40)[0], speck & (np.arange(40)[:, None] < 30))


def test_c2f_cocoa_folder_moves_with_root_path(quick_dataset, tmp_path):
    """Convert, move the folder, change only root_path: every line of C2F-Seg's two COCOA
    c2f_seg lists resolves (image and masks) the way COCOA_Fusion_dataset resolves it; the VQ
    lists, whose paths COCOA_VQ_dataset opens as they are, resolve where --list-root said."""
    first = tmp_path / "first" / "COCOA"
    first.parent.mkdir()
    moved = tmp_path / "elsewhere" / "COCOA"
    convert_dataset(str(quick_dataset), "c2f-cocoa", str(first), list_root=str(moved))
    moved.parent.mkdir()
    os.rename(first, moved)
    root_path = str(moved)
    for mode, split, label_name, vq_name in (("train", "train", "COCO_amodal_train2014_with_classes.json",
                                              "vq_train_list.txt"),
                                             ("test", "val", "COCO_amodal_val2014_with_classes.json", "vq_val_list.txt")):
        images, anns = source(quick_dataset, split)
        with open(os.path.join(root_path, f"fusion_{mode}.pkl"), "rb") as fh:
            fusion = pickle.load(fh)
        lines = np.genfromtxt(os.path.join(root_path, f"c2f_seg_{mode}_list.txt"), dtype=str, encoding="utf-8")
        assert lines.ndim == 1 and len(lines) == len(anns)
        seen = set()
        for line in lines:
            dataset_name, image_id, anno_id = line.split(",")
            image_id, anno_id = int(image_id), int(anno_id)
            img_root = os.path.join(root_path, "train2014" if mode == "train" else "val2014")
            img_path = os.path.join(img_root, f"COCO_{mode}2014_{str(image_id).zfill(12)}.jpg" if mode == "train"
                                    else f"COCO_val2014_{str(image_id).zfill(12)}.jpg")
            img = np.array(Image.open(img_path))
            assert img.shape[:2] == (images[image_id]["height"], images[image_id]["width"])
            assert (img == np.array(Image.open(quick_dataset / images[image_id]["file_name"]))).all()
            inst = fusion[f"{dataset_name}_{image_id}"][anno_id]
            visible = mask_utils.decode([inst["pred_visible_mask"]]).astype(bool)[..., 0]
            full = mask_utils.decode([inst["gt_full_mask"]]).astype(bool)[..., 0]
            mine = [a for a in anns.values() if a["image_id"] == image_id and
                    np.array_equal(decode_rle(a["visible_mask"]), visible) and
                    np.array_equal(decode_rle(a["segmentation"]), full)]
            assert len(mine) == 1, line
            seen.add(mine[0]["id"])
            assert inst["pred_visible_mask_bbox"] == [int(v) for v in mine[0]["visible_bbox"]]
            assert all(type(v) is int for v in inst["pred_visible_mask_bbox"])
        assert seen == set(anns)
        label = json.loads((moved / label_name).read_text())
        for line in np.genfromtxt(os.path.join(root_path, vq_name), dtype=str, encoding="utf-8"):
            idx, img_path = line.split(",")
            ann = label["annotations"][int(idx)]
            assert Image.open(img_path).size == (images[ann["image_id"]]["width"], images[ann["image_id"]]["height"])


def test_new_targets_refuse_bad_input_and_leave_nothing(quick_dataset, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "pipeline.convert", *map(str, args)], capture_output=True,
                              text=True, cwd=ROOT, timeout=300)

    no_mesh = tmp_path / "no_mesh"
    shutil.copytree(quick_dataset, no_mesh)
    victim = sorted((no_mesh / "meshes").iterdir())[0]
    victim.unlink()
    bad_depth = tmp_path / "bad_depth"
    shutil.copytree(quick_dataset, bad_depth)
    depth = sorted((bad_depth / "depth" / "val").iterdir())[0]
    Image.new("RGB", (4, 4)).save(depth)
    bad_mask = tmp_path / "bad_mask"
    shutil.copytree(quick_dataset, bad_mask)
    split_file = bad_mask / "annotations" / "val.json"
    data = json.loads(split_file.read_text())
    data["annotations"][-1]["segmentation"]["counts"] = "not an rle"
    split_file.write_text(json.dumps(data))
    # What pipeline.check flags, the converters refuse (issue 35): a truncated RGB PNG or depth
    # PNG, a missing mesh, for every whole-folder target and an annotation-file one.
    truncated = {}
    for kind, folder in (("rgb", "images"), ("depth", "depth")):
        root = truncated[kind] = tmp_path / f"truncated_{kind}"
        shutil.copytree(quick_dataset, root)
        png = sorted((root / folder / "train").iterdir())[-1]
        png.write_bytes(png.read_bytes()[: len(png.read_bytes()) // 2])
    made = sorted(os.listdir(tmp_path))
    cases = [((root, target), {}, message) for target in ("bop", "yolo-seg", "kins", "cocoa-cls")
             for root, message in ((no_mesh, f"mesh meshes/{victim.name} is missing"),
                                   (truncated["rgb"], "does not decode as an image"),
                                   (truncated["depth"], "does not decode as an image"))]
    cases += [
        ((bad_depth, "bop"), {}, "expected a 16-bit depth image"),
        ((bad_mask, "bop"), {}, "segmentation does not decode"),
        ((bad_mask, "yolo-seg"), {}, "segmentation does not decode"),
        ((quick_dataset, "bop"), {"yolo_masks": "amodal"}, "only applies to yolo-seg"),
        ((quick_dataset, "yolo-seg"), {"yolo_masks": "both"}, "choose one of visible, amodal"),
    ]
    for (root, target), kwargs, message in cases:
        with pytest.raises(BadInput, match=re.escape(message)):
            convert_dataset(str(root), target, str(tmp_path / "a"), **kwargs)
        assert sorted(os.listdir(tmp_path)) == made, "bad input leaves nothing behind, not even the hidden folder"
    proc = cli(no_mesh, "--to", "bop", "--out", tmp_path / "a")  # the command: one line, exit 2
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and "is missing" in proc.stderr, proc.stderr
    assert "run python -m pipeline.check" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    proc = cli(quick_dataset, "--to", "yolo-seg", "--split", "train", "--out", tmp_path / "yolo")
    assert proc.returncode == 0 and "no val split converted" in proc.stderr, proc.stderr
    assert 'val: "images/train"' in (tmp_path / "yolo" / "data.yaml").read_text()
    assert sorted(os.listdir(tmp_path)) == sorted(made + ["yolo"])
