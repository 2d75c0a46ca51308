"""The occlusion distribution that random overlap alone gives, without physics.

A "dead leaves" model of a top-view bin: N rectangles (lengths and aspect ratios drawn from
the given ranges) at random positions and orientations in a bin-sized region, stacked in
random order, each one's occlusion rate the share of its area under the ones above it. It
answers "could any fill level reach a target distribution if objects just overlapped at
random?", which the physics runs cannot (settling objects slide into gaps rather than
overlap). Pure numpy; a few seconds per row.

``--mix`` draws each rectangle from a weighted mix of the procedural families' lying-down
top-view outlines (``OUTLINES``: each family's generator ranges from pipeline/core/scene/assets.py,
a can or bottle as the rectangle of its side view), to rank candidate mixes for
``presets/vita_simdata.toml`` before measuring them with the physics
(benchmarks/occlusion_mix.py).

    python benchmarks/occlusion_model.py                      # compact and long objects, 5 fill levels
    python benchmarks/occlusion_model.py --length 150,300 --aspect 0.15,0.35 --count 17
    python benchmarks/occlusion_model.py --mix slim_box:2,can,bottle,carton --bin 430,580 --scales 0.8,0.9,1.0
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline.core.annotation.occlusion import OCCLUSION_BINS, PAPER_BIN_SHARES, dataset_bin_counts

PAPER = tuple(PAPER_BIN_SHARES[name] for name, _, _ in OCCLUSION_BINS)


def _ratio(length, aspect):
    """An outline drawn as a length (mm) and a width as a share of it."""
    return lambda rng: (lambda ln: (ln, rng.uniform(*aspect) * ln))(rng.uniform(*length))


def _sides(length, width):
    """An outline drawn as a length and a width, both in mm (a revolved body: height, diameter)."""
    return lambda rng: (rng.uniform(*length), rng.uniform(*width))


# Each family's top-view outline lying down, (length, width) mm, from its generator's ranges.
OUTLINES = {
    "can": _sides((70, 160), (52, 84)), "bottle": _sides((120, 180), (50, 80)),
    "box": _ratio((60, 160), (0.4, 0.9)), "jar": _sides((70, 130), (70, 110)),
    "mug": _sides((80, 105), (70, 94)), "cup": _sides((70, 110), (64, 90)),
    "tube": _sides((100, 180), (30, 60)), "pouch": _sides((100, 180), (70, 130)),
    "carton": _ratio((160, 300), (0.2, 0.45)), "tall_bottle": _sides((220, 320), (60, 84)),
    "canister": _sides((180, 260), (70, 84)), "slim_box": _ratio((200, 330), (0.12, 0.22)),
}


def occlusion_rates(count: int, length_mm: tuple, aspect: tuple, bin_mm: tuple, trials: int,
                    rng: np.random.Generator, px_mm: float = 2.0) -> np.ndarray:
    """Occlusion rates of every rectangle over ``trials`` random bins (one shape range)."""
    return mix_rates(count, [_ratio(length_mm, aspect)], [1.0], bin_mm, trials, rng, px_mm)


def mix_rates(count: int, outlines: list, weights: list, bin_mm: tuple, trials: int,
              rng: np.random.Generator, px_mm: float = 2.0) -> np.ndarray:
    """Occlusion rates of every rectangle over ``trials`` random bins, each rectangle's outline
    (a callable ``rng -> (length, width)``, mm) drawn from ``outlines`` with ``weights``."""
    h, w = bin_mm
    p = np.asarray(weights, float) / np.sum(weights)
    yy, xx = np.mgrid[0:h:px_mm, 0:w:px_mm]
    rates = []
    for _ in range(trials):
        cover = np.zeros(xx.shape, bool)
        masks = []
        for _ in range(count):
            # one outline draws nothing extra, so the single-shape rows stay as they were measured
            ln, wd = outlines[int(rng.choice(len(outlines), p=p)) if len(outlines) > 1 else 0](rng)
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


def parse_mix(text: str) -> tuple[list, list]:
    """``"slim_box:2,can,bottle"`` -> (family names, weights); a family without a weight weighs 1."""
    names, weights = [], []
    for part in text.split(","):
        name, _, weight = part.strip().partition(":")
        if name not in OUTLINES:
            raise argparse.ArgumentTypeError(f"--mix: unknown family {name!r} (one of {', '.join(OUTLINES)})")
        try:
            weights.append(float(weight) if weight else 1.0)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--mix: weight of {name!r} is not a number: {weight!r}") from None
        if weights[-1] <= 0:
            raise argparse.ArgumentTypeError(f"--mix: weight of {name!r} must be positive")
        names.append(name)
    return names, weights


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
    p.add_argument("--mix", type=parse_mix, action="append", metavar="FAMILY[:WEIGHT],...",
                   help="a weighted mix of the families' outlines instead of --length / --aspect (repeatable)")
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
    if a.mix:
        groups = [(", ".join(f"{n}:{w:g}" for n, w in zip(*m)), [OUTLINES[n] for n in m[0]], m[1]) for m in a.mix]
        print("| mix | bin mm | low % | medium % | high % | largest gap |")
        print("|---|---|---|---|---|---|")
    else:
        groups = [(f"{ln[0]:.0f}-{ln[1]:.0f} | {asp[0]:.2f}-{asp[1]:.2f}", [_ratio(ln, asp)], [1.0])
                  for ln, asp in zip(lengths, aspects)]
        print("| length mm | width / length | bin mm | low % | medium % | high % | largest gap |")
        print("|---|---|---|---|---|---|---|")
    for label, outlines, weights in groups:
        for s in (float(x) for x in a.scales.split(",")):
            box = (a.bin[0] * s, a.bin[1] * s)
            got = shares(mix_rates(a.count, outlines, weights, box, a.trials, rng))
            gap = max(abs(g - t) for g, t in zip(got, PAPER))
            print(f"| {label} | {box[1]:.0f} x {box[0]:.0f} | "
                  f"{got[0]:.1f} | {got[1]:.1f} | {got[2]:.1f} | {gap:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
