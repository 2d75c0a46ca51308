"""Shared command-line plumbing: clear one-line errors and a non-zero exit."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

from .config import ConfigError
from .data import resolve_split
from .errors import InputError


def run_cli(main: Callable[[], object]) -> None:
    """Run ``main``; a bad input (missing file, bad config, unreadable data file or
    checkpoint: ``FileNotFoundError``, ``ConfigError``, ``InputError``) prints ``error: ...``
    naming it and exits with status 2. Anything else is a failure, not the user's input: it
    propagates, so Python prints its traceback and exits with status 1."""
    try:
        main()
    except (FileNotFoundError, ConfigError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def annotation_source(args: argparse.Namespace) -> tuple[Path, Path]:
    """(annotation file, image root) from ``--ann [--images]`` or ``--data DIR --split NAME``."""
    if args.ann:
        return Path(args.ann), Path(args.images) if args.images else Path(args.ann).parent
    if args.data:
        return resolve_split(args.data, args.split)
    raise InputError("give --data DIR (with annotations/<split>.json) or --ann FILE")
