"""What a dataset reached of its occlusion target: the lines a finished run (``generate``, or
``merge`` completing a sharded one) ends with, and the checker's lines: target, reached and
difference per bin, a miss flagged, and what the choice changed besides occlusion (targeted
against untargeted)."""

from __future__ import annotations

from ..base.runner import Failed
from ..scene.plan import plan_images
from .occlusion_effects import format_effects, image_stats, summarize
from .occlusion_target import bin_counts, format_comparison, largest_gap, miss_line, shares_of

__all__ = ["report_reached", "target_report"]


def report_reached(cfg, counts, whole: bool, log=print) -> None:
    """Log target, reached and difference per bin of a dataset folder's (3,) bin ``counts``
    (``occlusion_run.dataset_counts``).

    Raises:
        Failed: ``whole`` (the folder holds the whole dataset) and it misses the target by
            more than ``occlusion.tolerance`` (exit 1, one ``error:`` line); a part of the
            dataset (a shard) only reports.
    """
    oc = cfg.occlusion
    reached = shares_of(counts)
    log(f"occlusion over {int(counts.sum())} instances ({'the dataset' if whole else 'this folder so far'}):")
    for line in format_comparison(oc.target, reached):
        log(line)
    missed = miss_line(oc.target, reached, oc.tolerance, int(counts.sum()))
    if missed and whole:
        raise Failed(missed)
    if missed:
        log(f"occlusion: this shard alone is off the target by {largest_gap(reached, oc.target):.1f} "
            f"points; the merged dataset is what counts")


def target_report(view, cfg) -> tuple[list[str], bool]:
    """Lines for ``pipeline.check`` about the dataset's own ``occlusion.target`` (none without
    one), and whether the dataset missed it.

    A folder holding every planned image that misses the target by more than
    ``occlusion.tolerance`` is ``MISSED`` (the checker exits 1, as the run did); a folder
    with only some of them (a shard, an unfinished run) reports its gap so far and misses
    nothing: the whole dataset is what counts.

    Args:
        view: the dataset (``dataset.load_dataset``).
        cfg: its config (``dataset.read_dataset_config``).
    """
    oc = cfg.occlusion
    if not oc.target:
        return [], False
    rates, targeted, untargeted, own, images = [], [], [], [], 0
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            images += 1
            rates += [float(a["occlude_rate"]) for a in anns]
            occ = im.get("occlusion")
            if isinstance(occ, dict) and isinstance(occ.get("untargeted"), dict):
                untargeted.append(occ["untargeted"])
                if occ.get("view", 0) == 0 and occ.get("candidates"):
                    own.append(occ["candidates"][0])
                targeted.append(image_stats(anns, im["cam_R_world_from_cam"], im["cam_position"]))
    reached = shares_of(bin_counts(rates, (oc.edges.lo, oc.edges.hi)))
    source = f", like {oc.like}" if oc.like else ""
    lines = [f"occlusion target (config.toml occlusion.target{source}) over {len(rates)} instances, edges "
             f"{oc.edges.lo:g} / {oc.edges.hi:g}:", *format_comparison(oc.target, reached)]
    if own:
        lines += format_comparison(oc.target, shares_of(own), label="untargeted")
    gap = largest_gap(reached, oc.target)
    planned = len(plan_images(cfg))
    missed = gap > oc.tolerance and images >= planned
    if missed:
        lines.append(f"MISSED: occlusion.target is off by {gap:.2f} points, more than occlusion.tolerance "
                     f"{oc.tolerance:g}, over all {planned} planned images")
    elif gap > oc.tolerance:
        lines.append(f"off by {gap:.2f} points so far, more than occlusion.tolerance {oc.tolerance:g}, over the "
                     f"{images} of {planned} planned images this folder holds (a shard, or a run not finished): "
                     f"the whole dataset is what counts")
    else:
        lines.append(f"reached: largest gap {gap:.2f} points, within occlusion.tolerance {oc.tolerance:g}")
    if targeted:
        lines.append(f"targeted against untargeted (each image's candidate 0, from its mask pass), "
                     f"{len(targeted)} images:")
        lines += format_effects(summarize(targeted), summarize(untargeted))
    return lines, missed
