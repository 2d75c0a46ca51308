"""The occlusion distribution that random overlap alone gives, without physics.

A "dead leaves" model of a top-view bin: N rectangles (lengths and aspect ratios drawn from
the given ranges) at random positions and orientations in a bin-sized region, stacked in
random order, each one's occlusion rate the share of its area under the ones above it. It
answers "could any fill level reach a target distribution if objects just overlapped at
random?", which the physics runs cannot (settling objects slide into gaps rather than
overlap). Pure numpy; a few seconds per row.

    python benchmarks/occlusion_model.py                      # compact and long objects, 5 fill levels
    python benchmarks/occlusion_model.py --length 150,300 --aspect 0.15,0.35 --count 17
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline.core.occlusion import OCCLUSION_BINS, PAPER_BIN_SHARES, dataset_bin_counts

PAPER = tuple(PAPER_BIN_SHARES[name] for name, _, _ in OCCLUSION_BINS)


def occlusion_rates(count: int, length_mm: tuple, aspect: tuple, bin_mm: tuple, trials: int,
                    rng: np.random.Generator, px_mm: float = 2.0) -> np.ndarray:
    """Occlusion rates of every rectangle over ``trials`` random bins."""
    h, w = bin_mm
    yy, xx = np.mgrid[0:h:px_mm, 0:w:px_mm]
    rates = []
    for _ in range(trials):
        cover = np.zeros(xx.shape, bool)
        masks = []
        for _ in range(count):
            ln = rng.uniform(*length_mm)
            wd = rng.uniform(*aspect) * ln
            # centres keep two thirds of the length inside the bin (the middle, for one larger than it)
            cx = rng.uniform(min(ln / 3, w / 2), max(w - ln / 3, w / 2))
            cy = rng.uniform(min(ln / 3, h / 2), max(h - ln / 3, h / 2))
            th = rng.uniform(0.0, np.pi)
            dx, dy = xx - cx, yy - cy
            u, v = dx * np.cos(th) + dy * np.sin(th), -dx * np.sin(th) + dy * np.cos(th)
            masks.append((np.abs(u) < ln / 2) & (np.abs(v) < wd / 2))
        for m in reversed(masks):  # the last one placed lies on top
            area = m.sum()
            if area:
                rates.append((m & cover).sum() / area)
            cover |= m
    return np.array(rates)


def shares(rates: np.ndarray) -> tuple:
    """Percent of ``rates`` in each of the paper's bins (low, medium, high), as the checker bins them."""
    counts, n = dataset_bin_counts(rates), len(rates)
    return tuple(100.0 * counts[name] / n if n else float("nan") for name, _, _ in OCCLUSION_BINS)


def _pair(text: str) -> tuple:
    a, b = (float(x) for x in text.split(","))
    return a, b


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=17, help="objects per bin (default 17, the middle of 15-20)")
    p.add_argument("--length", type=_pair, action="append", metavar="MIN,MAX",
                   help="object length range, mm (repeatable; default 60,160 and 150,300)")
    p.add_argument("--aspect", type=_pair, action="append", metavar="MIN,MAX",
                   help="width / length range, one per --length (default 0.4,0.9 and 0.15,0.35)")
    p.add_argument("--bin", type=_pair, default=(270.0, 360.0), metavar="H,W", help="base bin size, mm")
    p.add_argument("--scales", default="1.0,1.4,1.8,2.2,2.6", help="bin scale factors (fill levels) to try")
    p.add_argument("--trials", type=int, default=25, help="random bins per row (default 25)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    lengths = a.length or [(60.0, 160.0), (150.0, 300.0)]
    aspects = a.aspect or [(0.4, 0.9), (0.15, 0.35)][:len(lengths)]
    if len(aspects) != len(lengths):
        p.error("give one --aspect per --length")
    rng = np.random.default_rng(a.seed)
    print(f"{a.count} objects per bin, {a.trials} bins per row; paper (ViTA-SimData): "
          f"{PAPER[0]:.2f} / {PAPER[1]:.2f} / {PAPER[2]:.2f} % low / medium / high")
    print("| length mm | width / length | bin mm | low % | medium % | high % | largest gap |")
    print("|---|---|---|---|---|---|---|")
    for ln, asp in zip(lengths, aspects):
        for s in (float(x) for x in a.scales.split(",")):
            box = (a.bin[0] * s, a.bin[1] * s)
            got = shares(occlusion_rates(a.count, ln, asp, box, a.trials, rng))
            gap = max(abs(g - t) for g, t in zip(got, PAPER))
            print(f"| {ln[0]:.0f}-{ln[1]:.0f} | {asp[0]:.2f}-{asp[1]:.2f} | {box[1]:.0f} x {box[0]:.0f} | "
                  f"{got[0]:.1f} | {got[1]:.1f} | {got[2]:.1f} | {gap:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
