"""Which images a run renders: ids, splits, seeds, drops and views, and the part of them a shard owns.

With ``camera.views_per_scene = N``, every N consecutive images of a split are N camera
poses of one dropped scene (a drop); the plan fixes each image's id, seed, drop and view,
so a resumed run or another shard renders the same image from the same drop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..config.config import ConfigError, SceneConfig
from .sampling import calibration_seed, candidate_seed, image_seed, view_seed

__all__ = ["ImageJob", "plan_images", "parse_shard", "shard_jobs", "split_counts", "group_drops", "group_choices", "candidate_jobs",
           "calibration_drops"]


@dataclass(frozen=True)
class ImageJob:
    image_id: int  # 1-based, unique over the whole dataset
    split: str
    index: int  # position within its split
    seed: int  # this image's own seed (its camera pose for views after the first, its camera effects)
    drop: int = 0  # 1-based drop id, unique over the dataset: the images of one drop show one settled scene
    view: int = 0  # 0-based camera pose of the drop
    drop_seed: int = 0  # seed of the drop's scene (bin, objects, physics, lights, the first view's camera)
    group: int = 0  # 1-based group of drops an occlusion target chooses together (a shard's unit); 0 = none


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
    """Every image of the dataset: train ids first, then val; a split's images in drops of
    ``camera.views_per_scene`` views (its last drop may have fewer).

    Drop d of a split has the seed image ``d`` of that split would have with one view per
    drop, and its first view that image's seed: one view per drop plans what it always did.
    """
    views = cfg.camera.views_per_scene
    jobs, drops = [], 0
    for split, n in (("train", cfg.output.num_train), ("val", cfg.output.num_val)):
        for i in range(n):
            d, v = divmod(i, views)
            drop_seed = image_seed(cfg.output.seed, split, d)
            jobs.append(ImageJob(image_id=len(jobs) + 1, split=split, index=i,
                                 seed=drop_seed if v == 0 else view_seed(drop_seed, v),
                                 drop=drops + d + 1, view=v, drop_seed=drop_seed))
        drops += -(-n // views)
    if cfg.occlusion.target:
        size = cfg.occlusion.group
        jobs = [dataclasses.replace(j, group=(j.drop - 1) // size + 1) for j in jobs]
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
    """Shard K of N (1-based): drops K, K + N, K + 2N, ... of the plan, with all their views
    (with one view per drop, images K, K + N, ...), so no drop is simulated by two shards;
    with an occlusion target, groups K, K + N, ... of drops chosen together."""
    return [j for j in jobs if ((j.group or j.drop) - 1) % n == k - 1]


def group_choices(jobs: list) -> list[list[list]]:
    """Consecutive drops of one occlusion group together (each a list of its jobs), in plan order."""
    groups = []
    for drop in group_drops(jobs):
        if groups and drop[0].group and groups[-1][-1][0].group == drop[0].group:
            groups[-1].append(drop)
        else:
            groups.append([drop])
    return groups


def group_drops(jobs: list) -> list[list]:
    """Consecutive jobs of one drop together, in plan order (what is built and settled once)."""
    groups = []
    for job in jobs:
        if groups and groups[-1][-1].drop == job.drop:
            groups[-1].append(job)
        else:
            groups.append([job])
    return groups


def candidate_jobs(drop: list, candidate: int) -> list:
    """The jobs of one drop (its views, :func:`group_drops`) as candidate ``candidate`` of it:
    the same ids, split, drop and views, with the candidate's own drop seed and view seeds.
    Candidate 0 is the drop itself."""
    if candidate == 0:
        return list(drop)
    out = []
    for job in drop:
        seed = candidate_seed(job.drop_seed, candidate)
        out.append(dataclasses.replace(job, drop_seed=seed, seed=seed if job.view == 0 else view_seed(seed, job.view)))
    return out


def calibration_drops(cfg: SceneConfig) -> list[list]:
    """The occlusion target's mask-only calibration drops, each a list of
    ``camera.views_per_scene`` train jobs (image id 0: never written), with seeds apart from
    every image's; they depend on the preset alone, so every shard calibrates alike."""
    views, drops = cfg.camera.views_per_scene, []
    for d in range(cfg.occlusion.calibration_drops):
        seed = calibration_seed(cfg.output.seed, d)
        drops.append([ImageJob(image_id=0, split="train", index=d, seed=seed if v == 0 else view_seed(seed, v),
                               drop=0, view=v, drop_seed=seed) for v in range(views)])
    return drops
