"""Command line of the dataset renderer (``pipeline/render.py`` runs this).

Exit codes (``pipeline.core.base.runner``): 0 success, 1 a failure while rendering, 2 bad input
(preset, flags, meshes, output folder, a folder another run holds), each with one ``error:``
line naming it, 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys

from .core.base.runner import ArgumentParser, run
from .core.config.config import (ConfigError, SceneConfig, apply_overrides, check_override, config_from_dict,
                          config_to_dict, load_preset)
from .core.run.quiet import set_verbose
from .core.scene.plan import parse_shard, plan_images, shard_jobs, split_counts

__all__ = ["main", "build_parser", "resolve_config", "add_preset_arguments", "preset_config"]


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="render.py",
        description="Render bin-picking scenes with visible, amodal and occluded masks as COCO JSON.",
        epilog="example: python pipeline/render.py --preset presets/quick.toml --out out/quick")
    p.add_argument("--preset", required=True, help="TOML preset (see presets/default.toml)")
    p.add_argument("--out", required=True, help="dataset folder to create or resume")
    p.add_argument("--num", type=int, help="total images, split as the preset's train/val ratio")
    p.add_argument("--seed", type=int, help="master seed (overrides [output] seed)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one preset value, TOML syntax, e.g. --set render.samples=16")
    p.add_argument("--shard", metavar="K/N", help="render only part K of N of the images (1-based)")
    p.add_argument("--occlusion-like", metavar="FILE",
                   help="aim at the occlusion distribution of an amodal annotation file or folder (this "
                        "project's export, COCOA, KINS, UOAIS, BOP, a pipeline.convert folder): sets "
                        "occlusion.target from it")
    p.add_argument("--amodal-method", choices=("single_pass", "per_object"),
                   help="override [render] amodal_method")
    p.add_argument("--verbose", action="store_true",
                   help="also show Blender's own output (per-frame Fra: lines, GPU-library probes), "
                        "which is filtered out by default")
    return p


def add_preset_arguments(parser: argparse.ArgumentParser, default: str = "presets/default.toml",
                         set_help: str = "override one preset value, TOML syntax, e.g. --set render.samples=16"
                         ) -> None:
    """Add ``--preset`` (``default`` when not given) and the repeatable ``--set`` to ``parser``, for
    the commands that render from a preset besides this one (the benchmarks); read them back
    with :func:`preset_config`."""
    parser.add_argument("--preset", default=default, help=f"TOML preset (default {default})")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help=set_help)


def preset_config(preset: str, sets=()) -> SceneConfig:
    """The preset with ``--set`` items applied, validated as the renderer's command line does
    (each ``--set`` first on its own, so an error names the flag)."""
    return resolve_config(build_parser().parse_args(["--preset", preset, "--out", "unused",
                                                     *(a for s in sets for a in ("--set", s))]))


def resolve_config(args) -> SceneConfig:
    """The preset with the command line's overrides applied, validated as one.

    Each ``--set`` is checked on its own first, so an error names the flag; ``--num`` is
    checked against the field table as ``--num``.
    """
    cfg = load_preset(args.preset)
    data = apply_overrides(config_to_dict(cfg), args.set)
    if args.seed is not None:
        data["output"]["seed"] = check_override("output", "seed", args.seed, "--seed gives")
    if args.amodal_method:
        data["render"]["amodal_method"] = args.amodal_method
    source = f"{args.preset} (with command-line overrides)" if args.set else args.preset
    cfg = config_from_dict(data, source=source)
    if getattr(args, "occlusion_like", None):
        data = _occlusion_like(cfg, data, args.occlusion_like)
        cfg = config_from_dict(data, source=f"--occlusion-like {args.occlusion_like}")
    if args.num is not None:
        n_train, n_val = split_counts(cfg, args.num)
        for key, n in (("num_train", n_train), ("num_val", n_val)):
            data["output"][key] = check_override("output", key, n, f"--num {args.num} gives")
        cfg = config_from_dict(data, source=f"--num {args.num}")
    return cfg


def _occlusion_like(cfg: SceneConfig, data: dict, path: str) -> dict:
    """``data`` with occlusion.target read from the annotations at ``path`` (and occlusion.like
    naming them); a target given in the preset or with --set as well is refused."""
    from .core.targets.occlusion_like import distribution_from_file

    if cfg.occlusion.target:
        raise ConfigError(f"--occlusion-like {path}: the preset or --set already gives occlusion.target = "
                          f"{list(cfg.occlusion.target)}; give one of the two")
    e = cfg.occlusion.edges
    src = distribution_from_file(path, (e.lo, e.hi))
    print(f"occlusion: target from --occlusion-like: {src.describe()}", flush=True)
    data["occlusion"]["target"] = [round(x, 6) for x in src.shares]
    data["occlusion"]["like"] = os.path.abspath(path)
    return data


def _blender_argv(argv):
    """Arguments after Blender's own: everything past ``--`` when running inside Blender."""
    if argv is not None:
        return argv
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return sys.argv[1:]


def main(argv=None) -> int:
    """The renderer's command; returns its exit code (``pipeline.core.base.runner``'s table)."""
    return run(_render, argv, what="rendering",
               interrupted="finished images are kept; rerun the same command to resume")


def _render(argv) -> None:
    from .core.scene.user_meshes import show_mesh_warnings_plainly

    show_mesh_warnings_plainly()
    args = build_parser().parse_args(_blender_argv(argv))
    set_verbose(args.verbose)
    for flag, value in (("--preset", args.preset), ("--out", args.out)):
        if not value:
            raise ConfigError(f"{flag}: empty path")
    cfg = resolve_config(args)
    k, n = parse_shard(args.shard)
    jobs = shard_jobs(plan_images(cfg), k, n)
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ConfigError(f"--out {args.out}: is a file, not a dataset folder")
    if not jobs:
        # A shard takes whole drops (all views of a scene), so there are as many shards as drops.
        drops = len({j.group or j.drop for j in plan_images(cfg)})
        what = "images" if cfg.camera.views_per_scene == 1 else f"drops of {cfg.camera.views_per_scene} views"
        if cfg.occlusion.target:
            what = f"groups of {cfg.occlusion.group} drops (occlusion.group)"
        raise ConfigError(f"--shard {k}/{n}: holds no images ({drops} {what} in {n} shards leave shards "
                          f"{drops + 1}..{n} empty); use at most {drops} shards")
    from .generate import generate_dataset

    import bpy

    # An empty factory scene without factory *preferences*: resetting preferences would
    # disable installed extensions and make Blender uninstall their wheels mid-run.
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    # Printed once the folder is taken and its inputs compared: a refused run announces nothing.
    header = (f"Amodal Studio: {len(jobs)} images ({cfg.output.num_train} train + {cfg.output.num_val} val"
              f"{f', shard {k}/{n}' if n > 1 else ''}) -> {args.out}, Blender {bpy.app.version_string}")
    generate_dataset(cfg, args.out, jobs, log=lambda m: print(m, flush=True), header=header)
