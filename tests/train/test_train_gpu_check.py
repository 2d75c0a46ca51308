"""benchmarks/gpu_check.sh: its dry run (the GPU run's steps on the CPU at tiny sizes, without
Blender, trimesh or scipy), its refusals, and the time limit of a step."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from support import until_stopped
from train.device import precision_note

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))
import gpu_check  # noqa: E402

BLOCKED = ("bpy", "mathutils", "trimesh", "scipy", "OpenEXR")  # absent on the GPU machine


def check(*args, env=None, timeout=1500):
    return subprocess.run(["bash", str(REPO / "benchmarks" / "gpu_check.sh"), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.mark.slow
def test_dry_run_runs_every_step_and_writes_one_report(tmp_path):
    block = tmp_path / "block"
    block.mkdir()
    (block / "sitecustomize.py").write_text(f"import sys\nfor m in {BLOCKED!r}:\n    sys.modules[m] = None\n")
    import os

    env = {**os.environ, "PYTHONPATH": str(block)}  # every step's process inherits it
    out = tmp_path / "report"
    proc = check("--dry-run", "--out", out, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rep = json.loads((out / "report.json").read_text())
    steps = rep["steps"]
    assert list(steps) == list(gpu_check.STEPS) and all(s["status"] == "ok" for s in steps.values()), steps
    assert rep["env"]["mode"] == "dry-run" and rep["env"]["torch"] == torch.__version__

    assert steps["input"]["result"]["samples_per_s"]["worker, cached"] > 0
    cpu = torch.device("cpu")
    for name, amp in (("train_bf16", "bf16"), ("train_fp32", "off")):
        t = steps[name]["result"]
        assert t["samples_per_s"] > 0 and t["steps_per_s"] > 0 and t["precision"] == precision_note(cpu, amp)
        assert t["steps"] == gpu_check.SIZES["dry-run"].train_steps[amp]
    e = steps["experiment"]["result"]
    assert e["stages"]["train"]["done"] and e["stages"]["evaluate"]["done"] and e["validations"] == 1
    assert set(e["scores"]) >= {"amodal = visible"} and len(e["scores"]) == 2
    assert e["projection"]["steps"] == 100 * 6000 // 8 and e["projection"]["total_hours"] > 0
    inf = steps["inference"]["result"]
    timed = {(r["backend"], r["batch"]) for r in inf["speed"]}
    assert {("eager", 1), ("eager", 2), ("ort-fp32", 1), ("ort-fp32", 2)} <= timed
    assert {r["backend"] for r in inf["accuracy"]} >= {"eager", "ort-fp32"}

    md = (out / "report.md").read_text()
    for heading in ("## Training throughput", "## GPU-tier experiment", "## Inference", "## Input path"):
        assert heading in md
    assert "Projected full GPU tier" in md and "| train_bf16 | ok |" in md
    assert (out / "experiment_report" / "README.md").is_file() and not (out / "work").exists()
    assert all((out / "logs" / f"{s}.log").is_file() for s in gpu_check.STEPS[1:])


def test_refusals_exit_2_with_one_line(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    cases = [(["--dry-run", "--out", tmp_path / "r", "--data", tmp_path / "nothing"], "no annotations/val.json"),
             (["--dry-run", "--out", tmp_path / "other"], "a folder with other contents"),
             (["--dry-run", "--out", tmp_path / "r", "--budget-s", "0"], "--budget-s: expected a positive number")]
    if not torch.cuda.is_available():
        cases.append((["--out", tmp_path / "r"], "pass --dry-run"))
    for args, message in cases:
        proc = check(*args, timeout=300)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_a_step_past_its_limit_is_killed_with_its_children(tmp_path):
    sizes = gpu_check.Sizes(toy=(1, 1, 8), input_args=[], inference_args=[], train_steps={}, train_sets=[],
                            experiment_sets=[], limits={"input": 2}, budget_s=60)
    (tmp_path / "logs").mkdir()
    c = gpu_check.Check(tmp_path, "dry-run", sizes, 60)
    pid_file, stop = tmp_path / "child.pid", tmp_path / "stop"
    # a parent that starts a child, both running until stopped: the whole process group must go
    child_code = until_stopped(stop)
    code = until_stopped(stop, f"import subprocess, sys; p = subprocess.Popen([sys.executable, '-c', {child_code!r}]); "
                               f"open({str(pid_file)!r}, 'w').write(str(p.pid))")
    try:
        t0 = time.time()
        entry = c.run("input", [sys.executable, "-c", code])
        assert entry["status"] == "timed out after 2 s" and time.time() - t0 < 30
        child = int(pid_file.read_text())
        deadline = time.time() + 10
        while Path(f"/proc/{child}").exists() and time.time() < deadline:
            state = Path(f"/proc/{child}/stat").read_text().split()[2] if Path(f"/proc/{child}/stat").exists() else "X"
            if state == "Z":
                break
            time.sleep(0.05)
        stat = Path(f"/proc/{child}/stat")
        assert not stat.exists() or stat.read_text().split()[2] == "Z"  # gone (or a zombie awaiting its reaper)
        c.budget_s = 0
        assert c.run("input", [sys.executable, "-c", "pass"])["status"] == "not run"
    finally:
        stop.touch()  # ends whichever process the kill under test missed
