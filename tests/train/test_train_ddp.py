"""Done-when 6: torchrun --nproc_per_node 2 (gloo, CPU) runs a short training."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from train.config import config_from_dict, dump_toml
from train.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_torchrun_two_processes_gloo(tiny_root, tmp_path):
    cfg = write_toml(tmp_path / "ddp.toml", {
        "model": {"name": "vita_dual_micro"},
        "data": {"root": str(tiny_root), "crop_size": 32, "num_workers": 0},
        "optim": {"lr": 1e-3, "batch_size": 2, "grad_accum": 2, "warmup_steps": 1},
        "train": {"out_dir": str(tmp_path / "run"), "max_steps": 4, "log_every": 1, "eval_every": 2, "device": "cpu"},
    })
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "train.fit", "--config", cfg]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=240, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "2 rank(s)" in proc.stdout
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    end = [r for r in log if r["kind"] == "end"]
    assert end == [end[0]] and end[0]["world_size"] == 2 and end[0]["replicas_in_sync"] is True
    assert [r["step"] for r in log if r["kind"] == "val"] == [2, 4]
    assert len([r for r in log if r["kind"] == "train"]) == 4  # rank 0 logs alone
    assert load_checkpoint(tmp_path / "run" / "last.pt")["state"]["step"] == 4


def write_toml(path, sections: dict) -> str:
    """Write a config (validated first) as TOML; returns the path."""
    config_from_dict(sections, str(path))
    path.write_text(dump_toml(sections))
    return str(path)
