import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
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


def test_a_toy_write_that_fails_part_way_leaves_no_partial_or_stale_split_file(tmp_path, monkeypatch):
    """The serializer fails on the last split's last instance, after every image was replaced: no
    half-written file, no temporary, and no split file beside images it does not describe."""
    from pipeline.core.base.fileio import TMP_PREFIX, read_json
    from train.data import toy

    out = toy.export_toy_dataset(tmp_path / "set", {"train": 3, "val": 2}, seed=1, size=32)
    old_val = (out / "annotations" / "val.json").read_bytes()
    real, calls = toy.mask_fields, []

    def unserialisable_at_the_end(amodal, visible):
        calls.append(1)
        fields = real(amodal, visible)
        return {**fields, "area": object()} if len(calls) == total else fields

    total = sum(len(read_json(str(out / "annotations" / f"{s}.json"))["annotations"]) for s in ("train", "val"))
    monkeypatch.setattr(toy, "mask_fields", unserialisable_at_the_end)
    with pytest.raises(TypeError, match="not JSON serializable"):
        toy.export_toy_dataset(out, {"train": 3, "val": 2}, seed=1, size=32)
    assert not [p for p in out.rglob("*") if p.name.startswith(TMP_PREFIX)]
    assert not (out / "annotations" / "val.json").exists()  # the old one went before its images were replaced
    read_json(str(out / "annotations" / "train.json"))  # whole: written before the failure
    monkeypatch.undo()
    again = toy.export_toy_dataset(out, {"train": 3, "val": 2}, seed=1, size=32)
    assert (again / "annotations" / "val.json").read_bytes() == old_val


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
