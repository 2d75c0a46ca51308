"""The GPU tier's config (ViT-B/16 dual head, 224 crops, bf16) end to end through train.experiment,
as a dry run on whatever device this machine has (CPU here): tiny data, two steps, batch 2."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from train.data.toy import export_toy_dataset
from train.device import precision_note, resolve_device

REPO = Path(__file__).resolve().parents[2]
GPU_CONFIG = REPO / "train" / "configs" / "experiment_gpu.toml"
# Only what a dry run must shrink: the steps and the batch. Model, crops, precision, workers,
# optimiser, loss and the validation / checkpoint cadence stay the config's.
DRY_RUN = ["train.max_steps=2", "optim.batch_size=2", "train.log_every=1"]


@pytest.mark.slow
def test_gpu_tier_config_runs_end_to_end(tmp_path):
    data = export_toy_dataset(tmp_path / "data", {"train": 2, "val": 1}, seed=5, size=96)
    out = tmp_path / "exp"
    cmd = [sys.executable, "-m", "train.experiment", "--dataset", str(data), "--train-config", str(GPU_CONFIG),
           "--out", str(out), *[x for s in DRY_RUN for x in ("--set-train", s)]]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    log = (out / "logs" / "train.log").read_text()
    device = resolve_device("auto")
    assert f"training vita_dual on " in log and f"on {device}" in log, log
    assert precision_note(device, "bf16") in log  # bf16 autocast, or fp32 with the note saying why
    recs = [json.loads(x) for x in (out / "train" / "log.jsonl").read_text().splitlines()]
    train = [r for r in recs if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2]
    assert all(math.isfinite(r["loss"]) and r["samples_per_s"] > 0 and r["steps_per_s"] > 0 for r in train)
    assert train[-1]["eta_s"] is not None and "ETA " in log
    assert [r["kind"] for r in recs if r["kind"] != "train"] == ["val", "end"]  # the config's per-epoch validation

    stored = (out / "report" / "train_config.toml").read_text()
    for line in ('name = "vita_dual"', "crop_size = 224", 'amp = "bf16"', "num_workers = 4", "batch_size = 2"):
        assert line in stored, line
    last, step = out / "train" / "last.pt", out / "train" / "checkpoints" / "step_0000002.pt"
    assert last.stat().st_size > 300e6  # ViT-B weights and AdamW state, fp32
    assert step.is_file() and step.stat().st_size == last.stat().st_size
    if hasattr(os, "link"):
        assert os.path.samefile(last, step)  # the step checkpoint is a link, not a second 1.1 GB write

    ev = json.loads((out / "report" / "eval.json").read_text())
    model = next(v for k, v in ev["results"].items() if k != "amodal = visible")
    assert model["n_instances"] == ev["results"]["amodal = visible"]["n_instances"] > 0
    readme = (out / "report" / "README.md").read_text()
    assert "Model `vita_dual`, 224x224 crops" in readme


def test_the_report_applies_the_cpu_bar_to_cpu_runs_only():
    from train.report import tier_line

    model, baseline = {"mIoU_A": 70.0, "mIoU_O": 35.0}, {"mIoU_A": 65.0}
    cpu = tier_line(model, baseline, 30.0, [{"kind": "end", "device": "cpu"}])
    assert cpu.startswith("CPU-tier bar: mIoU_A 70.00 vs 65.00") and "within the 40 min bar" in cpu
    gpu = tier_line(model, baseline, 30.0, [{"kind": "end", "device": "cuda:0", "gpu": "NVIDIA H100 80GB HBM3",
                                             "precision": "bf16 autocast, weights and optimiser in fp32"}])
    assert gpu.startswith("Trained on NVIDIA H100 80GB HBM3 (bf16 autocast") and "does not apply" in gpu
