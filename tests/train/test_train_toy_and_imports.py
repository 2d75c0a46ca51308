import subprocess
import sys
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from train.data.toy import make_toy_scene, visible_masks

REPO = Path(__file__).resolve().parents[2]


def test_toy_masks_are_consistent():
    rng = np.random.default_rng(0)
    for _ in range(10):
        rgb, amodal, kinds = make_toy_scene(rng, 64, 80)
        assert rgb.shape == (64, 80, 3) and rgb.dtype == np.uint8 and amodal.shape == (len(kinds), 64, 80)
        visible = visible_masks(amodal)
        assert not (visible & ~amodal).any()
        assert (visible.sum(axis=0) <= 1).all()  # visible masks are disjoint
        assert visible[-1].sum() == amodal[-1].sum()  # the front shape is fully visible


def test_toy_export_reads_through_pycocotools(tiny_root):
    coco = COCO(str(tiny_root / "annotations" / "train.json"))
    ann = coco.dataset["annotations"][0]
    amodal = coco.annToMask(ann).astype(bool)
    visible = mask_utils.decode({"size": ann["visible_mask"]["size"], "counts": ann["visible_mask"]["counts"].encode()}).astype(bool)
    assert not (visible & ~amodal).any()
    assert abs(ann["occlude_rate"] - (amodal & ~visible).sum() / amodal.sum()) < 1e-9
    assert (tiny_root / coco.imgs[ann["image_id"]]["file_name"]).is_file()


def test_train_never_imports_bpy():
    code = "import sys; sys.modules['bpy'] = None; import train.fit, train.evaluate, train.predict, train.engine, train.data.toy"
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_shipped_configs_load():
    from train.config import load_config

    paths = sorted((REPO / "train" / "configs").glob("*.toml"))
    assert {p.stem for p in paths} >= {"toy", "cocoa", "synthetic", "kins"}
    for p in paths:
        load_config(p)
