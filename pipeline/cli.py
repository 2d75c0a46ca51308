"""Command line of the dataset renderer (``pipeline/render.py`` runs this).

Exit codes: 0 success, 1 a failure while rendering, 2 bad input (preset, flags, output folder).
"""

from __future__ import annotations

import argparse
import sys
import tomllib

from .core.config import ConfigError, SceneConfig, config_from_dict, config_to_dict, load_preset
from .core.plan import parse_shard, plan_images, shard_jobs, split_counts

__all__ = ["main", "build_parser", "resolve_config"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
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
    p.add_argument("--amodal-method", choices=("single_pass", "per_object"),
                   help="override [render] amodal_method")
    return p


def resolve_config(args) -> SceneConfig:
    """The preset with the command line's overrides applied, validated as one."""
    cfg = load_preset(args.preset)
    data = config_to_dict(cfg)
    for item in args.set:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            data.setdefault(section, {})[name] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            data.setdefault(section, {})[name] = value  # a bare word is a string
    if args.seed is not None:
        data["output"]["seed"] = args.seed
    if args.amodal_method:
        data["render"]["amodal_method"] = args.amodal_method
    cfg = config_from_dict(data, source=f"{args.preset} (with command-line overrides)")
    if args.num is not None:
        n_train, n_val = split_counts(cfg, args.num)
        cfg = cfg.replace(output={"num_train": n_train, "num_val": n_val})
    return cfg


def _blender_argv(argv):
    """Arguments after Blender's own: everything past ``--`` when running inside Blender."""
    if argv is not None:
        return argv
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return sys.argv[1:]


def main(argv=None) -> int:
    from .core.user_meshes import show_mesh_warnings_plainly

    show_mesh_warnings_plainly()
    args = build_parser().parse_args(_blender_argv(argv))
    try:
        cfg = resolve_config(args)
        k, n = parse_shard(args.shard)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    jobs = shard_jobs(plan_images(cfg), k, n)
    from .generate import generate_dataset

    try:
        import bpy

        # An empty factory scene without factory *preferences*: resetting preferences would
        # disable installed extensions and make Blender uninstall their wheels mid-run.
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        print(f"Amodal Studio: {len(jobs)} images ({cfg.output.num_train} train + {cfg.output.num_val} val"
              f"{f', shard {k}/{n}' if n > 1 else ''}) -> {args.out}, Blender {bpy.app.version_string}",
              flush=True)
        generate_dataset(cfg, args.out, jobs, log=lambda m: print(m, flush=True))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished images are kept; rerun the same command to resume", file=sys.stderr)
        return 130
    except Exception as exc:  # a render failure: say what broke and exit non-zero
        import traceback

        traceback.print_exc()
        print(f"error: rendering failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0
