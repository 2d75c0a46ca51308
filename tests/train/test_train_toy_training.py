"""Done-when 3: a small model trained on the toy set beats "amodal = visible" on held-out data."""

import json

import pytest

from train.config import load_config
from train.data import load_annotations, resolve_split
from train.engine import Trainer
from train.predictor import Predictor
from train.scoring import score_split


@pytest.mark.slow
def test_small_model_beats_amodal_equals_visible(toy_root, tmp_path):
    cfg = load_config(None, [
        "model.name=vita_single_micro", f'data.root="{toy_root}"', "data.crop_size=64", "data.num_workers=0",
        "augment.enabled=false", "optim.lr=3e-3", "optim.batch_size=16", "optim.warmup_steps=20",
        "optim.clip_grad=1.0", "train.max_steps=300", "train.log_every=50", "train.eval_every=150",
        f'train.out_dir="{tmp_path / "run"}"', "train.ckpt_every=150",
    ])
    trainer = Trainer(cfg, log=False)
    last = trainer.fit()
    trainer.close()

    val = load_annotations(*resolve_split(toy_root, "val"))
    baseline = score_split(val, None)
    model = score_split(val, Predictor.from_checkpoint(last, "cpu"))
    assert baseline["n_occluded"] > 40
    assert baseline["mIoU_O"] == 0.0 and baseline["mIoU_V"] == 100.0
    assert model["mIoU_A"] > baseline["mIoU_A"] + 2.0, (model, baseline)
    assert model["mIoU_O"] > baseline["mIoU_O"] + 20.0, (model, baseline)

    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    train_losses = [r["loss"] for r in log if r["kind"] == "train"]
    assert train_losses[-1] < train_losses[0]
    assert [r["step"] for r in log if r["kind"] == "val"] == [150, 300]
    assert (tmp_path / "run" / "curves.png").stat().st_size > 1000
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == ["step_0000150.pt", "step_0000300.pt"]
