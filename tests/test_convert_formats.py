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

from pipeline.core.convert_targets import BadInput, convert_dataset
from pipeline.core.geometry import rasterize_silhouette
from pipeline.core.rle import decode_rle, polygons_to_rle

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
    assert set(os.listdir(out)) == {"camera.json", "models", "source_map.json", "train_pbr", "val_pbr"}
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
    for split, (images, anns) in splits.items():
        folder = out / f"{split}_pbr"
        scenes = sorted(os.listdir(folder))
        assert scenes == ["000000"] and all(SIX.match(s) for s in scenes)
        scene = folder / "000000"
        assert set(os.listdir(scene)) == {"rgb", "depth", "mask", "mask_visib", "scene_camera.json", "scene_gt.json",
                                          "scene_gt_info.json", "scene_gt_coco.json"}
        cams = json.loads((scene / "scene_camera.json").read_text())
        gts = json.loads((scene / "scene_gt.json").read_text())
        gt_infos = json.loads((scene / "scene_gt_info.json").read_text())
        where = mapping["scenes"][f"{split}_pbr/000000"]
        assert sorted(cams, key=int) == sorted(gts, key=int) == sorted(gt_infos, key=int) == sorted(where, key=int)
        assert sorted(where[k]["image_id"] for k in where) == sorted(images)
        assert sorted(os.listdir(scene / "rgb")) == sorted(os.listdir(scene / "depth")) == \
               [f"{int(k):06d}.png" for k in sorted(cams, key=int)]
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
            assert (scene / "rgb" / f"{int(k):06d}.png").read_bytes() == (quick_dataset / im["file_name"]).read_bytes()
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


def test_bop_toolkit_header_rules_refuse_what_they_would_misread(tmp_path):
    """The strict reader above is no rubber stamp: types and layouts load_ply misreads fail it."""
    from pipeline.core.bop import ply_bytes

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
    from pipeline.core.bop import model_info, ply_bytes, read_model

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


def test_yolo_seg_labels_rasterise_back_to_the_masks(quick_dataset, tmp_path):
    """Ultralytics' layout and data.yaml; each line's polygon, filled by pycocotools, matches its
    mask (IoU >= 0.95 for instances of >= 400 px, and within a pixel's worth for every one)."""
    for kind, key in (("visible", "visible_mask"), ("amodal", "segmentation")):
        out = tmp_path / kind
        convert_dataset(str(quick_dataset), "yolo-seg", str(out), yolo_masks=None if kind == "visible" else kind)
        text = (out / "data.yaml").read_text()
        assert f'path: "{out}"' in text and 'train: "images/train"' in text and 'val: "images/val"' in text
        assert re.search(r'names:\n  0: "object"\n', text)
        assert set(os.listdir(out)) == {"data.yaml", "images", "labels"}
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
                lines = (out / "labels" / split / f"{stem}.txt").read_text().splitlines()
                assert len(lines) == len(by_image.get(im["id"], []))
                for line, a in zip(lines, by_image.get(im["id"], [])):
                    cls, *xy = line.split()
                    assert cls == "0" and len(xy) % 2 == 0 and len(xy) >= 6
                    xy = np.array([float(v) for v in xy]).reshape(-1, 2)
                    assert (xy >= 0).all() and (xy <= 1).all(), "normalised"
                    filled = decode_rle(polygons_to_rle([(xy * [w, h]).reshape(-1).tolist()], h, w))
                    mask = decode_rle(a[key])
                    iou = (filled & mask).sum() / (filled | mask).sum()
                    if mask.sum() >= 400:
                        assert iou >= 0.95
                    assert np.array_equal(filled, mask), f"{kind} annotation {a['id']}"


def test_yolo_polygon_joins_parts_and_holes():
    from pipeline.core.yolo import mask_to_yolo_polygon

    rng = np.random.default_rng(3)
    for _ in range(100):
        h, w = rng.integers(2, 30, 2)
        m = rng.random((h, w)) < rng.uniform(0.2, 0.8)  # many parts and holes
        if not m.any():
            continue
        poly = mask_to_yolo_polygon(m)
        assert np.array_equal(decode_rle(polygons_to_rle([poly.reshape(-1).tolist()], h, w)), m)
    ring = np.zeros((20, 20), bool)
    ring[2:18, 2:18], ring[6:14, 6:14], ring[9:11, 9:11] = True, False, True  # a hole with an island in it
    assert np.array_equal(decode_rle(polygons_to_rle([mask_to_yolo_polygon(ring).reshape(-1).tolist()], 20, 20)), ring)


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
    made = sorted(os.listdir(tmp_path))
    cases = [
        ((no_mesh, "bop"), {}, f"mesh {victim} is missing"),
        ((bad_depth, "bop"), {}, "depth image"),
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
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    proc = cli(quick_dataset, "--to", "yolo-seg", "--split", "train", "--out", tmp_path / "yolo")
    assert proc.returncode == 0 and "no val split converted" in proc.stderr, proc.stderr
    assert 'val: "images/train"' in (tmp_path / "yolo" / "data.yaml").read_text()
    assert sorted(os.listdir(tmp_path)) == sorted(made + ["yolo"])
