"""The occlusion distribution a preset's object mix gives, measured with the real pipeline.

Occlusion rates depend on the masks, not on photoreal pixels, so each run is the real
pipeline (the preset's bins, objects, physics drop, camera and mask renders) with the
photoreal render cut to its cheapest (``CHEAP``: 1 sample, no denoiser, no bounces, a grey
world) at ``--size``; ``pipeline.check``'s own ``check_dataset`` then counts every annotated
instance into the paper's bins. One row per candidate and seed, and one pooled over the
seeds; ``--per-family`` adds each family's own distribution (from the records, which name
each instance's family).

    python benchmarks/occlusion_mix.py                                   # every candidate, seeds 2025 and 7, 60 images
    python benchmarks/occlusion_mix.py --mix preset --mix slim --num 20 --seeds 2025
    python benchmarks/occlusion_mix.py --mix preset --set objects.count=[16,20] --num 20

Each run renders into ``--work``/<candidate>_s<seed>_n<num>_<w>x<h> (kept: a rerun resumes
or reuses it, and ``python -m pipeline.check DIR --target 43.50,33.69,22.81`` prints the same
figures from it). Exit status 0, or 1 when a render failed or a dataset has violations.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys

from pipeline.core.annotation.occlusion import OCCLUSION_BINS, PAPER_BIN_SHARES, dataset_bin_counts
from pipeline.core.checks.checks import check_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PAPER = tuple(PAPER_BIN_SHARES[name] for name, _, _ in OCCLUSION_BINS)  # ViTA-SimData, % low / medium / high
# The cheapest photoreal settings: the masks, poses and physics are untouched.
CHEAP = ("render.samples=1", "render.denoise=false", "render.max_bounces=0", "lighting.hdris=[]")
# The scene's own distribution: a preset's occlusion target (presets/vita_simdata.toml has one) is off.
UNTARGETED = ("occlusion.target=[]",)

SLIM = "presets/vita_simdata_slim.toml"
MIX = 'objects.families=["slim_box","can","bottle","carton"]'


def _bin(length: tuple, width: tuple) -> tuple:
    """Overrides for a bin of inner size ``length`` x ``width`` (each a [min, max] range, m)."""
    return (f"bin.inner_length_m=[{length[0]},{length[1]}]", f"bin.inner_width_m=[{width[0]},{width[1]}]")


UPRIGHT = ("physics.upright=1.0", "physics.drop_height_m=[0.0,0.03]")
CAMERA_70 = ("camera.height_m=[0.7,0.75]", "camera.focal_length_mm=[23.0,24.0]")
BIN_50 = _bin((0.48, 0.52), (0.35, 0.39))
# name -> (preset, overrides, what it is): the two presets, and the variants docs/objects.md
# reports, each as overrides of the slim-box preset (58 x 43 cm bin, dropped over the middle 70 %).
CANDIDATES = {
    "preset": ("presets/vita_simdata.toml", (), "presets/vita_simdata.toml as it is"),
    "slim": (SLIM, (), "presets/vita_simdata_slim.toml (slim boxes only)"),
    "slim_upright": (SLIM, UPRIGHT, "slim boxes spawned lying flat, dropped from 0-3 cm"),
    "slim_camera_70": (SLIM, CAMERA_70, "slim boxes, camera at 0.7-0.75 m with a 23-24 mm lens"),
    "slim_spread_05": (SLIM, ("physics.spawn_spread=0.5",), "slim boxes dropped over the middle 50 %"),
    "mix_58": (SLIM, (MIX,), "slim boxes, cans, bottles, cartons, 58 x 43 cm"),
    "mix_54_spread_10": (SLIM, (MIX, *_bin((0.52, 0.56), (0.38, 0.42)), "physics.spawn_spread=1.0"),
                         "the mix, 54 x 40 cm, dropped over the whole opening"),
    "mix_50": (SLIM, (MIX, *BIN_50), "the mix, 50 x 37 cm"),
    "mix_50_spread_10": (SLIM, (MIX, *BIN_50, "physics.spawn_spread=1.0"),
                         "the mix, 50 x 37 cm, dropped over the whole opening"),
    "mix_50_spread_05": (SLIM, (MIX, *BIN_50, "physics.spawn_spread=0.5"),
                         "the mix, 50 x 37 cm, dropped over the middle 50 %"),
    "mix_50_spread_10_camera_70": (SLIM, (MIX, *BIN_50, "physics.spawn_spread=1.0", *CAMERA_70),
                                   "the mix, 50 x 37 cm, whole opening, camera at 0.7-0.75 m, 23-24 mm"),
    "mix_50_upright": (SLIM, (MIX, *BIN_50, *UPRIGHT), "the mix, 50 x 37 cm, spawned standing, from 0-3 cm"),
    "mix_50_upright_half": (SLIM, (MIX, *BIN_50, "physics.upright=0.5"),
                            "the mix, 50 x 37 cm, half of them spawned standing"),
    "mix_50_damped": (SLIM, (MIX, *BIN_50, "physics.angular_damping=0.9"),
                      "the mix, 50 x 37 cm, angular damping 0.9 (cans roll less)"),
    "mix_47": (SLIM, (MIX, *_bin((0.45, 0.49), (0.33, 0.37))), "the mix, 47 x 35 cm"),
    "mix_47_spread_10": (SLIM, (MIX, *_bin((0.45, 0.49), (0.33, 0.37)), "physics.spawn_spread=1.0"),
                         "the mix, 47 x 35 cm, dropped over the whole opening"),
    "mix_44": (SLIM, (MIX, *_bin((0.42, 0.46), (0.31, 0.35))), "the mix, 44 x 33 cm"),
    "mix_44_square_spread_10": (SLIM, (MIX, *_bin((0.42, 0.46), (0.42, 0.46)), "physics.spawn_spread=1.0"),
                                "the mix, 44 x 44 cm, dropped over the whole opening"),
    "tubes_50": (SLIM, ('objects.families=["slim_box","can","bottle","tube"]', *BIN_50),
                 "slim boxes, cans, bottles, tubes, 50 x 37 cm"),
    "tubes_46": (SLIM, ('objects.families=["slim_box","can","bottle","tube"]', *_bin((0.44, 0.48), (0.32, 0.36))),
                 "slim boxes, cans, bottles, tubes, 46 x 34 cm"),
    "pouches_48": (SLIM, ('objects.families=["slim_box","can","bottle","pouch"]', *_bin((0.46, 0.50), (0.34, 0.38))),
                   "slim boxes, cans, bottles, pouches, 48 x 36 cm"),
    "wine_50_spread_10": (SLIM, ('objects.families=["slim_box","can","bottle","tall_bottle"]', *BIN_50,
                                 "physics.spawn_spread=1.0"),
                          "slim boxes, cans, bottles, wine bottles, 50 x 37 cm, whole opening"),
}


def run_dir(work: str, name: str, seed: int, num: int, size: tuple) -> str:
    return os.path.join(work, f"{name}_s{seed}_n{num}_{size[0]}x{size[1]}")


def render_command(preset: str, out: str, num: int, seed: int, size: tuple, sets) -> list[str]:
    """The ``pipeline/render.py`` command of one run (printed, so a row can be reproduced by hand)."""
    cmd = [sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset", os.path.join(ROOT, preset),
           "--out", out, "--num", str(num), "--seed", str(seed)]
    for s in (*CHEAP, *UNTARGETED, f"camera.width_px={size[0]}", f"camera.height_px={size[1]}", *sets):
        cmd += ["--set", s]
    return cmd


def family_rates(out: str) -> dict:
    """{family: [occlusion rate]} over every annotated instance in a dataset's records."""
    rates = {}
    for path in sorted(glob.glob(os.path.join(out, "records", "*", "*.json"))):
        with open(path, encoding="utf-8") as fh:
            for ann in json.load(fh)["annotations"]:
                rates.setdefault(ann["family"], []).append(float(ann["occlude_rate"]))
    return rates


def shares(rates) -> list[float]:
    """Percent of ``rates`` in each of ``OCCLUSION_BINS``, as the checker bins them."""
    counts = dataset_bin_counts(list(rates))
    return [100.0 * counts[name] / max(len(rates), 1) for name, _, _ in OCCLUSION_BINS]


def row(label: str, images: int, rates) -> str:
    got = shares(rates)
    gap = max(abs(g - t) for g, t in zip(got, PAPER))
    return (f"| {label} | {images} | {len(rates)} | {got[0]:.1f} | {got[1]:.1f} | {got[2]:.1f} | {gap:.1f} |")


def _size(text: str) -> tuple:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    return w, h


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mix", action="append", choices=sorted(CANDIDATES),
                   help="candidate to measure (repeatable; default all)")
    p.add_argument("--seeds", default="2025,7", help="master seeds, comma-separated (default 2025,7)")
    p.add_argument("--num", type=int, default=60, help="images per run, split as the preset's 383/200 (default 60)")
    p.add_argument("--size", type=_size, default=(320, 240), help="image size of the runs (default 320x240)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="one more preset override for every candidate (name the work folder apart with --tag)")
    p.add_argument("--tag", default="", help="appended to each candidate's folder name (runs with --set)")
    p.add_argument("--work", default=os.path.join(ROOT, "out", "occlusion_mix"), help="folder of the runs")
    p.add_argument("--per-family", action="store_true", help="also print each family's own distribution")
    a = p.parse_args(argv)
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        print(f"error: --seeds {a.seeds!r}: expected integers separated by commas", file=sys.stderr)
        return 2
    if a.set and not a.tag:
        print("error: --set needs --tag, so the runs do not reuse the folders of the candidate as it is",
              file=sys.stderr)
        return 2
    failed = False
    lines = []
    for name in a.mix or list(CANDIDATES):
        preset, sets, what = CANDIDATES[name]
        sets = (*sets, *a.set)
        pooled, pooled_images, fams = [], 0, {}
        for seed in seeds:
            out = run_dir(a.work, name + a.tag, seed, a.num, a.size)
            cmd = render_command(preset, out, a.num, seed, a.size, sets)
            print("$ " + " ".join(cmd[1:]), flush=True)
            if subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode:
                print(f"render failed: {out}", file=sys.stderr)
                failed = True
                continue
            report = check_dataset(out)
            if not report.ok:
                print(f"{out}: {len(report.all_violations)} violations (python -m pipeline.check {out})",
                      file=sys.stderr)
                failed = True
            rates = [r for split in report.rates.values() for r in split]
            images = sum(n for n, _ in report.counts.values())
            lines.append(row(f"{name + a.tag}, seed {seed}", images, rates))
            pooled += rates
            pooled_images += images
            for fam, rs in family_rates(out).items():
                fams.setdefault(fam, []).extend(rs)
        if len(seeds) > 1 and pooled:
            lines.append(row(f"{name + a.tag}, seeds {'+'.join(map(str, seeds))}", pooled_images, pooled))
        if a.per_family:
            for fam, rs in sorted(fams.items()):
                lines.append(row(f"{name + a.tag}: {fam} only", pooled_images, rs))
    print(f"\n{a.num} images per run at {a.size[0]}x{a.size[1]}; paper (ViTA-SimData): "
          f"{PAPER[0]:.2f} / {PAPER[1]:.2f} / {PAPER[2]:.2f} % low / medium / high")
    print("| run | images | instances | low % | medium % | high % | largest gap |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(lines))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
