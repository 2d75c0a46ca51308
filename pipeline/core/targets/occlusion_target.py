"""Reaching an occlusion target: which candidate drop each kept drop is, decided the same
way whatever order the drops, shards or resumed runs render in.

Why not tune scene knobs (Meta-Sim's way) or pick greedily: a knob moves all three bins at
once (docs/objects.md measured 21 mixes without lifting medium), and a greedy pick depends
on the images picked before it, so a shard or a resumed run would pick otherwise. Here each
drop has ``occlusion.candidates`` candidate drops (candidate 0 is the drop the run renders
without a target, the others have their own seeds, ``plan.candidate_jobs``), each judged by
its cheap mask pass, and the drops are chosen in fixed groups of ``occlusion.group``
consecutive drops of the plan (a shard takes whole groups):

- a candidate with bin counts ``n`` (instances, low / medium / high) pulls the pooled shares
  off the target shares ``t`` (fractions) by ``d = n - t * sum(n)``; a group keeps the
  candidates whose deviations sum closest to zero (:func:`choose_group`, exact; among
  equally near choices the one that changes the fewest drops). The choice depends on the group's own candidates alone, so it is the same in
  any order, shard or resumed run, and each group meets the target up to a few instances:
  a fixed per-drop rule (a tilted or best-of-K pick) leaves the sampling noise of the
  drops, about 2.5 points over 120 images even when calibrated on thousands of drops;
- before the run, ``occlusion.calibration_drops`` mask-only drops (``plan.calibration_drops``)
  predict what the groups will reach (:func:`predict`: groups resampled from them); a target
  predicted to miss by more than ``occlusion.tolerance`` is refused before any photoreal
  render, with the closest distribution and the knob to turn (:func:`refusal`).

Everything here is numpy on bin counts; ``pipeline/occlusion_run.py`` renders the masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BIN_NAMES", "Prediction", "bin_counts", "shares_of", "deviations", "choose_group", "predict",
           "largest_gap", "refusal", "format_comparison", "miss_line"]

BIN_NAMES = ("low", "medium", "high")
RESAMPLED_GROUPS = 64  # groups resampled from the calibration drops for a prediction
_RESAMPLE_SEED = 0x0CC1  # the resampling's seed: a prediction is a pure function of the calibration drops


@dataclass(frozen=True)
class Prediction:
    """What the calibration drops predict for a target.

    Attributes:
        predicted: (3,) percent per bin the groups' choice gives over many drops.
        untargeted: (3,) percent per bin of the calibration drops themselves (no target).
        instances_per_drop: (kept, untargeted) mean instances per drop.
        changed: share of drops whose kept candidate is not candidate 0.
    """

    predicted: tuple
    untargeted: tuple
    instances_per_drop: tuple
    changed: float

    def to_json(self) -> dict:
        return {"predicted": list(self.predicted), "untargeted": list(self.untargeted),
                "instances_per_drop": list(self.instances_per_drop), "changed": self.changed}

    @classmethod
    def from_json(cls, data: dict) -> "Prediction":
        return cls(predicted=tuple(float(x) for x in data["predicted"]),
                   untargeted=tuple(float(x) for x in data["untargeted"]),
                   instances_per_drop=tuple(float(x) for x in data["instances_per_drop"]),
                   changed=float(data["changed"]))


def bin_counts(rates, edges=(0.2, 0.5)) -> np.ndarray:
    """(3,) int64 instances per bin of occlusion ``rates`` (fractions): low below ``edges[0]``,
    medium below ``edges[1]``, high from it up to 1 (the checker's rule, ``occlusion.dataset_bin``)."""
    r = np.asarray(list(rates), dtype=float)
    low = int((r < edges[0]).sum())
    medium = int(((r >= edges[0]) & (r < edges[1])).sum())
    return np.array([low, medium, r.size - low - medium], dtype=np.int64)


def shares_of(counts) -> np.ndarray:
    """(3,) percent per bin of (..., 3) counts summed over all leading axes; zeros when empty."""
    c = np.asarray(counts, dtype=float).reshape(-1, 3).sum(axis=0)
    total = c.sum()
    return 100.0 * c / total if total else np.zeros(3)


def _fractions(target) -> np.ndarray:
    t = np.asarray(target, dtype=float)
    return t / t.sum()


def deviations(counts, target) -> np.ndarray:
    """``n - t * sum(n)`` of (..., 3) counts: how far a drop pulls the pooled shares off ``target`` (percent)."""
    n = np.asarray(counts, dtype=float)
    return n - _fractions(target) * n.sum(axis=-1, keepdims=True)


def _half_sums(devs: list) -> tuple:
    """Every combination of one candidate per drop of ``devs``: ((C, 3) deviation sums,
    (C, len(devs)) candidate indices), in lexicographic order of the indices."""
    sums, idx = np.zeros((1, 3)), np.zeros((1, 0), dtype=np.int64)
    for d in devs:
        k = len(d)
        sums = (sums[:, None, :] + d[None, :, :]).reshape(-1, 3)
        idx = np.concatenate([np.repeat(idx, k, axis=0), np.tile(np.arange(k), len(idx))[:, None]], axis=1)
    return sums, idx


EXACT_PAIRS = 2_000_000  # groups with at most this many half-combination pairs are solved exactly
CHANGE_COST = 1e-6  # per changed drop, in squared instances: among equally near choices, fewest changes


def choose_group(counts, target) -> list[int]:
    """The kept candidate of each drop of one group.

    Args:
        counts: per drop of the group, its candidates' (K, 3) bin counts (all views summed).
        target: (3,) percent per bin.

    Returns:
        One candidate index per drop: the candidates whose deviations (:func:`deviations`) sum
        nearest zero, and among equally near ones those that keep the most drops at candidate 0
        (then the lowest indices). Exact (meet in the middle over the two halves of the group)
        up to ``EXACT_PAIRS``; beyond it coordinate descent from candidate 0 of every drop.
    """
    devs = [deviations(np.asarray(c, dtype=float).reshape(-1, 3), target) for c in counts]
    if not devs:
        return []
    h = len(devs) // 2
    if np.prod([float(len(d)) for d in devs]) <= EXACT_PAIRS:
        (sa, ia), (sb, ib) = _half_sums(devs[:h]), _half_sums(devs[h:])
        cost = (sa ** 2).sum(axis=1)[:, None] + (sb ** 2).sum(axis=1)[None, :] + 2.0 * (sa @ sb.T)
        cost = np.round(cost, 6)  # the matrix product's rounding must not break ties between equal sums
        cost += CHANGE_COST * ((ia != 0).sum(axis=1)[:, None] + (ib != 0).sum(axis=1)[None, :])
        i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)  # the first minimum: lowest indices
        return [int(x) for x in (*ia[i], *ib[j])]
    choice = [0] * len(devs)
    total = sum((d[0] for d in devs), np.zeros(3))
    for _ in range(100):
        moved = False
        for i, d in enumerate(devs):
            rest = total - d[choice[i]]
            cost = ((rest + d) ** 2).sum(axis=1) + CHANGE_COST * (np.arange(len(d)) != 0)
            best = int(np.argmin(cost))
            if cost[best] < cost[choice[i]] - 1e-9:
                choice[i], total, moved = best, rest + d[best], True
        if not moved:
            break
    return choice


def predict(pool_counts, target, candidates: int, group: int) -> Prediction:
    """What the groups' choice reaches over many drops, from the calibration drops' (M, 3)
    bin counts: groups of ``group`` drops with ``candidates`` candidates each, resampled."""
    pool = np.asarray(pool_counts, dtype=float).reshape(-1, 3)
    if len(pool) == 0 or pool.sum() == 0:
        raise ValueError("the calibration drops hold no instances")
    rng = np.random.default_rng([_RESAMPLE_SEED, len(pool), candidates, group])
    kept, changed = np.zeros(3), 0
    draws = pool[rng.integers(0, len(pool), (RESAMPLED_GROUPS, group, candidates))]
    for g in draws:
        choice = choose_group(g, target)
        kept += sum(g[i, c] for i, c in enumerate(choice))
        changed += sum(c != 0 for c in choice)
    n = RESAMPLED_GROUPS * group
    return Prediction(predicted=tuple(float(x) for x in shares_of(kept)), untargeted=tuple(float(x) for x in shares_of(pool)),
                      instances_per_drop=(float(kept.sum() / n), float(pool.sum(axis=1).mean())), changed=changed / n)


def largest_gap(got, target) -> float:
    """Largest absolute difference per bin, percentage points."""
    return float(np.abs(np.asarray(got, dtype=float) - np.asarray(target, dtype=float)).max())


def _fmt(shares) -> str:
    return " / ".join(f"{x:.1f}" for x in shares) + " %"


def refusal(target, cal: Prediction, candidates: int, tolerance: float, reach: dict | None = None) -> str:
    """The one ``error:`` text of a target the calibration predicts to miss by more than
    ``tolerance``: the closest distribution measured, and which knob moves it which way.

    Args:
        reach: {more candidates: predicted shares} to say what raising ``occlusion.candidates`` gives.
    """
    t, got, own = (np.asarray(x, dtype=float) for x in (target, cal.predicted, cal.untargeted))
    knobs = []
    if t[2] > got[2] + tolerance:
        knobs.append("more high: raise objects.count or shrink the bin (bin.inner_length_m, bin.inner_width_m)")
    if t[0] > got[0] + tolerance:
        knobs.append("more low: lower objects.count or widen the bin (bin.inner_length_m, bin.inner_width_m)")
    if t[1] > got[1] + tolerance:
        knobs.append("more medium: add long families to objects.families (slim_box, carton)")
    if reach:
        best = min(reach, key=lambda k: (largest_gap(reach[k], t), k))
        knobs.append(f"reach: occlusion.candidates = {best} predicts {_fmt(reach[best])} "
                     f"(gap {largest_gap(reach[best], t):.1f} points)")
    else:
        knobs.append(f"reach: raise occlusion.candidates (now {candidates})")
    return (f"occlusion.target {_fmt(t)} is out of reach of this scene with {candidates} candidates per drop: "
            f"the closest it measured is {_fmt(got)} (gap {largest_gap(got, t):.1f} points, tolerance "
            f"{tolerance:g}; without a target {_fmt(own)}); " + "; ".join(knobs))


def format_comparison(target, reached, label: str = "reached") -> list[str]:
    """One line per bin: target, reached and their difference, percent."""
    return [f"  {name:<6} target {t:6.2f} %  {label} {g:6.2f} %  difference {g - t:+6.2f}"
            for name, t, g in zip(BIN_NAMES, target, reached)]


def miss_line(target, reached, tolerance: float, instances: int) -> str | None:
    """The ``error:`` text of a dataset that misses its target by more than ``tolerance``, or None."""
    gap = largest_gap(reached, target)
    if gap <= tolerance:
        return None
    return (f"occlusion.target {_fmt(target)} missed: the dataset's {instances} instances are {_fmt(reached)} "
            f"(gap {gap:.1f} points, tolerance {tolerance:g}); raise occlusion.candidates or "
            f"occlusion.calibration_drops, or render more images")
