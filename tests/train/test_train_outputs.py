"""No trainer command writes over one of its own inputs, or over a checkpoint, a COCO file or a
dataset folder's file it did not make, without ``--force`` (issue 35): each is refused in one
line, exit 2, before any work, and the file stays byte-identical.

The guard is ``pipeline.core.base.runner.check_output_file`` / ``check_output_folder``; inputs are
compared as files, so a symlink or a hard link to an input is that input.
"""

import json
import os
import shutil

import pytest
import torch

from support import one_error_line

from pipeline.core.base import runner
from pipeline.core.base.runner import run
from train import evaluate, experiment, export, fit, predict
from train.config import config_from_dict, dump_toml
from train.data import toy


def refused(capsys, main, *args) -> str:
    code = run(main, [str(a) for a in args])
    err = capsys.readouterr().err
    assert code == 2, err[-3000:]
    return one_error_line(err)


def snapshot(*paths) -> dict:
    return {str(p): p.read_bytes() for p in paths}


@pytest.fixture
def ckpt(micro_checkpoint, tmp_path):
    dst = tmp_path / "ck.pt"
    shutil.copyfile(micro_checkpoint, dst)
    return dst


def test_export_refuses_its_checkpoint_as_out_also_through_a_symlink_or_a_hard_link(ckpt, tmp_path, capsys):
    (tmp_path / "link.pt").symlink_to(ckpt)
    os.link(ckpt, tmp_path / "hard.pt")
    before = snapshot(ckpt)
    for out in (ckpt, tmp_path / "link.pt", tmp_path / "hard.pt"):
        line = refused(capsys, export.main, "--checkpoint", ckpt, "--out", out, "--no-verify")
        assert f"--out {out}" in line and "--checkpoint input" in line and "--force" in line
    line = refused(capsys, export.main, "--checkpoint", ckpt, "--out", tmp_path / "m.onnx", "--int8", ckpt)
    assert f"--int8 {ckpt}" in line and "--checkpoint input" in line
    assert snapshot(ckpt) == before and (tmp_path / "link.pt").is_symlink()


def test_export_refuses_another_checkpoint_as_out(ckpt, micro_checkpoint, tmp_path, capsys):
    other = tmp_path / "other.pt"
    shutil.copyfile(micro_checkpoint, other)
    legacy = tmp_path / "legacy.pth"  # torch.save's pre-zip format: a checkpoint all the same
    torch.save({"model": {}}, legacy, _use_new_zipfile_serialization=False)
    before = snapshot(other, legacy)
    for out in (other, legacy):
        line = refused(capsys, export.main, "--checkpoint", ckpt, "--out", out, "--no-verify")
        assert "holds a PyTorch checkpoint, which this command did not write" in line
    assert snapshot(other, legacy) == before


def test_predict_refuses_its_checkpoint_and_the_datasets_split_file(ckpt, tiny_copy, tmp_path, capsys):
    val = tiny_copy / "annotations" / "val.json"
    image = tiny_copy / json.loads(val.read_text())["images"][0]["file_name"]
    before = snapshot(ckpt, val, image)
    common = ["--checkpoint", ckpt, "--data", tiny_copy, "--device", "cpu"]
    line = refused(capsys, predict.main, *common, "--out", ckpt)
    assert f"--out {ckpt}: is the --checkpoint input" in line
    line = refused(capsys, predict.main, *common, "--out", val)
    assert f"--out {val}: is the --data input" in line  # the split it reads
    line = refused(capsys, predict.main, *common, "--split", "train", "--out", val)
    assert "holds a COCO annotation file, which this command did not write" in line  # a split it does not read
    line = refused(capsys, predict.main, *common, "--out", image)
    assert f"is part of the dataset folder {tiny_copy}" in line
    assert snapshot(ckpt, val, image) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.pt", "data"]


def test_predict_refuses_its_segmenter_file_and_replaces_its_own_results(ckpt, tiny_copy, tmp_path, capsys):
    val = tiny_copy / "annotations" / "val.json"
    dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["visible_mask"],
             "score": 0.5} for a in json.loads(val.read_text())["annotations"]]
    visible = tmp_path / "segmenter.json"
    visible.write_text(json.dumps(dets))
    before = snapshot(visible)
    common = ["--checkpoint", ckpt, "--ann", val, "--images", tiny_copy, "--device", "cpu", "--visible", visible]
    line = refused(capsys, predict.main, *common, "--out", visible)
    assert "is the --visible input" in line
    assert snapshot(visible) == before
    # a results file inside the dataset's annotations/ folder is this command's own kind: rewritten
    out = tiny_copy / "annotations" / "val_amodal.json"
    for _ in range(2):
        assert run(predict.main, [str(a) for a in common] + ["--out", str(out)]) == 0, capsys.readouterr().err
    assert len(json.loads(out.read_text())) == len(dets)
    assert run(predict.main, [str(a) for a in common] + ["--out", str(visible), "--force"]) == 0
    assert snapshot(visible) != before


def test_predict_refuses_one_of_its_yolo_label_files(ckpt, tiny_copy, tmp_path, capsys):
    labels = tmp_path / "labels"
    labels.mkdir()
    im = json.loads((tiny_copy / "annotations" / "val.json").read_text())["images"][0]
    txt = labels / (os.path.splitext(os.path.basename(im["file_name"]))[0] + ".txt")
    txt.write_text("0 0.1 0.1 0.5 0.1 0.5 0.5 0.9\n")
    line = refused(capsys, predict.main, "--checkpoint", ckpt, "--data", tiny_copy, "--yolo", labels,
                   "--device", "cpu", "--out", txt)
    assert f"--out {txt}: is the --yolo input" in line
    assert txt.read_text() == "0 0.1 0.1 0.5 0.1 0.5 0.5 0.9\n"


def test_evaluate_refuses_a_split_file_and_a_checkpoint_as_its_report(ckpt, tiny_copy, capsys):
    train_split = tiny_copy / "annotations" / "train.json"
    before = snapshot(ckpt, train_split)
    for out, says in ((train_split, "holds a COCO annotation file"), (ckpt, "is the --checkpoint input")):
        line = refused(capsys, evaluate.main, "--checkpoint", ckpt, "--data", tiny_copy, "--device", "cpu", "--out", out)
        assert says in line
        assert "mIoU" not in capsys.readouterr().out
    assert snapshot(ckpt, train_split) == before


def _cfg(path, root, out, **model) -> str:
    data = {"model": {"name": "vita_dual_micro", **model},
            "data": {"root": str(root), "crop_size": 32, "num_workers": 0},
            "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
            "train": {"out_dir": str(out), "max_steps": 1, "eval_every": -1}}
    config_from_dict(data, str(path))
    path.write_text(dump_toml(data))
    return str(path)


def test_fit_refuses_a_run_folder_over_its_dataset_or_its_inputs(ckpt, tiny_copy, tmp_path, capsys):
    before = snapshot(*sorted(p for p in tiny_copy.rglob("*") if p.is_file()))
    line = refused(capsys, fit.main, "--config", _cfg(tmp_path / "c.toml", tiny_copy, tiny_copy))
    assert f"train.out_dir {tiny_copy}: is the data.root input" in line
    sub = tiny_copy / "annotations"
    line = refused(capsys, fit.main, "--config", _cfg(tmp_path / "c.toml", tiny_copy, sub))
    assert f"is part of the dataset folder {tiny_copy}" in line
    assert snapshot(*sorted(p for p in tiny_copy.rglob("*") if p.is_file())) == before
    # the initial weights are where the run would write its own checkpoint
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    init = run_dir / "checkpoints" / "cocoa.pt"
    shutil.copyfile(ckpt, init)
    line = refused(capsys, fit.main, "--config", _cfg(tmp_path / "c.toml", tiny_copy, run_dir), "--init-from", init)
    assert f"would write in {run_dir / 'checkpoints'}, which holds the model.init_from input" in line
    # a new run's config.toml over the config it reads
    cfg = _cfg(run_dir / "config.toml", tiny_copy, run_dir)
    text = open(cfg).read()
    line = refused(capsys, fit.main, "--config", cfg)
    assert "would replace" in line and "config.toml, which is the --config input" in line
    assert open(cfg).read() == text and not (run_dir / "last.pt").exists()


def test_experiment_refuses_its_dataset_as_out(tiny_copy, tmp_path, capsys):
    cfg = _cfg(tmp_path / "c.toml", tiny_copy, tmp_path / "run")
    line = refused(capsys, experiment.main, "--dataset", tiny_copy, "--train-config", cfg, "--out", tiny_copy)
    assert f"--out {tiny_copy}: is the --dataset input" in line
    assert not (tiny_copy / "experiment.json").exists()


def test_toy_refuses_a_dataset_it_did_not_make_and_rewrites_its_own(tiny_copy, tmp_path, capsys):
    assert run(toy.main, ["--out", str(tiny_copy), "--train", "2", "--val", "1", "--size", "32"]) == 0  # a toy set
    rendered = tmp_path / "rendered"
    (rendered / "records" / "train").mkdir(parents=True)
    (rendered / "config.toml").write_text("# a rendered dataset's preset\n")
    line = refused(capsys, toy.main, "--out", rendered, "--train", "2", "--val", "1", "--size", "32")
    assert f"--out {rendered}: is the dataset folder {rendered}, which this command did not write" in line
    assert sorted(p.name for p in rendered.iterdir()) == ["config.toml", "records"]
    assert run(toy.main, ["--out", str(rendered), "--train", "2", "--val", "1", "--size", "32", "--force"]) == 0


def test_content_recognisers(tmp_path):
    (tmp_path / "coco.json").write_text(json.dumps({"info": {}, "images": [], "annotations": []}))
    (tmp_path / "results.json").write_text(json.dumps([{"image_id": 1, "segmentation": {}}]))
    (tmp_path / "report.json").write_text(json.dumps({"dataset": "x", "unreadable": ['"images": [']}))
    assert runner.is_coco_file(str(tmp_path / "coco.json"))
    assert not runner.is_coco_file(str(tmp_path / "results.json"))
    assert not runner.is_coco_file(str(tmp_path / "report.json"))  # the key inside a string is not a key
    torch.save({"w": torch.zeros(2)}, tmp_path / "w.pt")
    assert runner.is_torch_checkpoint(str(tmp_path / "w.pt")) and not runner.is_torch_checkpoint(str(tmp_path / "coco.json"))
    root = tmp_path / "ds"
    (root / "images" / "train").mkdir(parents=True)
    (root / "fingerprint.json").write_text("{}")
    assert runner.dataset_part(str(root / "images" / "train" / "1.png")) == str(root.resolve())
    assert runner.dataset_part(str(root / "eval.json")) is None  # beside the dataset, not part of it
    assert runner.dataset_part(str(root / "fingerprint.json")) == str(root.resolve())
    assert runner.dataset_part(str(root / "depth_sensor" / "train" / "1.png")) == str(root.resolve())  # any folder
    assert runner.dataset_part(str(root)) == str(root.resolve())
    assert runner.dataset_part(str(tmp_path / "elsewhere")) is None
