"""RGB-D input (issue 34 item 7): depth channels, their normalisation, the model step, the
checkpoint's input channels through evaluate / predict / export, and the refusals."""

import json

import numpy as np
import pytest
import torch

from train.checkpoint import read_torch_file
from train.config import load_config
from train.data import CropDataset, CropSpec, load_annotations, resolve_split
from train.data.augment import AugmentSpec
from train.data.depth import DEPTH_CLIP, DEPTH_UNIT_M, crop_depth, image_depth_m, input_channels, normalise_depth
from train.data.toy import export_toy_dataset
from train.engine import Trainer
from train.errors import InputError
from train.models import build_model, load_encoder_weights, load_matching_weights
from train.models.pretrained import adapt_patch_embed
from train.predictor import Predictor
from train.scoring import score_split


@pytest.fixture(scope="module")
def depth_root(tmp_path_factory):
    """A tiny toy set with ideal and sensor-like depth (64 px images)."""
    return export_toy_dataset(tmp_path_factory.mktemp("toy_depth"), {"train": 10, "val": 4}, seed=5, size=64, depth=True)


def _cfg(root, out, *extra):
    return load_config(None, [
        "model.name=vita_dual_micro", f'data.root="{root}"', "data.crop_size=32", "data.num_workers=0",
        "optim.batch_size=4", "optim.warmup_steps=0", "optim.lr=1e-3", "optim.clip_grad=0",
        "train.max_steps=2", "train.eval_every=-1", "train.device=cpu", f'train.out_dir="{out}"', *extra])


def test_depth_channels_are_relative_to_the_visible_part_and_mask_holes():
    depth = np.full((8, 8), 0.80, np.float32)
    depth[2:6, 2:6] = 0.70  # the instance, 10 cm above the floor
    depth[2, 2] = 0.0  # a hole
    depth[0, :] = 0.10  # a surface far nearer: clipped
    visible = np.zeros((8, 8), bool)
    visible[2:6, 2:6] = True
    rel, valid = normalise_depth(depth, visible)
    assert valid[2, 2] == 0 and rel[2, 2] == 0  # a hole is no surface at the reference depth
    assert valid.sum() == 63
    assert np.allclose(rel[3:6, 3:6], 0)  # the visible part's median is the reference
    assert np.allclose(rel[7, 7], (0.80 - 0.70) / DEPTH_UNIT_M)  # the floor, 10 cm behind: +1
    assert np.allclose(rel[0, :], -DEPTH_CLIP)
    # Shifting the whole scene (another camera height) changes nothing the network sees.
    shifted = np.where(depth > 0, depth + 0.25, 0).astype(np.float32)
    assert np.allclose(normalise_depth(shifted, visible), (rel, valid), atol=1e-5)
    # No valid depth under the mask: the crop's median; none at all: both channels zero.
    assert normalise_depth(np.where(visible, 0, depth).astype(np.float32), visible)[1].sum() == 64 - 16
    assert not normalise_depth(np.zeros((8, 8), np.float32), visible).any()


def test_depth_crop_is_nearest_never_blending_an_edge_or_a_hole():
    depth = np.zeros((40, 40), np.float32)
    depth[:, 20:] = 0.5
    depth[10:30, 5:15] = 0.7
    out = crop_depth(depth, (3, 3, 37, 37), 64)
    assert out.shape == (64, 64)
    assert set(np.unique(out)) <= set(np.unique(depth))


def test_rgbd_items_keep_the_rgb_items_and_flip_depth_with_the_image(depth_root):
    data = load_annotations(*resolve_split(depth_root, "train"))
    crop = CropSpec(32)
    aug = AugmentSpec(hflip=0.5, color_jitter=0.2, mask_morph=0.3, box_jitter=0.05)
    rgb = CropDataset(data, crop, aug, cache_mb=16)
    rgbd = CropDataset(data, crop, aug, cache_mb=16, depth="ideal")
    for key in [(i, 100 + i) for i in range(6)]:
        a, b = rgb[key], rgbd[key]
        assert a["input"].shape == (4, 32, 32) and b["input"].shape == (6, 32, 32)
        assert torch.equal(a["input"], b["input"][:4]) and torch.equal(a["amodal"], b["amodal"])
    flip = CropDataset(data, crop, AugmentSpec(hflip=1.0, color_jitter=0, mask_morph=0), depth="sensor")
    plain = CropDataset(data, crop, None, depth="sensor")
    for i in range(4):
        assert torch.equal(flip[(i, 7)]["input"][4:], plain[i]["input"][4:].flip(-1))
    # The validity channel is the sensor's: its holes (PNG value 0) are the zeros.
    info = data.images[data.instances[0].image_id]
    assert (image_depth_m(info, "sensor") == 0).any() and (image_depth_m(info, "ideal") > 0).all()


def test_an_rgb_model_starts_an_rgbd_model_where_it_was(tmp_path):
    torch.manual_seed(0)
    rgb = build_model("vita_dual_micro", 32).eval()
    torch.save({"model": rgb.state_dict()}, tmp_path / "rgb.pt")
    rgbd = build_model("vita_dual_micro", 32, in_chans=6).eval()
    report = load_matching_weights(rgbd, tmp_path / "rgb.pt")
    assert "encoder.patch_embed.proj.weight" in report.adapted and not report.mismatched
    x = torch.randn(3, 4, 32, 32)
    depth = torch.randn(3, 2, 32, 32)
    with torch.no_grad():
        a, b = rgb(x), rgbd(torch.cat([x, depth], 1))
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)
    # MAE / timm (3 channels): the mask channel is the RGB mean, the depth channels zero.
    w = torch.randn(96, 3, 16, 16)
    six = adapt_patch_embed(w, 6)
    assert torch.equal(six[:, :3], w) and torch.allclose(six[:, 3], w.mean(1)) and not six[:, 4:].any()
    torch.save({"model": {"patch_embed.proj.weight": w}}, tmp_path / "mae.pt")
    assert "patch_embed.proj.weight" in load_encoder_weights(rgbd.encoder, tmp_path / "mae.pt").adapted


def test_rgbd_training_step_checkpoint_and_evaluation(depth_root, tmp_path):
    (tmp_path / "rgb").mkdir()
    base = Trainer(_cfg(depth_root, tmp_path / "rgb", "train.max_steps=1"), log=False)
    rgb_last = base.fit()
    base.close()
    trainer = Trainer(_cfg(depth_root, tmp_path / "run", "data.depth=sensor", f'model.init_from="{rgb_last}"'), log=False)
    zero = trainer.model.encoder.patch_embed.proj.weight[:, 4:].detach().clone()
    assert not zero.any()  # from the RGB checkpoint: depth filters start at zero
    last = trainer.fit()
    trainer.close()
    ckpt = read_torch_file(last)
    assert ckpt["input_channels"] == input_channels("sensor") == ["R", "G", "B", "visible", "depth", "depth_valid"]
    assert ckpt["model"]["encoder.patch_embed.proj.weight"].shape[1] == 6
    assert ckpt["model"]["encoder.patch_embed.proj.weight"][:, 4:].abs().sum() > 0  # depth got gradients
    predictor = Predictor.from_checkpoint(last, "cpu")
    assert predictor.takes_depth and predictor.depth_source == "sensor"
    val = load_annotations(*resolve_split(depth_root, "val"))
    for source in ("sensor", "ideal"):
        result = score_split(val, predictor, depth=source)
        assert result["n_instances"] == len(val.instances)
    info = val.images[val.instances[0].image_id]
    from train.data import read_rgb

    rgb_image, vis = read_rgb(info.path), val.masks(0)[1][None]
    with pytest.raises(ValueError, match="RGB-D"):
        predictor.predict(rgb_image, vis)
    with pytest.raises(ValueError, match="RGB only"):
        Predictor.from_checkpoint(rgb_last, "cpu").predict(rgb_image, vis, depth=image_depth_m(info, "ideal"))


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_rgbd_commands_carry_the_depth_input(depth_root, tmp_path, capsys):
    from train import evaluate, export, predict

    cfg = _cfg(depth_root, tmp_path / "run", "data.depth=ideal", "train.max_steps=1")
    trainer = Trainer(cfg, log=False)
    last = trainer.fit()
    trainer.close()
    onnx = tmp_path / "m.onnx"
    export.main(["--checkpoint", str(last), "--out", str(onnx)])  # verifies ORT == PyTorch on 6-channel crops
    from train.contract import read_contract

    c = read_contract(onnx)
    assert c["input_channels"][4:] == ["depth", "depth_valid"] and c["input_shape"][1] == 6
    assert c["depth_source"] == "ideal" and c["depth_unit_m"] == DEPTH_UNIT_M
    result = evaluate.main(["--checkpoint", str(last), "--checkpoint", str(onnx), "--data", str(depth_root),
                            "--depth", "sensor", "--out", str(tmp_path / "eval.json")])
    rows = [r for k, r in result["results"].items() if k != "amodal = visible"]
    assert abs(rows[0]["mIoU_A"] - rows[1]["mIoU_A"]) < 0.5  # ONNX Runtime scores as PyTorch does
    # predict: the entries' own depth, then a folder of depth images named by stem: the same input.
    predict.main(["--checkpoint", str(onnx), "--data", str(depth_root), "--out", str(tmp_path / "a.json")])
    folder = tmp_path / "depth_images"
    folder.mkdir()
    for p in (depth_root / "depth" / "val").iterdir():
        (folder / p.name).write_bytes(p.read_bytes())
    predict.main(["--checkpoint", str(last), "--data", str(depth_root), "--depth-images", str(folder),
                  "--out", str(tmp_path / "b.json")])
    a, b = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "b.json").read_text())
    assert len(a) == len(b) > 0
    assert [r["segmentation"] for r in a] == [r["segmentation"] for r in b]


def test_depth_is_refused_where_there_is_none(depth_root, tmp_path, tiny_root):
    with pytest.raises(InputError, match=r"data.depth ideal: image \d+ .* has no depth_file"):
        Trainer(_cfg(tiny_root, tmp_path / "a", "data.depth=ideal"), log=False)
    # COCOA-cls (and KINS) carry no depth: said as such.
    coco = json.loads((depth_root / "annotations" / "train.json").read_text())
    for ann in coco["annotations"]:
        for key in ("inmodal_seg", "inmodal_bbox", "occluded_mask"):
            ann.pop(key, None)
    (depth_root / "cocoa.json").write_text(json.dumps(coco))
    with pytest.raises(InputError, match="data.depth sensor: cocoa_cls annotations .* carry no depth"):
        Trainer(_cfg(depth_root, tmp_path / "b", "data.depth=sensor", f'data.train_ann="{depth_root / "cocoa.json"}"',
                     f'data.train_images="{depth_root}"', 'data.val_split=""'), log=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # refused before any write


@pytest.mark.slow  # six trainer / evaluator processes: the docs' RGB-D table command, end to end
def test_experiment_grows_a_depth_table(depth_root, tiny_root, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from train.config import dump_toml

    repo = Path(__file__).resolve().parents[2]
    cfg = tmp_path / "t.toml"
    cfg.write_text(dump_toml({"model": {"name": "vita_dual_micro"}, "data": {"crop_size": 32, "num_workers": 0},
                              "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
                              "train": {"max_steps": 1, "eval_every": -1, "threads": 1}}))

    def experiment(*args):
        return subprocess.run([sys.executable, "-m", "train.experiment", "--train-config", str(cfg), *args],
                              cwd=repo, capture_output=True, text=True, timeout=1800)

    out = tmp_path / "exp"
    proc = experiment("--dataset", str(depth_root), "--out", str(out), "--depth-inputs", "none,ideal,sensor")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rd = out / "report"
    table = (rd / "depth_table.md").read_text()
    for label, name, channels in (("RGB", "eval.json", 4), ("RGB + ideal depth", "eval_ideal.json", 6),
                                  ("RGB + sensor depth", "eval_sensor.json", 6)):
        model = next(r for k, r in json.loads((rd / name).read_text())["results"].items() if k != "amodal = visible")
        assert f"| {label} | " in table and f"| {model['mIoU_A']:.2f} | {model['mIoU_V']:.2f} | {model['mIoU_O']:.2f} |" in table
        train_dir = out / ("train" if channels == 4 else f"train_{name[5:-5]}")
        assert len(read_torch_file(train_dir / "last.pt")["input_channels"]) == channels
    assert "Sensor depth of the val images" in table and "% of the pixels invalid" in table  # the sensor row's depth
    assert "## Depth as input" in (rd / "README.md").read_text()
    assert "--depth-inputs none,ideal,sensor" in (rd / "commands.sh").read_text()
    state = json.loads((out / "experiment.json").read_text())["stages"]
    assert {"train", "train ideal", "train sensor", "evaluate", "evaluate ideal", "evaluate sensor"} <= set(state)
    # Refused before any work: sensor depth of an export that has none; a profile with --dataset.
    for args, message in ((["--dataset", str(tiny_root), "--depth-inputs", "sensor"], "has no sensor depth"),
                          (["--dataset", str(depth_root), "--depth-inputs", "sensor", "--sensor-profile", "x"],
                           "with --dataset the export's own sensor depth"),
                          (["--dataset", str(depth_root), "--depth-inputs", "rgb"], "--depth-inputs rgb")):
        proc = experiment(*args, "--out", str(tmp_path / "refused"))
        assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "refused").exists()


def test_sensor_depth_stats_count_invalid_pixels_and_the_error_where_both_have_depth(tmp_path):
    """The report's per-profile line (invalid share, median error where valid) from known PNGs."""
    import cv2

    from train.report import sensor_depth_line, sensor_depth_stats

    root = export_toy_dataset(tmp_path / "toy", {"train": 2, "val": 2}, seed=3, size=64, depth=True)
    images = json.loads((root / "annotations" / "val.json").read_text())["images"]
    for im in images:
        scale = im["depth_scale_mm"]
        ideal = np.full((im["height"], im["width"]), round(500 / scale), np.uint16)
        ideal[:, :4] = 0  # no ideal depth there (the sensor's value is not compared)
        sensor = ideal + np.uint16(round(3 / scale))
        sensor[:16] = 0  # a quarter of the rows invalid
        sensor[16:20] = ideal[16:20] + np.uint16(round(20 / scale))  # 4 rows 2 cm off
        sensor[:, :4] = 7
        cv2.imwrite(str(root / im["depth_file"]), ideal)
        cv2.imwrite(str(root / im["depth_sensor_file"]), sensor)
    stats = sensor_depth_stats(root)
    h, w = images[0]["height"], images[0]["width"]
    compared = (h - 16) * (w - 4)
    assert stats["images"] == 2
    assert stats["invalid_%"] == pytest.approx(100 * 16 * (w - 4) / (h * w))
    assert stats["median_error_mm"] == pytest.approx(3, abs=images[0]["depth_scale_mm"])
    assert stats["over_1cm_%"] == pytest.approx(100 * 4 * (w - 4) / compared)
    line = sensor_depth_line("tof x", stats)
    assert line.startswith("tof x: ") and f"{stats['invalid_%']:.1f} % of the pixels invalid" in line
    assert sensor_depth_stats(export_toy_dataset(tmp_path / "rgb", {"train": 1, "val": 1}, seed=3, size=64)) is None
