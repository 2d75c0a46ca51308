"""Which images a run renders: ids, splits, seeds, and the part of them a shard owns."""

from __future__ import annotations

from dataclasses import dataclass

from .config import ConfigError, SceneConfig
from .sampling import image_seed

__all__ = ["ImageJob", "plan_images", "parse_shard", "shard_jobs", "split_counts"]


@dataclass(frozen=True)
class ImageJob:
    image_id: int  # 1-based, unique over the whole dataset
    split: str
    index: int  # position within its split
    seed: int


def split_counts(cfg: SceneConfig, num: int | None) -> tuple[int, int]:
    """(train, val) image counts; ``num`` overrides the total and keeps the preset's ratio."""
    tr, va = cfg.output.num_train, cfg.output.num_val
    if num is None:
        return tr, va
    if num < 1:
        raise ConfigError(f"--num: expected at least 1 image, got {num}")
    n_train = round(num * tr / (tr + va))
    if va and n_train == num and num > 1:
        n_train = num - 1  # keep a validation image when the preset has a val split
    return n_train, num - n_train


def plan_images(cfg: SceneConfig) -> list[ImageJob]:
    """Every image of the dataset: train ids first, then val."""
    jobs = []
    for split, n in (("train", cfg.output.num_train), ("val", cfg.output.num_val)):
        for i in range(n):
            jobs.append(ImageJob(image_id=len(jobs) + 1, split=split, index=i,
                                 seed=image_seed(cfg.output.seed, split, i)))
    return jobs


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"K/N"`` (1-based K) to (K, N); None means the whole dataset, (1, 1)."""
    if text is None:
        return 1, 1
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ConfigError(f"--shard: expected K/N such as 2/8, got {text!r}") from None
    if not 1 <= k <= n:
        raise ConfigError(f"--shard: need 1 <= K <= N, got {text!r}")
    return k, n


def shard_jobs(jobs: list, k: int, n: int) -> list:
    """Shard K of N (1-based): images K, K + N, K + 2N, ... of the plan, by image id."""
    return [j for j in jobs if (j.image_id - 1) % n == k - 1]
