"""Where the model runs: the device to use and its autocast, shared by training and inference."""

from __future__ import annotations

import torch


def resolve_device(name: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def autocast_for(device: torch.device, amp: str):
    """bf16 autocast on CUDA for ``amp`` auto/bf16, on CPU for ``amp`` bf16, nothing otherwise."""
    enabled = device.type == "cuda" and amp in ("auto", "bf16")
    if amp == "bf16" and device.type == "cpu":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)
