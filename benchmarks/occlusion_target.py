"""What an occlusion target reaches with a preset's objects, measured on masks alone.

The choice of a targeted run depends on its candidates' mask counts only, and candidate c of
drop d is the same drop whatever the target (``plan.candidate_jobs``). So this renders, once
per seed, every candidate of every drop of the plan and the calibration drops with the run's
own code (``occlusion_run.evaluate_drop``: physics, the amodal pass, a 1-sample Object Index
render, the renderer's annotation code), keeps their bin counts in ``--work``, and then
applies the run's rule (``occlusion_target.choose_group``, ``predict``) for each target and
number of candidates: what ``pipeline/render.py`` with ``occlusion.target`` would keep, without
its photoreal renders. A target the calibration predicts to miss is shown as refused, as the
run would refuse it.

    python benchmarks/occlusion_target.py measure --seed 2025 --num 120 --candidates 6
    python benchmarks/occlusion_target.py report --seed 2025 --seed 7 --num 120 --candidates 4,5
    python benchmarks/occlusion_target.py effects --seed 2025 --seed 7 --candidates 5 --targets vita_simdata
    python benchmarks/occlusion_target.py summary --seed 2025 --seed 7 --out docs/occlusion_target.json
    python benchmarks/occlusion_target.py picture --counts docs/occlusion_target.json --candidates 5 \
        --out docs/occlusion_target.png

``measure`` appends one line per judged drop to ``--work``/<tag>_s<seed>.jsonl and resumes from
it; ``report`` reads the files (the drops measured so far) and prints one row per seed,
target and candidates.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from pipeline.cli import preset_config
from pipeline.core.annotation.occlusion import OCCLUSION_BINS, PAPER_BIN_SHARES
from pipeline.core.scene.plan import calibration_drops, candidate_jobs, group_choices, plan_images
from pipeline.core.targets.occlusion_target import choose_group, largest_gap, predict, shares_of

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PAPER = tuple(PAPER_BIN_SHARES[name] for name, _, _ in OCCLUSION_BINS)
# The paper's table (REFERENCE.md section 9), asked of the same objects.
TARGETS = {"vita_simdata": PAPER, "kins": (23.08, 45.12, 31.80), "cocoa": (58.88, 29.96, 11.16)}
# The issue's bar for each (points per bin): the preset's own target 3, the other data sets' 5,
# as a run given them with --set occlusion.tolerance=5 would refuse or report them.
TOLERANCE = {"vita_simdata": 3.0, "kins": 5.0, "cocoa": 5.0}
CHEAP = ("render.samples=1", "render.denoise=false", "render.max_bounces=0", "lighting.hdris=[]")


def _config(preset: str, seed: int, num: int, size: tuple, candidates: int, sets=()):
    return preset_config(preset, [*CHEAP, f"camera.width_px={size[0]}", f"camera.height_px={size[1]}",
                                  f"output.seed={seed}", f"output.num_train={num}", "output.num_val=0",
                                  f"occlusion.target={list(PAPER)}", f"occlusion.candidates={candidates}", *sets])


def _path(work: str, tag: str, seed: int) -> str:
    return os.path.join(work, f"{tag}_s{seed}.jsonl")


def _read(path: str) -> dict:
    """{(kind, index, candidate): counts} of a measure file."""
    out = {}
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if line.strip():
                    r = json.loads(line)
                    out[(r["kind"], r["index"], r["candidate"])] = r
    return out


def measure(a) -> int:
    import bpy

    from pipeline.generate import load_libraries
    from pipeline.occlusion_run import evaluate_drop

    cfg = _config(a.preset, a.seed, a.num, a.size, a.candidates, a.set)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    libraries = load_libraries(cfg)
    path = _path(a.work, a.tag, a.seed)
    os.makedirs(a.work, exist_ok=True)
    done = _read(path)
    # Candidates 0 to --first - 1 of every drop first, then the rest, then the calibration drops:
    # a measure stopped early still holds whole groups at --first candidates.
    drops = [drop for group in group_choices(plan_images(cfg)) for drop in group]
    first = min(a.first, a.candidates)
    todo = [("drop", d, c, candidate_jobs(drop, c)) for d, drop in enumerate(drops) for c in range(first)]
    todo += [("drop", d, c, candidate_jobs(drop, c)) for d, drop in enumerate(drops)
             for c in range(first, a.candidates)]
    todo += [("pool", d, 0, jobs) for d, jobs in enumerate(calibration_drops(cfg)[:a.pool])]
    with open(path, "a", encoding="utf-8") as fh:
        for kind, index, c, jobs in todo:
            if (kind, index, c) in done:
                continue
            t = time.perf_counter()
            r = evaluate_drop(cfg, libraries, jobs, bpy.context.scene)
            fh.write(json.dumps({"kind": kind, "index": index, "candidate": c, "counts": r.counts.tolist(),
                                 "seconds": r.seconds, "stats": r.stats}) + "\n")
            fh.flush()
            print(f"{kind} {index} candidate {c}: {r.counts.tolist()} in {time.perf_counter() - t:.1f} s", flush=True)
    return 0


def load_counts(a) -> dict:
    """{seed: {"pool": [counts], "drops": {drop index: [counts of candidates 0, 1, ...]}}} from
    the measure files (whole candidates only), or from ``--counts`` (what ``summary`` wrote)."""
    if a.counts:
        with open(a.counts, encoding="utf-8") as fh:
            data = json.load(fh)
        return {int(seed): {"pool": v["pool"], "drops": {int(d): c for d, c in v["drops"].items()}}
                for seed, v in data["seeds"].items()}
    out = {}
    for seed in a.seed_list:
        rows = _read(_path(a.work, a.tag, seed))
        drops = {}
        for (kind, d, c), r in sorted(rows.items()):
            if kind == "drop" and len(drops.setdefault(d, [])) == c:
                drops[d].append(r["counts"])
        out[seed] = {"pool": [r["counts"] for (k, _, _), r in sorted(rows.items()) if k == "pool"], "drops": drops}
    return out


def results(data: dict, cfg, target, k: int, tolerance: float) -> dict | None:
    """The run's choice at ``k`` candidates over the whole groups measured: images, the
    prediction (and whether the run refuses), kept and untargeted counts."""
    pool = np.array(data["pool"] if len(data["pool"]) >= 8 else [c[0] for c in data["drops"].values()])
    kept, own, images = [], [], 0
    for group in group_choices(plan_images(cfg)):
        ids = [drop[0].drop - 1 for drop in group]
        if not all(len(data["drops"].get(d, ())) >= k for d in ids):
            break  # measured so far: whole groups only
        counts = [data["drops"][d][:k] for d in ids]
        kept += [counts[i][c] for i, c in enumerate(choose_group(counts, target))]
        own += [counts[i][0] for i in range(len(ids))]
        images += len(ids)
    if not images or not len(pool):
        return None
    pred = predict(pool, target, k, cfg.occlusion.group).predicted
    return {"images": images, "pool": len(pool), "pool_from": "calibration drops" if len(data["pool"]) >= 8
            else "candidates 0 of the drops", "predicted": pred, "refused": largest_gap(pred, target) > tolerance,
            "kept": kept, "own": own}


def _f(shares) -> str:
    return " / ".join(f"{x:.1f}" for x in shares)


def report(a) -> int:
    data = load_counts(a)
    print("| seed (prediction from) | target | candidates | images | refused up front | predicted % | reached % "
          "low / medium / high | untargeted % | largest gap |")
    print("|---|---|---|---|---|---|---|---|---|")
    for seed, d in data.items():
        cfg = _config(a.preset, seed, a.num, a.size, max(a.candidates_list), a.set)
        for name in a.targets:
            target = TARGETS[name]
            for k in a.candidates_list:
                r = results(d, cfg, target, k, TOLERANCE[name])
                if r is None:
                    continue
                got = shares_of(r["kept"])
                print(f"| {seed} ({r['pool']} {r['pool_from']}) | {name} {' / '.join(f'{x:.2f}' for x in target)} | "
                      f"{k} | {r['images']} | {'yes' if r['refused'] else 'no'} | {_f(r['predicted'])} | {_f(got)} | "
                      f"{_f(shares_of(r['own']))} | {largest_gap(got, target):.1f} |")
    return 0


def effects(a) -> int:
    """What the choice changed besides occlusion, per target (pooled over the seeds, at the
    largest --candidates): the kept candidates' figures against candidates 0 (from --work)."""
    from pipeline.core.targets.occlusion_effects import format_effects, summarize

    k = max(a.candidates_list)
    for name in a.targets:
        kept, own = [], []
        for seed in a.seed_list:
            rows = _read(_path(a.work, a.tag, seed))
            cfg = _config(a.preset, seed, a.num, a.size, k, a.set)
            for group in group_choices(plan_images(cfg)):
                ids = [drop[0].drop - 1 for drop in group]
                if not all(("drop", d, c) in rows for d in ids for c in range(k)):
                    break
                choice = choose_group([[rows[("drop", d, c)]["counts"] for c in range(k)] for d in ids], TARGETS[name])
                for d, c in zip(ids, choice):
                    kept += rows[("drop", d, c)]["stats"]
                    own += rows[("drop", d, 0)]["stats"]
        if kept:
            print(f"{name}, {len(kept)} images, {k} candidates: targeted against untargeted")
            print("\n".join(format_effects(summarize(kept), summarize(own))))
    return 0


def summary(a) -> int:
    """Write the measured counts (no stats) to ``--out``: what ``report`` and ``picture`` read with ``--counts``."""
    data = load_counts(a)
    out = {"preset": os.path.relpath(a.preset, ROOT), "size": list(a.size), "num": a.num,
           "seeds": {str(s): {"pool": v["pool"], "drops": {str(k): c for k, c in v["drops"].items()}}
                     for s, v in data.items()}}
    from pipeline.core.base.fileio import write_json

    write_json(a.out, out)
    print(f"wrote {a.out}")
    return 0


def picture(a) -> int:
    """Target, untargeted and reached shares for each target, pooled over the seeds, at the
    preset's own number of candidates."""
    from pipeline.core.checks.pictures import occlusion_share_bars, save_picture

    data = load_counts(a)
    panels = []
    for name in a.targets:
        target, kept, own, refused, images = TARGETS[name], [], [], False, 0
        for seed, d in data.items():
            cfg = _config(a.preset, seed, a.num, a.size, a.candidates, a.set)
            r = results(d, cfg, target, a.candidates, TOLERANCE[name])
            if r:
                kept, own, images = kept + r["kept"], own + r["own"], images + r["images"]
                refused = refused or r["refused"]
        title = f"{name}{' (refused up front)' if refused else ''}, {images} images"
        panels.append((title, {"target": target, "untargeted": shares_of(own), "reached": shares_of(kept)}))
    save_picture(occlusion_share_bars(panels), a.out)
    print(f"wrote {a.out}")
    return 0


def _size(text: str) -> tuple:
    w, h = (int(x) for x in text.lower().split("x"))
    return w, h


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", choices=("measure", "report", "effects", "summary", "picture"))
    p.add_argument("--preset", default=os.path.join(ROOT, "presets", "vita_simdata.toml"))
    p.add_argument("--seed", type=int, action="append", help="master seed (repeatable for report)")
    p.add_argument("--num", type=int, default=120, help="images (default 120)")
    p.add_argument("--size", type=_size, default=(320, 240), help="image size (default 320x240, as occlusion_mix)")
    p.add_argument("--candidates", default="6", help="candidates per drop (measure: the most; report: a list, 4,6)")
    p.add_argument("--targets", default="vita_simdata,kins,cocoa", help=f"report: of {', '.join(TARGETS)}")
    p.add_argument("--first", type=int, default=5, help="measure: candidates of every drop before the rest "
                                                         "(default 5, the preset's)")
    p.add_argument("--pool", type=int, default=40, help="measure: calibration drops, last (default 40)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--tag", default="vita", help="name of the measure files")
    p.add_argument("--work", default=os.path.join(ROOT, "out", "occlusion_target"))
    p.add_argument("--counts", help="report, picture: read the counts ``summary`` wrote instead of --work")
    p.add_argument("--out", help="summary: the counts file to write; picture: the PNG")
    a = p.parse_args(argv)
    a.seed_list = a.seed or [2025]
    a.candidates_list = [int(x) for x in a.candidates.split(",")]
    a.candidates = max(a.candidates_list)
    a.targets = a.targets.split(",")
    if a.mode == "measure":
        a.seed = a.seed_list[0]
        return measure(a)
    return {"report": report, "effects": effects, "summary": summary, "picture": picture}[a.mode](a)


if __name__ == "__main__":
    raise SystemExit(main())
