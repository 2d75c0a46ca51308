"""Train a ViTA-Seg model.

    python -m train.fit --config cfg.toml [--set optim.lr=1e-5 ...] [--resume auto|PATH]
    python -m torch.distributed.run --nproc_per_node 2 -m train.fit --config cfg.toml

``--init-from CKPT`` starts from another ViTA-Seg checkpoint's weights (the paper's
COCOA-then-synthetic transfer); ``--resume`` continues a run exactly where it stopped, and
refuses (exit 2, naming it) any change to what the run is made of (``train.fingerprint``)
unless ``--allow-change NAME`` allows it; the run's first config stays, its history
(``OUT_DIR/history.jsonl``) records every start, resume and allowed change.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.core.base.runner import ArgumentParser, check_output_folder, command

from .checkpoint import load_checkpoint
from .cli import check_at_least
from .errors import InputError
from .fingerprint import check_allowed
from .config import load_config


# What a run writes in train.out_dir (``train.engine``): none of it may be one of the run's inputs.
RUN_FILES = ("last.pt", "checkpoints", "config.json", "config.toml", "log.jsonl", "history.jsonl", "curves.png")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = ArgumentParser(prog="python -m train.fit", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="TOML config file (sections: model, data, augment, optim, loss, train)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value; repeatable")
    p.add_argument("--resume", help="checkpoint to continue from exactly; 'auto' = OUT_DIR/last.pt if it exists")
    p.add_argument("--init-from", help="initialise weights from this ViTA-Seg checkpoint (same as --set model.init_from=...)")
    p.add_argument("--depth", choices=("none", "ideal", "sensor"),
                   help="depth input (same as --set data.depth=...): none = RGB + visible mask; ideal = the records' "
                        "depth_file; sensor = their depth_sensor_file (docs/train.md, RGB-D input)")
    p.add_argument("--stop-after", type=int, help="checkpoint and exit after this many more optimiser steps (preemptible jobs)")
    p.add_argument("--allow-change", action="append", default=[], metavar="SECTION.KEY",
                   help="with --resume: let this setting (or its data's content) differ from what the run was made "
                        "of, e.g. a lower optim.lr to fine-tune; recorded in OUT_DIR/history.jsonl; repeatable")
    p.add_argument("--force", action="store_true",
                   help="use train.out_dir even where the run would write over an input or into a dataset folder")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.stop_after is not None:
        check_at_least(args.stop_after, 1, "--stop-after")
    allowed = check_allowed(args.allow_change)
    if allowed and not args.resume:
        raise InputError("--allow-change: only with --resume (a new run has nothing to change from)")
    overrides = list(args.set) + ([f'model.init_from="{args.init_from}"'] if args.init_from else [])
    overrides += [f'data.depth="{args.depth}"'] if args.depth else []
    resume = args.resume
    if resume and resume != "auto" and not args.config:
        # Resuming without a config file: the run's own stored config, plus any --set.
        cfg = load_config(None, overrides, base=load_checkpoint(resume)["config"])
    else:
        if not args.config:
            raise InputError("no --config given (and no --resume checkpoint to take one from)")
        cfg = load_config(args.config, overrides)
    out = Path(cfg.train.out_dir)
    last = out / "last.pt"
    if resume == "auto":
        resume = str(last) if last.is_file() else None
    d, m = cfg.data, cfg.model
    inputs = [("model.init_from", m.init_from), ("model.pretrained", m.pretrained), ("data.root", d.root),
              ("data.train_ann", d.train_ann), ("data.val_ann", d.val_ann), ("data.train_images", d.train_images),
              ("data.val_images", d.val_images)]
    if resume is None:  # a resume keeps the run's first config.toml; a new run writes its own
        inputs.append(("--config", args.config))
    check_output_folder(out, "train.out_dir", inputs=inputs, writes=RUN_FILES, force=args.force)
    if resume is None and last.is_file():
        raise InputError(f"train.out_dir {out}: holds a run already ({last}); continue it with --resume auto, "
                         f"or start the new one in another train.out_dir")
    if resume is not None and last.is_file() and not args.force and not Path(resume).resolve().is_relative_to(
            out.resolve()):  # one of the run's own checkpoints (a step to go back to) continues it
        raise InputError(f"train.out_dir {out}: holds another run ({last}); resuming {resume} there would replace "
                         f"that run's checkpoints; resume it in its own train.out_dir, or pass --force")
    from .engine import Trainer  # after config validation, so bad configs fail fast

    trainer = Trainer(cfg, resume=resume, allow_change=allowed)  # checks everything, writes nothing
    try:
        trainer.fit(stop_after=args.stop_after)
    finally:
        trainer.close()


cli = command(main, what="training", interrupted="rerun with --resume auto to continue from the last checkpoint")


if __name__ == "__main__":
    raise SystemExit(cli())
