"""Trainer checkpoints: tensors and plain Python types only, read with ``weights_only=True``.

A checkpoint holds the model, optimiser and scheduler state, the step and data position,
the RNG states (as tensors) and the resolved config, so a resumed run continues exactly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch

from .errors import InputError

FORMAT_VERSION = 1


@dataclass
class TrainState:
    """Where training stands.

    Attributes:
        step: optimiser steps done.
        epoch: current epoch (0-based).
        micro: micro-batches of ``epoch`` already consumed.
    """

    step: int = 0
    epoch: int = 0
    micro: int = 0


def rng_state() -> dict:
    """Torch CPU (and CUDA) RNG states as tensors."""
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, model, optimizer, scheduler, state: TrainState, config: dict) -> Path:
    """Write a checkpoint atomically (temporary file, then rename).

    Args:
        path: destination ``.pt`` file.
        model: the unwrapped model (not the DDP wrapper).
        optimizer: its optimiser.
        scheduler: its LR scheduler.
        state: step and data position.
        config: resolved config as plain nested dicts.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "state": {"step": state.step, "epoch": state.epoch, "micro": state.micro},
        "rng": rng_state(),
        "config": config,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> dict:
    """Read a trainer checkpoint (``weights_only=True``).

    Raises:
        FileNotFoundError: naming the path.
        InputError: when the file is not a readable trainer checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated, foreign or non-weights-only file
        raise InputError(f"{path}: cannot read as a trainer checkpoint ({type(e).__name__}: {e})") from None
    missing = [k for k in ("model", "config") if not isinstance(ckpt, dict) or k not in ckpt]
    if missing:
        raise InputError(f"{path}: not a ViTA-Seg trainer checkpoint (missing {missing})")
    return ckpt
