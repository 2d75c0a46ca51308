"""Every GPU measurement the project has, in one run and one report (docs/train.md, "GPU check").

    bash benchmarks/gpu_check.sh --out gpu_report             # a CUDA machine: under 10 minutes on an H100
    bash benchmarks/gpu_check.sh --dry-run --out /tmp/gc      # the same steps on the CPU, tiny sizes

Steps, in this order, each a subprocess with its own time limit inside one overall budget
(``--budget-s``); the report is rewritten after every step, so a run cut short still leaves what it
measured:

- ``env``: Python, torch, CUDA, the GPU, bf16 support, ONNX Runtime and its providers, and what is
  missing (torch, numpy, Pillow and pycocotools are needed; onnx, onnxscript and onnxruntime-gpu
  for the ONNX Runtime rows; no Blender, trimesh or scipy).
- ``data``: a toy export (``train.data.toy``: flat shapes in numpy, this project's export schema),
  or the export ``--data`` names (e.g. a small rendered one carried with the tree).
- ``input``: ``benchmarks/data.py``: samples/s of one DataLoader worker on this machine's CPU.
- ``train_bf16``, ``train_fp32``: ``train.fit`` with the GPU tier's config
  (``train/configs/experiment_gpu.toml``: ViT-B/16 dual head, 224 crops, batch 8, 4 workers),
  bf16 autocast and fp32: samples/s, steps/s, peak GPU memory.
- ``experiment``: ``train.experiment`` with the GPU tier's config on the export for a few epochs
  (validation and checkpoint every epoch, as configured), its stage times, and the projected time
  of the whole GPU tier (100 epochs of presets/vita_simdata.toml's ~6,000 train / ~3,200 val
  instances) from the measured seconds per step and per validated instance.
- ``inference``: ``benchmarks/inference.py``: ViT-B forward ms / instance at batch 1 and 8 for
  PyTorch eager fp32, bf16 autocast, torch.compile and ONNX Runtime's CUDA provider, and each
  backend's mIoU change on a toy-trained model.

Writes OUT/report.md and OUT/report.json, the logs in OUT/logs and the experiment's own report
folder in OUT/experiment_report; the work folder (toy export, checkpoints of about 1.1 GB each)
is OUT/work, removed at the end unless ``--keep-work``. Exit status:
0 every step ran (a step skipped for a missing package counts), 1 a step failed or ran out of
time (see its log), 2 bad input (no CUDA without ``--dry-run``, a required package missing).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GPU_CONFIG = ROOT / "train" / "configs" / "experiment_gpu.toml"
REQUIRED = {"torch": "torch (a CUDA build)", "numpy": "numpy", "PIL": "Pillow", "pycocotools": "pycocotools"}
FOR_ONNX = {"onnx": "onnx", "onnxscript": "onnxscript", "onnxruntime": "onnxruntime-gpu"}
# The GPU tier on presets/vita_simdata.toml (docs/train.md "GPU tier"): 383 train / 200 val images,
# about 16 instances each, batch 8, 100 epochs.
FULL_TIER = {"epochs": 100, "train_instances": 6000, "val_instances": 3200, "batch_size": 8}


@dataclass(frozen=True)
class Sizes:
    """What one mode runs: the GPU run, or the same steps at tiny sizes on the CPU."""

    toy: tuple[int, int, int]  # train images, val images, image side (px)
    input_args: list[str]
    inference_args: list[str]
    train_steps: dict[str, int]  # amp -> optimiser steps
    train_sets: list[str]  # what a dry run shrinks in the GPU config (nothing on the GPU)
    experiment_sets: list[str]
    limits: dict[str, int]  # step -> seconds
    budget_s: int


SIZES = {
    "gpu": Sizes(
        toy=(200, 100, 256),
        input_args=["--crop-size", "224", "--batch-size", "8", "--rounds", "3", "--limit", "400"],
        inference_args=["--models", "vita_dual", "--backends", "eager", "eager-bf16", "compile", "ort-gpu",
                        "--batch-sizes", "1", "8", "--rounds", "3", "--train-steps", "300"],
        train_steps={"bf16": 300, "off": 150},
        train_sets=["train.log_every=20"],
        experiment_sets=["train.epochs=2", "train.log_every=20"],
        limits={"data": 120, "input": 60, "train_bf16": 120, "train_fp32": 100, "experiment": 240, "inference": 300},
        budget_s=540,
    ),
    "dry-run": Sizes(
        toy=(6, 2, 64),
        input_args=["--crop-size", "32", "--batch-size", "2", "--rounds", "1", "--limit", "8"],
        inference_args=["--models", "vita_dual_micro", "--size", "32", "--backends", "eager", "eager-bf16", "ort-fp32",
                        "--batch-sizes", "1", "2", "--rounds", "1", "--iters", "1", "--warmup", "1",
                        "--train-steps", "2", "--train-batch", "4"],
        train_steps={"bf16": 3, "off": 2},
        train_sets=["model.name=vita_dual_micro", "data.crop_size=32", "optim.batch_size=2", "data.num_workers=1",
                    "train.log_every=1", "train.threads=1"],
        experiment_sets=["model.name=vita_dual_micro", "data.crop_size=32", "optim.batch_size=2", "data.num_workers=1",
                         "train.max_steps=2", "train.log_every=1", "train.threads=1"],
        limits={"data": 60, "input": 120, "train_bf16": 180, "train_fp32": 180, "experiment": 300, "inference": 300},
        budget_s=1200,
    ),
}
STEPS = ("env", "data", "input", "train_bf16", "train_fp32", "experiment", "inference")


@dataclass
class Check:
    """One run of the check: its folder, mode, budget and what each step gave."""

    out: Path
    mode: str
    sizes: Sizes
    budget_s: float
    started: float = field(default_factory=time.time)
    report: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.report = {"mode": self.mode, "budget_s": self.budget_s, "steps": {}, **self.report}

    def left(self) -> float:
        return self.budget_s - (time.time() - self.started)

    def record(self, name: str, **entry) -> dict:
        self.report.setdefault("steps", {})[name] = entry
        self.write()
        return entry

    def write(self) -> None:
        from pipeline.core.base.fileio import atomic_write

        self.report["elapsed_s"] = round(time.time() - self.started, 1)
        atomic_write(str(self.out / "report.json"), (json.dumps(self.report, indent=2) + "\n").encode())
        atomic_write(str(self.out / "report.md"), markdown(self.report).encode())

    def run(self, name: str, cmd: list[str], env: dict | None = None) -> dict:
        """Run one step's command in its own process group, logging to OUT/logs/<name>.log, within
        its limit and what is left of the budget."""
        limit = min(self.sizes.limits[name], self.left())
        log_path = self.out / "logs" / f"{name}.log"
        if limit < min(15, self.sizes.limits[name]):  # too little left to start it
            return self.record(name, status="not run", note=f"out of budget ({self.left():.0f} s left)",
                               command=cmd_text(cmd), log=rel(log_path, self.out))
        print(f"[{name}] {cmd_text(cmd)}  (limit {limit:.0f} s)", flush=True)
        t0 = time.time()
        with open(log_path, "w") as log:
            log.write(f"$ {cmd_text(cmd)}\n")
            log.flush()
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                    env={**child_env(), **(env or {})})
            try:
                rc = proc.wait(timeout=limit)
                status = "ok" if rc == 0 else f"failed (exit status {rc})"
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                rc, status = None, f"timed out after {limit:.0f} s"
            except BaseException:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                raise
        seconds = round(time.time() - t0, 1)
        print(f"[{name}] {status} in {seconds:.0f} s", flush=True)
        if rc != 0:
            tail = log_path.read_text(errors="replace").strip().splitlines()[-3:]
            print("\n".join(f"    {line}" for line in tail), flush=True)
        return {"status": status, "seconds": seconds, "limit_s": round(limit), "command": cmd_text(cmd),
                "log": rel(log_path, self.out)}


def cmd_text(cmd: list[str]) -> str:
    import shlex

    return shlex.join(str(c) for c in cmd)


def rel(path: Path, base: Path) -> str:
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def child_env() -> dict:
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path, "PYTHONUNBUFFERED": "1"}


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def missing_modules(names) -> list[str]:
    return [m for m in names if importlib.util.find_spec(m) is None]


def environment(mode: str) -> dict:
    """Versions, devices and providers, as plain JSON types."""
    import torch

    from train.device import bf16_supported

    env = {"python": platform.python_version(), "platform": platform.platform(), "cpu": platform.processor()
           or platform.machine(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
           "torch_cuda": torch.version.cuda, "cuda_available": torch.cuda.is_available(),
           "cpu_bf16": bf16_supported(torch.device("cpu")), "mode": mode,
           "missing_for_onnx": [FOR_ONNX[m] for m in missing_modules(FOR_ONNX)]}
    if hasattr(os, "getloadavg"):
        env["load_average"] = round(os.getloadavg()[0], 2)
    if torch.cuda.is_available():
        dev = torch.device("cuda")
        props = torch.cuda.get_device_properties(dev)
        env.update(gpu=props.name, gpu_memory_gib=round(props.total_memory / 2**30, 1),
                   compute_capability=f"{props.major}.{props.minor}", gpu_bf16=bf16_supported(dev),
                   cudnn=torch.backends.cudnn.version(), gpu_count=torch.cuda.device_count())
    if importlib.util.find_spec("onnxruntime"):
        import onnxruntime as ort

        env.update(onnxruntime=ort.__version__, ort_providers=ort.get_available_providers())
    from importlib import metadata

    for name, dist in (("numpy", "numpy"), ("PIL", "Pillow"), ("pycocotools", "pycocotools"), ("onnx", "onnx"),
                       ("onnxscript", "onnxscript")):
        if importlib.util.find_spec(name):
            try:
                env[name] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                env[name] = "installed"
    try:
        env["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                       text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        env["commit"] = None
    return env


def install_from_wheels(wheels: Path, missing: list[str]) -> None:
    """``pip install --no-index`` the missing packages from a local folder of wheels (nothing downloaded)."""
    names = [REQUIRED.get(m, FOR_ONNX.get(m, m)).split()[0] for m in missing]
    print(f"installing {', '.join(names)} from {wheels} (offline)", flush=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-index", "--find-links", str(wheels), *names],
                   check=False)


def train_figures(run_dir: Path) -> dict:
    """samples/s and steps/s (median over the log lines after the first two: start-up and the first
    interval), peak GPU memory and precision, from a train.fit run's log.jsonl."""
    recs = read_jsonl(run_dir / "log.jsonl")
    train = [r for r in recs if r.get("kind") == "train"]
    steady = train[2:] or train[1:] or train
    end = next((r for r in recs if r.get("kind") == "end"), {})
    out = {"steps": end.get("step"), "seconds": end.get("seconds"), "precision": end.get("precision"),
           "device": end.get("device"), "gpu": end.get("gpu"), "cuda_max_memory_mib": end.get("cuda_max_memory_mib")}
    if steady:
        out["samples_per_s"] = round(statistics.median(r["samples_per_s"] for r in steady), 2)
        out["steps_per_s"] = round(statistics.median(r["steps_per_s"] for r in steady if "steps_per_s" in r), 3)
        out["loss_first_last"] = [train[0]["loss"], train[-1]["loss"]]
    return out


def experiment_figures(exp: Path) -> dict:
    """Stage times, training and validation rates, the scores, and the projection of the full tier."""
    out: dict = {}
    state_path = exp / "experiment.json"
    if state_path.is_file():
        out["stages"] = {k: {"wall_s": v["wall_s"], "cpu_s": v["cpu_s"], "done": v["done"]}
                         for k, v in json.loads(state_path.read_text())["stages"].items()}
    recs = read_jsonl(exp / "train" / "log.jsonl")
    end = next((r for r in recs if r.get("kind") == "end"), None)
    vals = [r for r in recs if r.get("kind") == "val" and r.get("seconds")]
    if end:
        val_s = sum(r["seconds"] for r in vals)
        train_s = max(end["seconds"] - val_s, 1e-9)  # training, checkpoints and data loading
        out.update(steps=end["step"], train_seconds=round(train_s, 1), validation_seconds=round(val_s, 1),
                   seconds_per_step=round(train_s / max(end["step"], 1), 4), precision=end.get("precision"),
                   cuda_max_memory_mib=end.get("cuda_max_memory_mib"), gpu=end.get("gpu"))
    if vals:
        per_instance = sum(r["seconds"] for r in vals) / sum(r["n_instances"] for r in vals)
        out["validation_seconds_per_instance"] = round(per_instance, 5)
        out["validations"] = len(vals)
    ev = exp / "report" / "eval.json"
    if ev.is_file():
        res = json.loads(ev.read_text())["results"]
        out["scores"] = {k: {m: v[m] for m in ("mIoU_A", "mIoU_V", "mIoU_O")} for k, v in res.items()}
    if "seconds_per_step" in out and "validation_seconds_per_instance" in out:
        t = FULL_TIER
        steps = t["epochs"] * (t["train_instances"] // t["batch_size"])
        train_h = steps * out["seconds_per_step"] / 3600
        val_h = t["epochs"] * t["val_instances"] * out["validation_seconds_per_instance"] / 3600
        out["projection"] = {**t, "steps": steps, "train_hours": round(train_h, 2), "validation_hours": round(val_h, 2),
                             "total_hours": round(train_h + val_h, 2)}
    return out


def run_check(a: argparse.Namespace) -> int:
    mode = "dry-run" if a.dry_run else "gpu"
    sizes = SIZES[mode]
    out = Path(a.out).resolve()  # the steps run in the repository root
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "work").mkdir(exist_ok=True)
    check = Check(out, mode, sizes, a.budget_s or sizes.budget_s)
    check.report.update(started=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                        command=cmd_text(["bash", "benchmarks/gpu_check.sh", *sys.argv[1:]]))
    py = sys.executable
    skip = set(a.skip)

    t0 = time.time()
    env = environment(mode)
    check.report["env"] = env
    check.record("env", status="ok", seconds=round(time.time() - t0, 1))

    data = out / "work" / "data"
    if a.data:
        data = Path(a.data).resolve()
        check.record("data", status="ok", seconds=0.0, note=f"the export {data} (--data)")
    elif not (data / "annotations" / "val.json").is_file():
        n_train, n_val, side = sizes.toy
        entry = check.run("data", [py, "-m", "train.data.toy", "--out", str(data), "--train", str(n_train),
                                   "--val", str(n_val), "--size", str(side)])
        entry["note"] = f"toy export: {n_train} train / {n_val} val images, {side}x{side}"
        check.record("data", **entry)
    else:
        check.record("data", status="ok", seconds=0.0, note=f"toy export already in {data}")
    if not (data / "annotations" / "val.json").is_file():
        print("error: no export to measure on; see the data step's log", file=sys.stderr)
        return 1
    counts = {s: len(json.loads((data / "annotations" / f"{s}.json").read_text())["annotations"])
              for s in ("train", "val")}
    check.report["data"] = {"path": str(data), "instances": counts}

    if "input" not in skip:
        entry = check.run("input", [py, "benchmarks/data.py", "--data", str(data), "--json",
                                    str(out / "work" / "input.json"), *sizes.input_args])
        if (out / "work" / "input.json").is_file() and entry["status"] == "ok":
            entry["result"] = json.loads((out / "work" / "input.json").read_text())
        check.record("input", **entry)

    for amp, name in (("bf16", "train_bf16"), ("off", "train_fp32")):
        if name in skip:
            continue
        run_dir = out / "work" / name
        shutil.rmtree(run_dir, ignore_errors=True)  # a rerun measures afresh
        steps = sizes.train_steps[amp]
        sets = [f"data.root={data}", f"train.out_dir={run_dir}", f"train.amp={amp}", f"train.max_steps={steps}",
                "train.eval_every=-1", f"train.ckpt_every={steps}", *sizes.train_sets]
        entry = check.run(name, [py, "-m", "train.fit", "--config", str(GPU_CONFIG), *[x for s in sets for x in ("--set", s)]])
        entry["result"] = train_figures(run_dir)
        check.record(name, **entry)

    if "experiment" not in skip:
        exp = out / "work" / "experiment"
        shutil.rmtree(exp, ignore_errors=True)  # or train.experiment would resume the last run's
        entry = check.run("experiment", [py, "-m", "train.experiment", "--dataset", str(data), "--train-config",
                                         str(GPU_CONFIG), "--out", str(exp),
                                         *[x for s in sizes.experiment_sets for x in ("--set-train", s)]])
        entry["result"] = experiment_figures(exp)
        check.record("experiment", **entry)

    if "inference" not in skip:
        res = out / "work" / "inference.json"
        device = ["--device", "cpu"] if mode == "dry-run" else ["--device", "cuda"]
        entry = check.run("inference", [py, "benchmarks/inference.py", *device, "--data", str(data), "--json", str(res),
                                        *sizes.inference_args])
        if res.is_file():
            entry["result"] = json.loads(res.read_text())  # written after each phase: partial on a time-out
        check.record("inference", **entry)

    exp_report = out / "work" / "experiment" / "report"
    if exp_report.is_dir():
        shutil.rmtree(out / "experiment_report", ignore_errors=True)
        shutil.copytree(exp_report, out / "experiment_report")
    if not a.keep_work:
        shutil.rmtree(out / "work", ignore_errors=True)
    check.report["finished"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    check.write()
    bad = [k for k, v in check.report["steps"].items() if v["status"] not in ("ok", "skipped")]
    print(f"report: {out / 'report.md'} ({check.report['elapsed_s']:.0f} s"
          + (f"; not ok: {', '.join(bad)})" if bad else ")"), flush=True)
    return 1 if bad else 0


def _f(v, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


def markdown(r: dict) -> str:
    """The report as markdown: the machine, one line per step, then each step's figures."""
    env = r.get("env", {})
    title = env.get("gpu") or f"CPU ({env.get('cpu', '?')}, {env.get('cpu_count', '?')} cores)"
    lines = [f"# GPU check: {title}", "",
             f"Mode `{r.get('mode')}`{' (the same steps on the CPU at tiny sizes: the figures test the script, they measure nothing)' if r.get('mode') == 'dry-run' else ''}; "
             f"started {r.get('started')}, {r.get('elapsed_s', 0):.0f} s of a {r.get('budget_s', 0):.0f} s budget; "
             f"`{r.get('command')}`.", ""]
    if env:
        lines += [f"Python {env.get('python')}, torch {env.get('torch')} (CUDA {env.get('torch_cuda')}, cuDNN "
                  f"{env.get('cudnn', '-')}), onnxruntime {env.get('onnxruntime', 'not installed')} (providers: "
                  f"{', '.join(env.get('ort_providers', [])) or '-'}), numpy {env.get('numpy')}, pycocotools "
                  f"{env.get('pycocotools')}; {env.get('cpu_count')} CPU cores, load average {env.get('load_average', '-')} "
                  f"at the start; commit {env.get('commit') or 'unknown'}."
                  + (f" GPU: {env['gpu']}, {env['gpu_memory_gib']} GiB, compute capability {env['compute_capability']}, "
                     f"bf16 {'yes' if env['gpu_bf16'] else 'no'}." if env.get("gpu") else
                     f" No GPU; CPU bf16 {'yes' if env.get('cpu_bf16') else 'no'}."), ""]
        if env.get("missing_for_onnx"):
            lines += [f"Not installed, so the ONNX Runtime rows are skipped: {', '.join(env['missing_for_onnx'])}.", ""]
    lines += ["| step | status | seconds | limit s | log |", "|---|---|---|---|---|"]
    for name, s in r.get("steps", {}).items():
        lines.append(f"| {name} | {s['status']}{' (' + s['note'] + ')' if s.get('note') else ''} | "
                     f"{_f(s.get('seconds'), '.0f')} | {s.get('limit_s', '-')} | {s.get('log', '-')} |")
    steps = r.get("steps", {})
    trains = [(n, steps[n]) for n in ("train_bf16", "train_fp32") if steps.get(n, {}).get("result")]
    if trains:
        lines += ["", "## Training throughput (`train.fit`, train/configs/experiment_gpu.toml)", "",
                  "| run | precision | steps | samples / s | steps / s | peak GPU memory MiB |", "|---|---|---|---|---|---|"]
        for n, s in trains:
            t = s["result"]
            lines.append(f"| {n} | {t.get('precision') or '-'} | {t.get('steps') or '-'} | {_f(t.get('samples_per_s'))} | "
                         f"{_f(t.get('steps_per_s'), '.3f')} | {t.get('cuda_max_memory_mib') or '-'} |")
        lines += ["", "samples/s: the median over the progress lines after the first two (start-up excluded)."]
        inp = steps.get("input", {}).get("result")
        bf = steps.get("train_bf16", {}).get("result", {}).get("samples_per_s")
        if inp and bf:
            per_worker = inp["samples_per_s"]["worker, cached"]
            lines += [f"One input worker gives {per_worker:.0f} samples/s here (the config runs 4): "
                      f"{'the input path keeps up' if 4 * per_worker > 1.2 * bf else 'the input path may be the limit'} "
                      f"with bf16 training's {bf:.0f} samples/s."]
    e = steps.get("experiment", {}).get("result")
    if e:
        lines += ["", "## GPU-tier experiment (`train.experiment`, the GPU config on the export above)", ""]
        if e.get("stages"):
            lines += ["| stage | wall s | process CPU s |", "|---|---|---|"]
            lines += [f"| {k} | {v['wall_s']:.0f} | {v['cpu_s']:.0f} |" for k, v in e["stages"].items()]
            lines.append("")
        if "seconds_per_step" in e:
            lines.append(f"{e['steps']} steps ({e.get('precision')}): {e['seconds_per_step']:.4f} s per step with "
                         f"data loading and the per-epoch checkpoints; {e.get('validations', 0)} validations, "
                         f"{_f(e.get('validation_seconds_per_instance'), '.5f')} s per val instance; peak GPU memory "
                         f"{e.get('cuda_max_memory_mib') or '-'} MiB.")
        for name, sc in e.get("scores", {}).items():
            lines.append(f"- {name}: mIoU_A {sc['mIoU_A']:.2f}, mIoU_V {sc['mIoU_V']:.2f}, mIoU_O {sc['mIoU_O']:.2f}")
        p = e.get("projection")
        if p:
            lines += ["", f"Projected full GPU tier ({p['epochs']} epochs x {p['train_instances']} train instances at batch "
                      f"{p['batch_size']} = {p['steps']} steps, and {p['epochs']} validations of {p['val_instances']} "
                      f"instances): training {p['train_hours']:.2f} h + validation {p['validation_hours']:.2f} h = "
                      f"**{p['total_hours']:.2f} h** on this machine (from the toy export's rates: crops are 224x224 "
                      f"whatever the image, but image decoding and paste-back scale with the image size)."]
    inf = steps.get("inference", {}).get("result")
    if inf:
        lines += ["", "## Inference (`benchmarks/inference.py`)", "", inf.get("header", ""), ""]
        if inf.get("speed"):
            lines += ["| model | backend | batch | ms / instance | instances / s | vs eager |", "|---|---|---|---|---|---|"]
            lines += [f"| {x['model']} | {x['backend']} | {x['batch']} | {x['ms_per_instance']:.2f} | "
                      f"{x['instances_per_s']:.1f} | {_f(x.get('speedup'))}x |" for x in inf["speed"]]
        if inf.get("accuracy"):
            lines += ["", f"Accuracy: {inf.get('accuracy_source', '')}", "",
                      "| backend | mIoU_A | mIoU_V | mIoU_O | change in mIoU_A (points) |", "|---|---|---|---|---|"]
            lines += [f"| {x['backend']} | {x['mIoU_A']:.2f} | {x['mIoU_V']:.2f} | {x['mIoU_O']:.2f} | {x['d_mIoU_A']:+.2f} |"
                      for x in inf["accuracy"]]
        for b, why in inf.get("skipped", {}).items():
            lines.append(f"- not measured: {b}: {why}")
    inp = steps.get("input", {}).get("result")
    if inp:
        lines += ["", f"## Input path (`benchmarks/data.py`, one worker, {inp['instances']} instances, crop "
                      f"{inp['crop_size']}, batch {inp['batch_size']})", "",
                  "| setting | samples / s | samples / CPU s |", "|---|---|---|"]
        lines += [f"| {k} | {v:.0f} | {inp['samples_per_cpu_s'][k]:.0f} |" for k, v in inp["samples_per_s"].items()]
    return "\n".join(lines) + "\n"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bash benchmarks/gpu_check.sh", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--out", required=True, help="folder for report.md, report.json, logs/ and work/")
    p.add_argument("--dry-run", action="store_true", help="the same steps on the CPU at tiny sizes (no CUDA needed)")
    p.add_argument("--data", help="measure on this export instead of a toy one (annotations/train.json + val.json)")
    p.add_argument("--budget-s", type=float, help="overall time limit, seconds (default 540 on the GPU, 1200 dry)")
    p.add_argument("--skip", nargs="+", default=[], choices=STEPS[2:], help="steps to leave out")
    p.add_argument("--keep-work", action="store_true", help="keep OUT/work (the export, checkpoints, ONNX files)")
    p.add_argument("--wheels", help="folder of wheels to install missing packages from (pip --no-index)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    missing = missing_modules(REQUIRED)
    if missing and a.wheels:
        install_from_wheels(Path(a.wheels), missing + missing_modules(FOR_ONNX))
        importlib.invalidate_caches()
        missing = missing_modules(REQUIRED)
    if missing:
        names = [REQUIRED[m] for m in missing]
        print(f"error: {sys.executable} lacks {', '.join(names)}; install them (pip install "
              f"{' '.join(n.split()[0] for n in names)}, or --wheels DIR for a folder of wheels)", file=sys.stderr)
        return 2
    if a.data and not (Path(a.data) / "annotations" / "val.json").is_file():
        print(f"error: --data {a.data}: no annotations/val.json", file=sys.stderr)
        return 2
    if a.budget_s is not None and a.budget_s <= 0:
        print(f"error: --budget-s: expected a positive number of seconds, got {a.budget_s:g}", file=sys.stderr)
        return 2
    if not a.out.strip():
        print("error: --out: an empty path; name the folder for the report", file=sys.stderr)
        return 2
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        print(f"error: --out {out}: exists and is not a folder", file=sys.stderr)
        return 2
    if out.is_dir() and any(out.iterdir()) and not (out / "report.json").is_file():
        print(f"error: --out {out}: a folder with other contents (no report.json of an earlier check); "
              "choose a new or empty folder", file=sys.stderr)
        return 2
    import torch

    if not a.dry_run and not torch.cuda.is_available():
        print(f"error: no CUDA device here (torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); "
              "pass --dry-run to run the same steps on the CPU at tiny sizes", file=sys.stderr)
        return 2
    try:
        return run_check(a)
    except KeyboardInterrupt:
        print("interrupted: the report holds the steps that finished", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
