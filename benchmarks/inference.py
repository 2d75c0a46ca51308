"""Inference speed and accuracy of ViTA-Seg backends, side by side in one run.

Backends (each where this machine supports it):

- ``eager``        PyTorch eager, fp32, NCHW: the reference every ratio is taken to;
- ``eager-cl``     PyTorch eager, fp32, channels-last convolutions;
- ``eager-bf16``   PyTorch eager under bf16 autocast (CPUs with AVX512-BF16 / AMX, and CUDA);
- ``compile``      ``torch.compile`` (``--compile-mode``, default "default"; channels-last on CPU,
                   bf16 autocast on CUDA);
- ``ort-fp32``     ONNX Runtime on the ``train.export`` file, all graph optimisations;
- ``ort-int8``     ONNX Runtime on its dynamically int8-quantized copy (``train.export --int8``);
- ``ort-gpu``      ONNX Runtime with the CUDA execution provider (onnxruntime-gpu), fp32 weights;
- ``ort-trt``      ONNX Runtime with the TensorRT execution provider (not run unless named: building
                   its engine takes minutes).

A backend that cannot be built or run here (a missing provider, a compiler that fails, a GPU
provider that fell back to the CPU) is reported as skipped with the reason, and the others run.

Speed: forward pass only on one batch of real toy crops, as the paper times it (warm-up passes
first, the device synchronised around each timed pass); rounds are interleaved (round r runs
every backend once per batch size), so a machine whose load changes slows all backends alike;
the medians over all timed passes are reported, with the ratio to ``eager`` at the same batch.
Models have random weights (seed 0), as in the paper's and issue 12's timings.

Accuracy: the same backends built from a toy-trained dual-head model (``--checkpoint``, or one
trained here on a toy set in a temporary folder, about 300 steps) score the toy val split with
``train.evaluate``'s protocol; the table prints mIoU_A / mIoU_V / mIoU_O and their change
against eager (points).

    python benchmarks/inference.py                                  # vita_dual, batch 1 and 8
    python benchmarks/inference.py --models vita_single vita_dual --rounds 7
    python benchmarks/inference.py --device cuda                    # fp32, bf16, compile, ORT CUDA
    python benchmarks/inference.py --models vita_dual_micro --size 64 --skip-accuracy   # quick check
    python benchmarks/inference.py --json out/inference.json        # also the figures as JSON
"""

from __future__ import annotations

import argparse
import json
import os
import importlib.util
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.core.base.fileio import atomic_write
from train.data import load_annotations, read_rgb, resolve_split
from train.data.crop import CropSpec
from train.device import bf16_supported
from train.export import export_onnx, flat_metadata, contract, quantize_int8
from train.models import build_model
from train.predictor import OrtBackend, Predictor, TorchBackend, load_trained_model

ALL_BACKENDS = ("eager", "eager-cl", "eager-bf16", "compile", "ort-fp32", "ort-int8", "ort-gpu", "ort-trt")
DEFAULT_BACKENDS = tuple(b for b in ALL_BACKENDS if b != "ort-trt")
GPU_PROVIDERS = {"ort-gpu": "CUDAExecutionProvider", "ort-trt": "TensorrtExecutionProvider"}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def supported(name: str, device: torch.device) -> str:
    """Empty if ``name`` can run on ``device`` here, else why not."""
    if name.startswith("ort") and importlib.util.find_spec("onnxruntime") is None:
        return "onnxruntime is not installed (pip install onnxruntime, or onnxruntime-gpu for CUDA)"
    if name.startswith("ort"):
        import onnxruntime as ort

    if name == "eager-bf16" and not bf16_supported(device):
        return "this CPU has no bf16 support in oneDNN" if device.type == "cpu" else f"{device} has no bf16 support"
    if name in GPU_PROVIDERS:
        if device.type != "cuda":
            return "CPU run"
        if GPU_PROVIDERS[name] not in ort.get_available_providers():
            return (f"onnxruntime {ort.__version__} has no {GPU_PROVIDERS[name]} (has "
                    f"{', '.join(ort.get_available_providers())}; pip install onnxruntime-gpu)")
    if name in ("ort-fp32", "ort-int8") and device.type == "cuda":
        return "CPU execution provider; run with --device cpu"
    if name.startswith("ort"):
        missing = [m for m in ("onnx", "onnxscript") if importlib.util.find_spec(m) is None]
        if missing:
            return f"the ONNX export needs {' and '.join(missing)} (pip install {' '.join(missing)})"
    return ""


def make_backend(name: str, model, onnx_dir: Path, crop: CropSpec, crop_on: str, device: torch.device,
                 threads: int, compile_mode: str):
    """A callable backend ``(N, 4, S, S) -> probabilities`` for ``model`` (exported on demand)."""
    if name.startswith("eager") or name == "compile":
        m = build_model_copy(model)
        cl = name == "eager-cl" or (name == "compile" and device.type == "cpu")
        amp = "bf16" if (name == "eager-bf16" or (name == "compile" and device.type == "cuda")) else "off"
        return TorchBackend(m, device, amp, compile=name == "compile",
                            compile_mode=None if compile_mode == "default" else compile_mode, channels_last=cl)
    fp32 = onnx_dir / "model.onnx"
    if not fp32.exists():
        meta = flat_metadata(contract("benchmark", model, crop, crop_on, {"checkpoint": "benchmark"}))
        export_onnx(model, fp32, meta)
    if name == "ort-int8":
        q = onnx_dir / "model.int8.onnx"
        if not q.exists():
            quantize_int8(fp32, q)
        return OrtBackend(q, "cpu", threads)
    if name in GPU_PROVIDERS:
        backend = OrtBackend(fp32, threads=threads, providers=[GPU_PROVIDERS[name], "CPUExecutionProvider"])
        if GPU_PROVIDERS[name] not in backend.providers:  # ONNX Runtime fell back to the CPU, with a logged warning
            raise RuntimeError(f"{GPU_PROVIDERS[name]} did not load (the session runs on {', '.join(backend.providers)}): "
                               "its CUDA / cuDNN libraries are missing or of another version")
        return backend
    return OrtBackend(fp32, "cpu", threads)


def build_model_copy(model):
    import copy

    return copy.deepcopy(model).eval()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_once(backend, x: torch.Tensor, host: np.ndarray, device: torch.device) -> float:
    """One timed forward pass: a PyTorch backend takes ``x`` on its device, ONNX Runtime the host
    array ``host`` (its own copy to the GPU, as the predictor feeds it, is inside the pass)."""
    _sync(device)
    t0 = time.perf_counter()
    out = backend.forward(x) if isinstance(backend, TorchBackend) else backend(host)
    _sync(device)
    del out
    return time.perf_counter() - t0


def real_crops(root: Path, size: int, n: int) -> torch.Tensor:
    """``n`` network inputs cut from the toy val split with the predictor's own crop code."""
    data = load_annotations(*resolve_split(root, "val"))
    pred = Predictor(lambda x: None, CropSpec(size))
    out = []
    by_image: dict[int, list[int]] = {}
    for i, inst in enumerate(data.instances):
        by_image.setdefault(inst.image_id, []).append(i)
    for image_id, idx in sorted(by_image.items()):
        vis = np.stack([data.masks(i)[1] for i in idx])
        x, _ = pred.crops(read_rgb(data.images[image_id].path), vis)
        out.append(x)
        if sum(len(t) for t in out) >= n:
            break
    return torch.cat(out)[:n]


def time_model(name: str, a, device: torch.device, crops: torch.Tensor, backends: list[str], tmp: Path) -> list[dict]:
    """Interleaved rounds over ``backends`` and ``a.batch_sizes`` for random-weight model ``name``."""
    torch.manual_seed(0)
    model = build_model(name, a.size).eval()
    crop = CropSpec(a.size)
    onnx_dir = tmp / name
    onnx_dir.mkdir(exist_ok=True)
    made = {}
    for b in backends:
        t0 = time.perf_counter()
        try:
            made[b] = make_backend(b, model, onnx_dir, crop, "visible", device, a.threads, a.compile_mode)
            for bs in a.batch_sizes:  # warm-up, and for compile the graph builds, per batch size
                x, host = crops[:bs].to(device), crops[:bs].numpy()
                for _ in range(a.warmup if bs == 1 else max(1, a.warmup // 4)):
                    run_once(made[b], x, host, device)
        except Exception as e:  # one backend that fails here must not cost the others' figures
            if b == "eager":
                raise
            made.pop(b, None)
            SKIPPED[b] = f"failed to build or run: {type(e).__name__}: {first_line(e)}"
            log(f"  {name} {b}: skipped, {SKIPPED[b]}")
            continue
        log(f"  {name} {b}: ready in {time.perf_counter() - t0:.0f} s")
    backends = [b for b in backends if b in made]
    times = {(b, bs): [] for b in backends for bs in a.batch_sizes}
    cpu0 = time.process_time()
    for r in range(a.rounds):
        for bs in a.batch_sizes:
            x, host = crops[:bs].to(device), crops[:bs].numpy()
            for b in backends:
                for _ in range(a.iters if bs == 1 else max(1, a.iters // 4)):
                    times[(b, bs)].append(run_once(made[b], x, host, device))
        log(f"  {name} round {r + 1}/{a.rounds}: " + ", ".join(
            f"{b}@{bs} {1000 * statistics.median(times[(b, bs)]) / bs:.0f}" for bs in a.batch_sizes for b in backends)
            + " ms/instance")
    log(f"  {name}: {time.process_time() - cpu0:.0f} process CPU seconds in the timed rounds")
    rows = []
    for bs in a.batch_sizes:
        ref = statistics.median(times[("eager", bs)]) if ("eager", bs) in times else None
        for b in backends:
            med = statistics.median(times[(b, bs)])
            rows.append({"model": name, "backend": b, "batch": bs, "ms_per_instance": 1000 * med / bs,
                         "instances_per_s": bs / med, "speedup": (ref / med) if ref else None,
                         "passes": len(times[(b, bs)])})
    return rows


SKIPPED: dict[str, str] = {}  # backend -> why it was not measured


def first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [""])[0][:300]


def train_toy(tmp: Path, data_root: Path, steps: int, batch_size: int) -> Path:
    """A vita_dual_micro model trained on the toy set (train/configs/toy.toml, dual head)."""
    from train import fit

    out = tmp / "toy_run"
    cfg = Path(__file__).resolve().parents[1] / "train" / "configs" / "toy.toml"
    fit.main(["--config", str(cfg), "--set", "model.name=vita_dual_micro", "--set", f"data.root={data_root}",
              "--set", f"train.out_dir={out}", "--set", f"train.max_steps={steps}", "--set", "train.eval_every=-1",
              "--set", f"optim.batch_size={batch_size}"])
    return out / "last.pt"


def accuracy(a, device: torch.device, backends: list[str], tmp: Path, data_root: Path) -> list[dict]:
    """mIoU of each backend built from a trained checkpoint on the toy val split, and the change vs eager."""
    from train.scoring import score_split

    ckpt = Path(a.checkpoint) if a.checkpoint else train_toy(tmp, data_root, a.train_steps, a.train_batch)
    model, info = load_trained_model(ckpt)
    root = Path(a.val_data) if a.val_data else data_root
    data = load_annotations(*resolve_split(root, "val"))
    onnx_dir = tmp / "accuracy"
    onnx_dir.mkdir(exist_ok=True)
    rows = []
    for b in backends:
        try:
            backend = make_backend(b, model, onnx_dir, info["crop"], info["crop_on"], device, a.threads, a.compile_mode)
            pred = Predictor(backend, info["crop"], batch_size=8)
            r = score_split(data, pred, "vita")
        except Exception as e:
            if b == "eager":
                raise
            SKIPPED[b] = f"failed in the accuracy run: {type(e).__name__}: {first_line(e)}"
            log(f"  accuracy {b}: skipped, {SKIPPED[b]}")
            continue
        rows.append({"backend": b, **{k: r[k] for k in ("mIoU_A", "mIoU_V", "mIoU_O")}, "n": r["n_instances"]})
        log(f"  accuracy {b}: mIoU_A {r['mIoU_A']:.2f}")
    ref = rows[0]
    for r in rows:
        for k in ("mIoU_A", "mIoU_V", "mIoU_O"):
            r["d_" + k] = r[k] - ref[k]
    return rows, ckpt, root, len(data.instances)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=["vita_dual"])
    p.add_argument("--backends", nargs="+", default=list(DEFAULT_BACKENDS), choices=ALL_BACKENDS,
                   help=f"default: {' '.join(DEFAULT_BACKENDS)}")
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 8])
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    p.add_argument("--iters", type=int, default=3, help="timed passes per backend per round at batch 1 (a quarter at larger batches)")
    p.add_argument("--warmup", type=int, default=4, help="untimed passes per backend before the rounds")
    p.add_argument("--size", type=int, default=224, help="crop side, pixels")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=torch.get_num_threads(), help="intra-op threads for every backend")
    p.add_argument("--compile-mode", default="default", help="torch.compile mode: default | reduce-overhead | max-autotune")
    p.add_argument("--data", help="export whose val split gives the timed crops and whose train split trains the "
                                  "accuracy model (default: a toy set of 300 / 60 128x128 images made here)")
    p.add_argument("--checkpoint", help="trained checkpoint for the accuracy table (default: train a toy one)")
    p.add_argument("--val-data", help="dataset folder whose val split scores the accuracy (default: a toy set)")
    p.add_argument("--train-steps", type=int, default=300)
    p.add_argument("--train-batch", type=int, default=16, help="batch size of the accuracy model's training (toy.toml's)")
    p.add_argument("--skip-accuracy", action="store_true")
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--json", help="also write the figures (and the skipped backends, with why) to this JSON file")
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("error: --device cuda but no CUDA device is available")
    torch.set_num_threads(a.threads)
    backends = []
    SKIPPED.clear()
    for b in a.backends:
        why = supported(b, device)
        if why:
            log(f"skipping {b}: {why}")
            SKIPPED[b] = why
        else:
            backends.append(b)
    if "eager" not in backends:
        backends.insert(0, "eager")
    from train.data.toy import export_toy_dataset

    result: dict = {"header": header(a, device), "device": str(device), "speed": [], "accuracy": [], "skipped": SKIPPED}
    if device.type == "cuda":
        result["gpu"] = torch.cuda.get_device_name(device)

    def save() -> None:
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            atomic_write(a.json, (json.dumps(result, indent=2) + "\n").encode())
    with tempfile.TemporaryDirectory(prefix="amodal-bench-") as tmp_s:
        tmp = Path(tmp_s)
        toy = Path(a.data) if a.data else export_toy_dataset(tmp / "toy", {"train": 300, "val": 60}, seed=0, size=128)
        if not a.skip_speed:
            crops = real_crops(toy, a.size, max(a.batch_sizes))
            for name in a.models:
                log(f"timing {name} ({', '.join(backends)}) at batch {a.batch_sizes}, {a.rounds} interleaved rounds")
                result["speed"] += time_model(name, a, device, crops, backends, tmp)
                save()
            print_speed(a, device, result["speed"])
        if not a.skip_accuracy:
            log("accuracy on the toy val split")
            # compile last: it builds a new graph for the accuracy model, the slowest start here
            acc_backends = sorted((b for b in backends if b != "eager-cl" and b not in SKIPPED), key=lambda b: b == "compile")
            result["accuracy"], ckpt, root, n = accuracy(a, device, acc_backends, tmp, toy)
            result["accuracy_source"] = (f"{ckpt if a.checkpoint else f'vita_dual_micro trained here ({a.train_steps} steps)'} "
                                         f"on {root if a.val_data or a.data else 'the toy val split (60 images)'}, {n} instances")
            save()
            print_accuracy(result)
    if result["speed"] and result["accuracy"]:
        print_target(result)
    for b, why in SKIPPED.items():
        print(f"not measured: {b}: {why}")
    save()
    return result


def print_target(result: dict, speedup: float = 1.5, points: float = 0.2) -> None:
    """Which backends reach issue 12's CPU target: >= 1.5x eager at batch 1, mIoU_A within 0.2 points."""
    first = result["speed"][0]["model"]
    fast = {r["backend"]: r["speedup"] for r in result["speed"] if r["model"] == first and r["batch"] == 1}
    acc = {r["backend"]: r["d_mIoU_A"] for r in result["accuracy"]}
    ok = [f"{b} ({fast[b]:.2f}x, {acc[b]:+.2f} points)" for b in fast
          if b in acc and b != "eager" and fast[b] >= speedup and abs(acc[b]) <= points]
    print(f"\ntarget (>= {speedup}x eager {first} at batch 1, mIoU_A within {points} points of eager): "
          + (f"met by {', '.join(ok)}" if ok else "not met by any backend"))


def header(a, device: torch.device) -> str:
    ort_version = "not installed"
    if importlib.util.find_spec("onnxruntime"):
        import onnxruntime as ort

        ort_version = ort.__version__
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu = platform.processor() or platform.machine()
    hw = f"CPU {cpu} ({os.cpu_count()} cores), {a.threads} threads, load average {load:.1f} now"
    if device.type == "cuda":
        hw += f"; GPU {torch.cuda.get_device_name(device)}, CUDA {torch.version.cuda}"
    return (f"torch {torch.__version__}, onnxruntime {ort_version}; {hw}; {a.size}x{a.size} crops; "
            f"median over {a.rounds} interleaved rounds")


def print_speed(a, device, rows: list[dict]) -> None:
    print(header(a, device))
    print("| model | backend | batch | ms / instance | instances / s | vs eager |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['backend']} | {r['batch']} | {r['ms_per_instance']:.1f} | "
              f"{r['instances_per_s']:.2f} | {r['speedup']:.2f}x |")
    sys.stdout.flush()


def print_accuracy(result: dict) -> None:
    print(f"\naccuracy: {result['accuracy_source']}")
    print("| backend | mIoU_A | mIoU_V | mIoU_O | change in mIoU_A (points) |")
    print("|---|---|---|---|---|")
    for r in result["accuracy"]:
        print(f"| {r['backend']} | {r['mIoU_A']:.2f} | {r['mIoU_V']:.2f} | {r['mIoU_O']:.2f} | {r['d_mIoU_A']:+.2f} |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
