"""One occlusion rule (pipeline/core/annotation/occlusion.py): the record writers, the checker's histogram,
the converters, the trainer's metrics, the predictor and the benchmark give the same masks the
same rate and the same bin, at the bin edges too (REFERENCE.md sections 1 and 3)."""

import json
import os
from collections import Counter

import numpy as np
import pytest

from benchmarks.occlusion_model import shares
from pipeline.core.annotation import occlusion
from pipeline.core.annotation.masks import ObjectMasks
from pipeline.core.checks.checks import check_dataset, check_occlusion_rate
from pipeline.core.folder.dataset import load_dataset
from pipeline.core.formats.convert import to_cocoa_cls, to_cocoa_regions
from train import metrics

H, W = 40, 50
# (occluded px, amodal px) -> (the dataset's bin, the evaluation's bin): the edges exactly at
# 0.1 %, 20 % and 50 % and a pixel either side of them.
CASES = {
    (0, 10): ("low", "non_occluded"),
    (1, 1001): ("low", "non_occluded"),
    (1, 1000): ("low", "non_occluded"),   # exactly 0.001: non-occluded (<= 0.1 %)
    (1, 999): ("low", "low"),
    (199, 1000): ("low", "low"),
    (1, 5): ("medium", "medium"),         # exactly 0.2: medium (20-50 %)
    (499, 1000): ("medium", "medium"),
    (1, 2): ("high", "high"),             # exactly 0.5: high (>= 50 %)
    (7, 7): ("high", "high"),             # 100 %
}


def _masks(occluded_px: int, amodal_px: int):
    flat = np.zeros(H * W, bool)
    flat[:amodal_px] = True
    amodal = flat.reshape(H, W)
    visible = amodal.copy()
    visible.flat[:occluded_px] = False
    return amodal, visible


def test_the_two_bin_sets_agree_but_for_the_non_occluded_bin():
    for r in np.linspace(0.0, 1.0, 2001).tolist() + [0.001, 0.2, 0.5]:
        d, e = occlusion.dataset_bin(r), occlusion.evaluation_bin(r)
        assert e == d or (e == "non_occluded" and d == "low"), r
    assert [name for name, _, _ in occlusion.OCCLUSION_BINS] == list(occlusion.EVALUATION_BINS[1:])
    assert metrics.BINS == occlusion.EVALUATION_BINS and metrics.occlusion_bin is occlusion.evaluation_bin


@pytest.fixture
def folder(tmp_path):
    """A dataset folder of one annotation per case, written with ``occlusion.mask_fields``."""
    images, anns = [], []
    for i, (k, n) in enumerate(CASES, start=1):
        amodal, visible = _masks(k, n)
        images.append({"id": i, "file_name": f"images/val/{i:06d}.png", "width": W, "height": H})
        anns.append({"id": i, "image_id": i, "category_id": 1, "iscrowd": 0,
                     **occlusion.mask_fields(amodal, visible), "order": 1})
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "val.json").write_text(json.dumps(
        {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "object"}]}))
    return tmp_path


def test_every_consumer_gives_the_same_rate_and_bin(folder):
    from train.predictor import Prediction

    data = json.loads((folder / "annotations" / "val.json").read_text())
    view = load_dataset(str(folder))
    cls = {a["id"]: a["occlude_rate"] for a in to_cocoa_cls(view, "val")["annotations"]}
    regions = {r["id"]: r["regions"][0]["occlude_rate"] for r in to_cocoa_regions(view, "val")["annotations"]}
    assert check_occlusion_rate(view) == []
    scores = []
    for ann, ((k, n), (dataset_bin, evaluation_bin)) in zip(data["annotations"], CASES.items()):
        amodal, visible = _masks(k, n)
        want = k / n
        pred = Prediction(amodal=amodal[None], occluded=(amodal & ~visible)[None], scores=np.ones(1),
                          boxes=[(0, 0, W, H)], visible=visible[None]).annotations(ann["image_id"], ann["id"])[0]
        score = metrics.score_instance(amodal, None, amodal, visible)
        scores.append(score)
        rates = {"written": ann["occlude_rate"], "written (UOAIS)": ann["occluded_rate"],
                 "masks": ObjectMasks(visible, amodal, amodal & ~visible).occlusion_rate,
                 "predictor": pred["occlude_rate"], "metrics": score.rate,
                 "cocoa-cls": cls[ann["id"]], "cocoa regions": regions[ann["image_id"]]}
        assert set(rates.values()) == {want}, (k, n, rates)
        assert occlusion.dataset_bin(want) == dataset_bin and metrics.occlusion_bin(want) == evaluation_bin, (k, n)
        assert {key: v for key, v in pred.items() if key in ann} == {key: v for key, v in ann.items() if key in pred}
    # The checker's histogram, the metrics' bin counts and the benchmark's shares: the same bins.
    report = check_dataset(str(folder), reproject_images=0)
    assert report.occlusion["val"] == dict(Counter(d for d, _ in CASES.values()))
    summary = metrics.summarise(scores)
    assert {b: summary["bins"][b]["count"] for b in metrics.BINS} == dict(Counter(e for _, e in CASES.values()))
    n = len(CASES)
    assert shares(np.array(report.rates["val"])) == tuple(100.0 * report.occlusion["val"][b] / n
                                                          for b, _, _ in occlusion.OCCLUSION_BINS)
    assert occlusion.dataset_bin_counts(report.rates["val"]) == report.occlusion["val"]
    assert os.listdir(folder) == ["annotations"]  # the checker and converters wrote nothing here
