"""Training input-path speed: samples per second of one worker process, no model.

Times what a DataLoader worker does for each training sample (read the image, decode the
RLE masks, crop on the visible box, resize, flip / mask / box augmentation) plus the collate
into a batch, on one thread, in a shuffled order as the trainer draws it. The colour jitter and
ImageNet normalisation run batched where the batch lands (``train.data.finish_batch``, on the
GPU when training there); a third setting adds them on this CPU. Settings run in interleaved
rounds: the decoded-image / per-instance-mask cache (the trainer's default), no cache.

    python benchmarks/data.py --data out/bench_data            # renders a 640x480 export there if empty
    python benchmarks/data.py --data runs/exp_cpu/dataset --crop-size 224 --batch-size 8

The target is 400 samples/s per core on 640x480 exports, so 4 workers feed > 1000 samples/s.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import torch  # noqa: E402

from train.data import AugmentSpec, CropDataset, CropSpec, finish_batch, load_annotations, resolve_split  # noqa: E402
from train.sampler import EpochBatches  # noqa: E402
from train.data.crop import CROP_SIZE_RULE, crop_size_ok  # noqa: E402


def render_export(out: Path, images: int) -> None:
    """A small 640x480 export of the default preset: few samples, masks are what matter here."""
    cmd = [sys.executable, str(ROOT / "pipeline" / "render.py"), "--preset", str(ROOT / "presets" / "default.toml"),
           "--out", str(out), "--num", str(images), "--set", "render.samples=2", "--set", "render.denoise=false"]
    print("rendering a benchmark export:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def time_epoch(dataset: CropDataset, batch_size: int, epoch: int, limit: int, finish: bool) -> tuple[int, float, float]:
    """(samples, wall seconds, process CPU seconds) of drawing and collating one shuffled epoch
    (and, with ``finish``, of ``finish_batch`` on the CPU as well)."""
    sampler = EpochBatches(len(dataset), batch_size, seed=0, epoch=epoch)
    collate = torch.utils.data.default_collate
    cpu = torch.device("cpu")
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for keys in sampler:
        batch = collate([dataset[k] for k in keys])
        if finish:
            finish_batch(batch, cpu)
        n += len(keys)
        if limit and n >= limit:
            break
    return n, time.perf_counter() - t0, time.process_time() - c0


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="out/bench_data", help="export folder (rendered there if it has no annotations)")
    p.add_argument("--split", default="train")
    p.add_argument("--render-images", type=int, default=6, help="images to render when --data is empty")
    p.add_argument("--crop-size", type=int, default=224)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds of each setting")
    p.add_argument("--limit", type=int, default=0, help="samples per round (0 = one epoch)")
    p.add_argument("--json", help="also write the medians to this JSON file")
    a = p.parse_args(argv)
    if not crop_size_ok(a.crop_size):  # the trainer's one cap (train/data/crop.py)
        p.error(f"--crop-size: expected {CROP_SIZE_RULE}, got {a.crop_size}")
    torch.set_num_threads(1)  # one worker process = one core
    ann, root = resolve_split(a.data, a.split)
    if not ann.is_file():
        render_export(Path(a.data), a.render_images)
    data = load_annotations(ann, root)
    sizes = {(im.width, im.height) for im in data.images.values()}
    print(f"{ann}: {len(data.images)} images {sorted(sizes)}, {len(data.instances)} instances; "
          f"crop {a.crop_size}, batch {a.batch_size}, augmentation on (flip, colour, mask morph, box jitter)")
    aug = AugmentSpec(box_jitter=0.05)
    crop = CropSpec(a.crop_size)
    # (cache MiB, finish_batch on this CPU too): the worker's part as the trainer runs it, the
    # same without the cache, and worker + finish_batch on the CPU (a CPU-only training run).
    settings = {"worker, cached": (1024, False), "worker, no cache": (0, False), "worker + finish, CPU": (1024, True)}
    results = {k: [] for k in settings}
    datasets = {k: CropDataset(data, crop, aug, cache_mb=mb, raw=True) for k, (mb, _) in settings.items()}
    for r in range(a.rounds + 1):  # round 0 warms the cache (first epoch of a run)
        for name, ds in datasets.items():
            n, wall, cpu = time_epoch(ds, a.batch_size, epoch=r, limit=a.limit, finish=settings[name][1])
            if r == 0:
                print(f"  first epoch, {name}: {n / wall:.0f} samples/s ({n / max(cpu, 1e-9):.0f} per CPU second)")
            else:
                results[name].append((n, wall, cpu))
    print(f"\nsamples/s of one worker process ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, {a.rounds} interleaved rounds, median):")
    print(f"{'input path':<20}{'samples/s':>12}{'per CPU s':>12}")
    med, med_cpu = {}, {}
    for name, rows in results.items():
        rates = sorted(n / w for n, w, _ in rows)
        cpu_rates = sorted(n / max(c, 1e-9) for n, _, c in rows)
        med[name], med_cpu[name] = rates[len(rates) // 2], cpu_rates[len(cpu_rates) // 2]
        print(f"{name:<20}{med[name]:>12.0f}{med_cpu[name]:>12.0f}")
    w, c = med["worker, cached"], med_cpu["worker, cached"]
    print(f"cache speed-up: {w / med['worker, no cache']:.2f}x wall, {c / med_cpu['worker, no cache']:.2f}x CPU")
    # On an idle core wall and CPU rates agree; on a shared machine the CPU rate is the core's.
    print(f"target 400 samples/s per worker core: {'met' if c >= 400 else 'NOT met'} per CPU second ({c:.0f}), "
          f"{'met' if w >= 400 else 'not met'} on the wall clock ({w:.0f}{', machine busy' if c > 1.5 * w else ''}); "
          f"4 workers on 4 free cores: ~{4 * c:.0f} samples/s")
    if a.json:
        from pipeline.core.base.fileio import write_json

        write_json(a.json, {"data": str(ann), "images": len(data.images), "instances": len(data.instances),
                            "crop_size": a.crop_size, "batch_size": a.batch_size, "rounds": a.rounds,
                            "samples_per_s": med, "samples_per_cpu_s": med_cpu})


if __name__ == "__main__":
    main()
