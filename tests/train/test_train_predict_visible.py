"""The two-stage path: a segmenter's visible masks (COCO results, Ultralytics YOLO text) into
train.predict, amodal results out; and the refusals of entries that cannot be used."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from pipeline.core.annotation.rle import encode_rle
from train.errors import InputError
from train.predict import read_image_list, read_visible_results, read_yolo_labels

REPO = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run([sys.executable, "-m", "train.predict", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def segmenter_results(gt: COCO) -> list[dict]:
    """A segmenter's output for the val images: the ground-truth visible masks, as RLE for half
    of them and as polygons (each mask's box, a different mask) for the rest, with scores."""
    dets = []
    for n, a in enumerate(gt.dataset["annotations"]):
        x, y, w, h = a["visible_bbox"]
        segm = a["visible_mask"] if n % 2 == 0 else [[x, y, x + w, y, x + w, y + h, x, y + h]]
        dets.append({"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": segm,
                     "score": 0.9 if n % 3 else 0.2, "bbox": [x, y, w, h]})
    return dets


def decoded(segm, h, w) -> np.ndarray:
    rle = mask_utils.frPyObjects(segm, h, w) if isinstance(segm, list) else dict(segm, counts=segm["counts"].encode())
    return mask_utils.decode(mask_utils.merge(rle) if isinstance(rle, list) else rle).astype(bool)


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_visible_masks_from_a_results_file_in_amodal_results_out(micro_checkpoint, tiny_root, tmp_path):
    ann = tiny_root / "annotations" / "val.json"
    gt = COCO(str(ann))
    # a robot's images file: images only, no annotations at all
    images_only = tmp_path / "images.json"
    images_only.write_text(json.dumps({"images": gt.dataset["images"], "categories": gt.dataset["categories"]}))
    dets = segmenter_results(gt)
    res_file = tmp_path / "segmenter.json"
    res_file.write_text(json.dumps(dets))
    out = tmp_path / "amodal.json"
    proc = run("--checkpoint", micro_checkpoint, "--ann", images_only, "--images", tiny_root, "--visible", res_file,
               "--score-threshold", "0.5", "--out", out, "--device", "cpu")
    assert proc.returncode == 0, proc.stderr
    kept = [n for n, d in enumerate(dets) if d["score"] >= 0.5]
    assert 0 < len(kept) < len(dets)
    assert f"{len(dets) - len(kept)} detections below --score-threshold 0.5" in proc.stdout
    results = json.loads(out.read_text())
    assert sorted(r["source_id"] for r in results) == kept  # one result per detection kept
    sizes = {im["id"]: (im["height"], im["width"]) for im in gt.dataset["images"]}
    for r in results:
        d = dets[r["source_id"]]
        assert r["image_id"] == d["image_id"] and r["category_id"] == d["category_id"]
        h, w = sizes[r["image_id"]]
        for key in ("segmentation", "visible_mask", "occluded_mask"):
            assert r[key]["size"] == [h, w] and isinstance(r[key]["counts"], str)
            decoded(r[key], h, w)
        assert np.array_equal(decoded(r["visible_mask"], h, w), decoded(d["segmentation"], h, w))
        assert 0 <= r["score"] <= 1
    loaded = gt.loadRes(str(out))  # what a COCO evaluation reads
    assert len(loaded.anns) == len(kept)


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_yolo_text_predictions_in(micro_checkpoint, tiny_root, tmp_path):
    from pipeline.core.formats.yolo import label_line, mask_to_yolo_polygon

    ann = tiny_root / "annotations" / "val.json"
    gt = COCO(str(ann))
    cats = sorted(c["id"] for c in gt.dataset["categories"])
    labels = tmp_path / "labels"
    labels.mkdir()
    expected = {}
    for im in gt.dataset["images"]:
        lines = []
        for a in gt.loadAnns(gt.getAnnIds(imgIds=im["id"])):
            vis = decoded(a["visible_mask"], im["height"], im["width"])
            poly = mask_to_yolo_polygon(vis, drop_small_parts=False)  # every part: pycocotools fills vis back
            lines.append(label_line(cats.index(a["category_id"]), poly, im["width"], im["height"]) + " 0.75")
            expected[(Path(im["file_name"]).stem + ".txt", len(lines))] = (im["id"], a["category_id"], vis)
        (labels / (Path(im["file_name"]).stem + ".txt")).write_text("\n".join(lines) + "\n")
    out = tmp_path / "amodal.json"
    proc = run("--checkpoint", micro_checkpoint, "--ann", ann, "--images", tiny_root, "--yolo", labels, "--out", out,
               "--device", "cpu")
    assert proc.returncode == 0, proc.stderr
    results = json.loads(out.read_text())
    assert len(results) == len(expected)
    for r in results:
        name, line = r["source_id"].rsplit(":", 1)
        image_id, cat, vis = expected[(name, int(line))]
        assert r["image_id"] == image_id and r["category_id"] == cat
        h, w = vis.shape
        got = decoded(r["visible_mask"], h, w)
        assert (got & vis).sum() / (got | vis).sum() >= 0.95  # the polygon rasterised back
        assert r["score"] <= 0.75 + 1e-6  # the line's confidence times the mean amodal probability


@pytest.mark.parametrize("entry, message", [
    ({"segmentation": "RLE"}, "entry 0: image_id must be an integer image id"),
    ({"image_id": 999, "segmentation": []}, "entry 0: image_id 999 is not an image of the annotation file"),
    ({"image_id": "nosuchstem", "segmentation": []}, "image_id 'nosuchstem' names no image"),
    ({"image_id": "ID", "score": "high", "segmentation": [[0, 0, 4, 0, 4, 4]]}, "score must be a number in [0, 1]"),
    ({"image_id": "ID", "score": 5, "segmentation": [[0, 0, 4, 0, 4, 4]]}, "score must be a number in [0, 1] (a "
                                                                            "detection's confidence), got 5"),
    ({"image_id": "ID", "score": -0.5, "segmentation": [[0, 0, 4, 0, 4, 4]]}, "score must be a number in [0, 1]"),
    ({"image_id": "ID", "category_id": 1.5, "segmentation": [[0, 0, 4, 0, 4, 4]]}, "category_id must be an integer"),
    ({"image_id": "ID"}, "no segmentation"),
    ({"image_id": "ID", "segmentation": [[0, 0, 4, 0]]}, "segmentation is neither an RLE nor a list of polygons"),
    ({"image_id": "ID", "segmentation": {"size": [3, 3], "counts": "00"}}, "segmentation has size [3, 3]"),
    ({"image_id": "ID", "segmentation": {"size": "SIZE", "counts": "zz"}}, "segmentation does not decode"),
])
def test_unusable_results_entries_are_refused_naming_them(entry, message, tiny_root, tmp_path):
    ann = tiny_root / "annotations" / "val.json"
    images, _ = read_image_list(ann, tiny_root)
    im = next(iter(images.values()))
    entry = {k: (im.id if v == "ID" else v) for k, v in entry.items()}
    if isinstance(entry.get("segmentation"), dict) and entry["segmentation"]["size"] == "SIZE":
        entry["segmentation"] = {"size": [im.height, im.width], "counts": entry["segmentation"]["counts"]}
    good = {"image_id": im.id, "segmentation": encode_rle(np.ones((im.height, im.width), bool))}
    res = tmp_path / "r.json"
    res.write_text(json.dumps([good, entry]))
    with pytest.raises(InputError) as e:
        read_visible_results(res, images, 0.0)
    assert str(e.value).startswith(f"{res}: entry 1") and message.replace("entry 0", "entry 1") in str(e.value)


@pytest.mark.parametrize("line, message", [
    ("0 0.1 0.1 0.5 0.1", "a polygon needs at least 3 points, got 2"),
    ("zero 0.1 0.1 0.5 0.1 0.5 0.5", "expected 'class x1 y1 x2 y2 ... [confidence]' numbers"),
    ("7 0.1 0.1 0.5 0.1 0.5 0.5", "class 7 is not one of the annotation file's 3 categories"),
    ("0 10 10 50 10 50 50", "coordinates must be divided by the image size"),
    ("0 0.1 0.1 0.5 0.1 0.5 nan", "y3 nan is not a finite number"),
    ("0 0.1 0.1 0.5 0.1 inf 0.5 0.9", "x3 inf is not a finite number"),
    ("0 0.1 0.1 0.5 0.1 0.5 0.5 nan", "confidence nan is not a finite number"),
    ("0 " + " ".join(["0.1 0.2"] * 12) + " nan 0.3", "x13 nan is not a finite number"),
    ("0 0.1 0.1 0.5 0.1 0.5 0.5 1.7", "the confidence (the last of an odd number of values) must be in [0, 1], "
                                      "got 1.7"),
])
def test_unusable_yolo_lines_are_refused_naming_them(line, message, tiny_root, tmp_path):
    ann = tiny_root / "annotations" / "val.json"
    images, cats = read_image_list(ann, tiny_root)
    im = next(iter(images.values()))
    labels = tmp_path / "labels"
    labels.mkdir()
    txt = labels / (im.path.stem + ".txt")
    txt.write_text("0 0.1 0.1 0.9 0.1 0.9 0.9\n" + line + "\n")
    with pytest.raises(InputError, match="^" + re.escape(f"{txt}: line 2: {message}")):
        read_yolo_labels(labels, images, cats, 0.0)
    txt.unlink()
    (labels / "stranger.txt").write_text("0 0.1 0.1 0.9 0.1 0.9 0.9\n")
    with pytest.raises(InputError, match="stranger.txt: names no image"):
        read_yolo_labels(labels, images, cats, 0.0)


def test_the_command_exits_2_on_a_bad_entry_and_writes_nothing(micro_checkpoint, tiny_root, tmp_path):
    ann = tiny_root / "annotations" / "val.json"
    res = tmp_path / "r.json"
    res.write_text(json.dumps([{"image_id": 123456, "segmentation": [[0, 0, 4, 0, 4, 4]]}]))
    out = tmp_path / "o.json"
    proc = run("--checkpoint", micro_checkpoint, "--ann", ann, "--images", tiny_root, "--visible", res, "--out", out)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == f"error: {res}: entry 0: image_id 123456 is not an image of the annotation file"
    assert not out.exists()


def docs_visible_block() -> str:
    """docs/train.md's lines that make visible_masks.npy (the block defining ``visible_masks``)."""
    section = (REPO / "docs" / "train.md").read_text().split("### Run an exported model", 1)[1]
    return next(b for b in re.findall(r"```python\n(.*?)```", section, re.S) if "def visible_masks(" in b)


def uncompressed(mask: np.ndarray) -> dict:
    flat = mask.flatten(order="F").astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flat, [1 - flat[-1]]])))
    return {"size": list(mask.shape), "counts": np.diff(np.concatenate([[0], edges])).tolist()}


def test_the_docs_lines_making_visible_masks_run(tiny_root, tmp_path, monkeypatch):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "dataset").symlink_to(tiny_root)
    (tmp_path / "vis.py").write_text(docs_visible_block())
    proc = subprocess.run([sys.executable, "vis.py"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    gt = COCO(str(tiny_root / "annotations" / "val.json"))
    im = gt.dataset["images"][0]
    h, w = im["height"], im["width"]
    anns = gt.loadAnns(gt.getAnnIds(imgIds=im["id"]))
    want = np.stack([decoded(a["visible_mask"], h, w) for a in anns])
    assert np.array_equal(np.load(tmp_path / "visible_masks.npy"), want)

    masks = [decoded(a["visible_mask"], h, w) for a in anns]
    results = [{"image_id": im["id"], "segmentation": uncompressed(masks[0]), "score": 0.9},
               {"image_id": im["id"], "segmentation": [[1, 1, 9, 1, 9, 9, 1, 9]], "score": 0.8},
               {"image_id": im["id"], "segmentation": anns[-1]["visible_mask"], "score": 0.1}]
    (tmp_path / "seg.json").write_text(json.dumps(results))
    monkeypatch.chdir(tmp_path)  # importing it runs its last lines again, in that folder
    sys.path.insert(0, str(tmp_path))
    try:
        vis = __import__("vis")
    finally:
        sys.path.remove(str(tmp_path))
    got = vis.visible_masks(str(tmp_path / "out/dataset/annotations/val.json"), im["file_name"], str(tmp_path / "seg.json"))
    assert got.shape == (2, h, w)  # the 0.1-score entry left out
    assert np.array_equal(got[0], masks[0]) and np.array_equal(got[1], decoded(results[1]["segmentation"], h, w))


@pytest.mark.parametrize("threshold", ["1.5", "-0.1", "nan"])
def test_a_score_threshold_outside_0_1_is_refused(threshold, micro_checkpoint, tiny_root, tmp_path, capsys):
    from pipeline.core.base.runner import run as run_command
    from train import predict

    code = run_command(predict.main, ["--checkpoint", str(micro_checkpoint), "--data", str(tiny_root), "--score-threshold",
                                      threshold, "--out", str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    assert code == 2 and f"error: --score-threshold: expected a score in [0, 1], got {float(threshold)}" in err
    assert not (tmp_path / "o.json").exists()
