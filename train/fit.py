"""Train a ViTA-Seg model.

    python -m train.fit --config cfg.toml [--set optim.lr=1e-5 ...] [--resume auto|PATH]
    python -m torch.distributed.run --nproc_per_node 2 -m train.fit --config cfg.toml

``--init-from CKPT`` starts from another ViTA-Seg checkpoint's weights (the paper's
COCOA-then-synthetic transfer); ``--resume`` continues a run exactly where it stopped.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.core.runner import ArgumentParser, run

from .checkpoint import load_checkpoint
from .errors import MissingInput
from .config import load_config


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = ArgumentParser(prog="python -m train.fit", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="TOML config file (sections: model, data, augment, optim, loss, train)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value; repeatable")
    p.add_argument("--resume", help="checkpoint to continue from exactly; 'auto' = OUT_DIR/last.pt if it exists")
    p.add_argument("--init-from", help="initialise weights from this ViTA-Seg checkpoint (same as --set model.init_from=...)")
    p.add_argument("--stop-after", type=int, help="checkpoint and exit after this many more optimiser steps (preemptible jobs)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    overrides = list(args.set) + ([f'model.init_from="{args.init_from}"'] if args.init_from else [])
    resume = args.resume
    if resume and resume != "auto" and not args.config:
        # Resuming without a config file: the run's own stored config, plus any --set.
        cfg = load_config(None, overrides, base=load_checkpoint(resume)["config"])
    else:
        if not args.config:
            raise MissingInput("no --config given (and no --resume checkpoint to take one from)")
        cfg = load_config(args.config, overrides)
    if resume == "auto":
        last = Path(cfg.train.out_dir) / "last.pt"
        resume = str(last) if last.is_file() else None
    from .engine import Trainer  # after config validation, so bad configs fail fast

    trainer = Trainer(cfg, resume=resume)
    try:
        trainer.fit(stop_after=args.stop_after)
    finally:
        trainer.close()


if __name__ == "__main__":
    raise SystemExit(run(main, what="training", interrupted="rerun with --resume auto to continue from the last checkpoint"))
