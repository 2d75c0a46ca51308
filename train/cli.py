"""Shared command-line plumbing of the trainer's commands.

Every ``python -m train.*`` command ends through ``pipeline.core.base.runner.run`` (one exit-code
table for the whole project: 0 done, 1 failed while working, 2 bad input, 130 interrupted).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .data import resolve_split
from .errors import InputError, MissingInput


def annotation_source(args: argparse.Namespace) -> tuple[Path, Path]:
    """(annotation file, image root) from ``--ann [--images]`` or ``--data DIR --split NAME``."""
    if args.ann:
        return Path(args.ann), Path(args.images) if args.images else Path(args.ann).parent
    if args.data:
        return resolve_split(args.data, args.split)
    raise InputError("give --data DIR (with annotations/<split>.json) or --ann FILE")


def check_model_files(paths, flag: str = "--checkpoint") -> None:
    """Each trainer checkpoint or exported model named by ``flag`` exists (before any work)."""
    for path in [paths] if isinstance(paths, (str, Path)) else paths:
        if not str(path):
            raise InputError(f"{flag}: empty path; give a checkpoint (.pt) or an exported model (.onnx)")
        if not Path(path).is_file():
            raise MissingInput(f"checkpoint not found: {path}" if Path(path).suffix != ".onnx"
                               else f"ONNX model not found: {path}")


def check_at_least(value: int, least: int, flag: str) -> int:
    """``value`` of ``flag`` is at least ``least``, else bad input naming the flag."""
    if value < least:
        raise InputError(f"{flag}: expected at least {least}, got {value}")
    return value
