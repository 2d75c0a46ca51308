"""Inference speed of ViTA-Seg models: ms per instance at batch 1 and instances/s batched.

Forward pass only, as the paper times it (REFERENCE.md section 3): 10 warm-up passes, the
device synchronised before and after each timed pass. CPU in float32; CUDA (when present)
with bf16 autocast.

    python benchmarks/inference.py                          # vita_single and vita_dual, CPU (+ CUDA)
    python benchmarks/inference.py --models vita_dual_micro --batch-sizes 1 16 64
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from train.models import build_model  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_passes(model, x: torch.Tensor, warmup: int, iters: int, bf16: bool) -> list[float]:
    """Seconds of each of ``iters`` timed forward passes after ``warmup`` untimed ones."""
    device = x.device
    times = []
    with torch.inference_mode(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        for i in range(warmup + iters):
            _sync(device)
            t0 = time.perf_counter()
            model(x)
            _sync(device)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return times


def bench(name: str, device: torch.device, batch_sizes: list[int], warmup: int, iters: int, size: int) -> list[dict]:
    """One row per batch size for model ``name`` on ``device``."""
    torch.manual_seed(0)
    model = build_model(name, size).to(device).eval()
    bf16 = device.type == "cuda"
    rows = []
    for b in batch_sizes:
        x = torch.randn(b, 4, size, size, device=device)
        n_warm, n_iter = (warmup, iters) if b == 1 else (max(2, warmup // 5), max(3, iters // 4))
        t = time_passes(model, x, n_warm, n_iter, bf16)
        med = statistics.median(t)
        rows.append({"model": name, "device": device.type + (" bf16" if bf16 else " fp32"), "batch": b,
                     "ms_per_instance": 1000 * med / b, "instances_per_s": b / med, "passes": n_iter})
        print(f"  {name} {rows[-1]['device']} batch {b}: {rows[-1]['ms_per_instance']:.1f} ms/instance", file=sys.stderr, flush=True)
    return rows


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=["vita_single", "vita_dual"])
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 8, 32])
    p.add_argument("--cpu-batch-sizes", nargs="+", type=int, help="batch sizes on CPU (default: --batch-sizes capped at 8)")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--iters", type=int, default=20, help="timed passes at batch 1")
    p.add_argument("--size", type=int, default=224, help="crop side, pixels")
    p.add_argument("--device", choices=("all", "cpu", "cuda"), default="all")
    a = p.parse_args(argv)
    devices = []
    if a.device in ("all", "cpu"):
        devices.append(torch.device("cpu"))
    if a.device in ("all", "cuda") and torch.cuda.is_available():
        devices.append(torch.device("cuda"))
    if a.device == "cuda" and not devices:
        raise SystemExit("error: --device cuda but no CUDA device is available")
    rows = []
    for device in devices:
        sizes = a.batch_sizes if device.type == "cuda" else (a.cpu_batch_sizes or [b for b in a.batch_sizes if b <= 8])
        for name in a.models:
            rows += bench(name, device, sizes, a.warmup, a.iters, a.size)
    cpu = platform.processor() or platform.machine()
    hw = f"CPU {cpu}, {torch.get_num_threads()} threads" + (f"; GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else "")
    print(f"torch {torch.__version__}; {hw}; {a.size}x{a.size} crops; median of timed passes")
    print("| model | device | batch | ms / instance | instances / s |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['device']} | {r['batch']} | {r['ms_per_instance']:.1f} | {r['instances_per_s']:.1f} |")
    return rows


if __name__ == "__main__":
    main()
