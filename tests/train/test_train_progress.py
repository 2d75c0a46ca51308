"""Progress lines: steps/s and an ETA that counts the validations still to come."""

import json

from train.config import load_config
from train.engine import Trainer
from train.logs import format_duration


def test_progress_lines_carry_steps_per_second_and_an_eta(tiny_root, tmp_path, capsys):
    sets = [f'data.root="{tiny_root}"', f'train.out_dir="{tmp_path / "run"}"', 'model.name="vita_dual_micro"',
            "data.crop_size=32", "data.num_workers=0", "optim.batch_size=4", "optim.warmup_steps=1",
            "train.max_steps=6", "train.log_every=1", "train.eval_every=3", "train.threads=1", "train.ckpt_every=100"]
    trainer = Trainer(load_config(None, sets))
    trainer.fit()
    recs = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    train = {r["step"]: r for r in recs if r["kind"] == "train"}
    vals = {r["step"]: r for r in recs if r["kind"] == "val"}
    assert sorted(train) == [1, 2, 3, 4, 5, 6] and sorted(vals) == [3, 6]
    assert all(r["steps_per_s"] > 0 and r["eta_s"] is not None for r in train.values())
    # after step 3's validation the ETA holds one more (step 6's) of its duration; at the last
    # step nothing but that validation is left
    v3 = vals[3]["seconds"]
    assert v3 > 0 and train[4]["eta_s"] >= v3 - 0.1
    assert abs(train[6]["eta_s"] - v3) <= 0.1
    out = capsys.readouterr().out
    assert f"steps/s ETA {format_duration(train[6]['eta_s'])}" in out
    assert "samples/s" in out and "fp32" in out.splitlines()[0]


def test_format_duration():
    assert [format_duration(s) for s in (0, 59.4, 61, 3600, 3725, float("inf"), None)] == \
        ["0:00", "0:59", "1:01", "1:00:00", "1:02:05", "?", "?"]
