"""Shared command-line plumbing: clear one-line errors and a non-zero exit."""

from __future__ import annotations

import sys
from typing import Callable

from .config import ConfigError


def run_cli(main: Callable[[], object]) -> None:
    """Run ``main``; a bad input (missing file, bad config, unknown format) prints
    ``error: ...`` naming it and exits with status 2 instead of a traceback."""
    try:
        main()
    except (FileNotFoundError, ConfigError, ValueError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(2) from None
