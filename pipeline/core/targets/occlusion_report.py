"""The checker's occlusion-target lines: target, reached and difference per bin, a miss
flagged, and what the choice changed besides occlusion (targeted against untargeted)."""

from __future__ import annotations

from .occlusion_effects import format_effects, image_stats, summarize
from .occlusion_target import bin_counts, format_comparison, largest_gap, shares_of

__all__ = ["target_report"]


def target_report(view, cfg) -> list[str]:
    """Lines for ``pipeline.check`` about the dataset's own ``occlusion.target`` (none without one).

    Args:
        view: the dataset (``dataset.load_dataset``).
        cfg: its config (``dataset.read_dataset_config``).
    """
    oc = cfg.occlusion
    if not oc.target:
        return []
    rates, targeted, untargeted, own = [], [], [], []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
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
    if gap > oc.tolerance:
        lines.append(f"MISSED: occlusion.target is off by {gap:.2f} points, more than occlusion.tolerance "
                     f"{oc.tolerance:g} (a dataset rendered only in part, or out of the scene's reach)")
    else:
        lines.append(f"reached: largest gap {gap:.2f} points, within occlusion.tolerance {oc.tolerance:g}")
    if targeted:
        lines.append(f"targeted against untargeted (each image's candidate 0, from its mask pass), "
                     f"{len(targeted)} images:")
        lines += format_effects(summarize(targeted), summarize(untargeted))
    return lines
