import numpy as np
import pytest
import torch

from train.data.crop import CropSpec, crop_box, paste_back
from train.metrics import iou, occlusion_bin, occlusion_rate, score_instance, summarise, visible_coverage


def box_mask(y0, y1, x0, x1, shape=(10, 10)):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_iou_hand_computed_and_empty_union():
    a, b = box_mask(0, 4, 0, 4), box_mask(2, 6, 2, 6)  # 16 px each, overlap 4
    assert iou(a, b) == pytest.approx(4 / 28)
    assert iou(a, a) == 1.0
    empty = np.zeros((10, 10), bool)
    assert iou(empty, empty) == 1.0
    assert iou(a, empty) == 0.0


def test_visible_coverage_is_not_an_iou():
    amodal = box_mask(0, 4, 0, 8)  # 32 px
    visible = box_mask(0, 4, 0, 4)  # 16 px
    pred = box_mask(0, 2, 0, 8)  # covers 8 px of visible
    assert visible_coverage(pred, visible, amodal) == pytest.approx(8 / 16)
    assert visible_coverage(amodal, visible, amodal) == 1.0
    assert visible_coverage(pred, np.zeros_like(pred), amodal) == 1.0


def test_occlusion_rate_and_bins():
    amodal, visible = box_mask(0, 10, 0, 10), box_mask(0, 10, 0, 7)
    assert occlusion_rate(amodal, visible) == pytest.approx(0.3)
    assert occlusion_rate(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 0.0
    assert [occlusion_bin(r) for r in (0.0, 0.001, 0.0011, 0.1999, 0.2, 0.4999, 0.5, 1.0)] == [
        "non_occluded", "non_occluded", "low", "low", "medium", "medium", "high", "high"]


def test_single_and_dual_occluded_iou():
    amodal, visible = box_mask(0, 4, 0, 8), box_mask(0, 4, 0, 4)  # occluded = cols 4..7, 16 px
    pred = box_mask(0, 4, 0, 6)  # predicts cols 0..5: occluded part cols 4..5 = 8 px
    single = score_instance(pred, None, amodal, visible)
    assert single.iou_amodal == pytest.approx(24 / 32)
    assert single.iou_occluded == pytest.approx(8 / 16)
    assert single.rate == pytest.approx(0.5)
    head = box_mask(0, 4, 4, 8)  # the dual head's own occluded output, exact
    dual = score_instance(pred, head, amodal, visible)
    assert dual.iou_occluded == 1.0
    c2f = score_instance(pred, head, amodal, visible, protocol="c2f")
    assert c2f.iou_occluded == pytest.approx(8 / 16)  # C2F always uses P and not V
    with pytest.raises(ValueError, match="protocol"):
        score_instance(pred, None, amodal, visible, protocol="kins")


def test_summary_averages_occluded_only_over_occluded_instances():
    amodal = box_mask(0, 4, 0, 8)
    occluded = score_instance(box_mask(0, 4, 0, 6), None, amodal, box_mask(0, 4, 0, 4))  # O iou 0.5
    clean = score_instance(box_mask(0, 4, 0, 9), None, amodal, amodal)  # non-occluded, spills 4 px
    assert clean.iou_occluded == 0.0 and clean.rate == 0.0
    s = summarise([occluded, clean])
    assert s["n_instances"] == 2 and s["n_occluded"] == 1
    assert s["mIoU_O"] == pytest.approx(50.0)
    assert s["mIoU_A"] == pytest.approx(100 * (0.75 + 32 / 36) / 2, abs=1e-3)
    assert s["bins"]["non_occluded"]["count"] == 1 and s["bins"]["high"]["count"] == 1
    assert s["bins"]["low"]["mIoU_O"] is None and s["bins"]["low"]["count"] == 0
    assert s["bins"]["high"]["share"] == 50.0
    assert summarise([occluded, clean], "c2f")["mIoU_V"] is None


def test_crop_box_conventions():
    # pad 0.2 of a 50x20 box: int(10), int(4) on each side, clipped to the image.
    assert crop_box((10, 10, 50, 20), CropSpec(224, 0.2), 100, 100) == (0, 6, 70, 34)
    assert crop_box((40, 40, 20, 10), CropSpec(224, 0.0, 2.0), 100, 100) == (30, 35, 70, 55)
    assert crop_box((90, 90, 20, 20), CropSpec(224, 0.2), 100, 100) == (86, 86, 100, 100)


def test_paste_back_places_bilinear_map_in_zero_canvas():
    prob = torch.full((16, 16), 0.9)
    full = paste_back(prob, (2, 3, 10, 7), 12, 20)
    assert full.shape == (12, 20)
    assert torch.allclose(full[3:7, 2:10], torch.tensor(0.9))
    assert full.sum().item() == pytest.approx(0.9 * 32, rel=1e-5)
    ramp = torch.linspace(0, 1, 16).repeat(16, 1)
    half = paste_back(ramp, (0, 0, 8, 8), 8, 8) > 0.5
    assert half[:, :4].sum() == 0 and half[:, 4:].all()
