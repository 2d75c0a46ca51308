"""Shared command-line plumbing: clear one-line errors and a non-zero exit."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

from .config import ConfigError
from .data import resolve_split


def run_cli(main: Callable[[], object]) -> None:
    """Run ``main``; a bad input (missing file, bad config, unknown format) prints
    ``error: ...`` naming it and exits with status 2 instead of a traceback."""
    try:
        main()
    except (FileNotFoundError, ConfigError, ValueError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(2) from None


def annotation_source(args: argparse.Namespace) -> tuple[Path, Path]:
    """(annotation file, image root) from ``--ann [--images]`` or ``--data DIR --split NAME``."""
    if args.ann:
        return Path(args.ann), Path(args.images) if args.images else Path(args.ann).parent
    if args.data:
        return resolve_split(args.data, args.split)
    raise ValueError("give --data DIR (with annotations/<split>.json) or --ann FILE")
