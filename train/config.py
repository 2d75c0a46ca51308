"""Training configuration: one frozen dataclass tree, read strictly from TOML.

An unknown section or key, a wrong type or a bad choice is an error naming the file (or
``--set``) and the key as ``section.key``; the machinery is ``pipeline/core/config/strict_toml.py``,
shared with the renderer's presets. ``--set section.key=value`` parses ``value`` as a TOML value and
falls back to a plain string, so ``--set train.out_dir=runs/a`` needs no quotes.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path

from .data.crop import CROP_SIZE_RULE, crop_size_ok
from .data.depth import DEPTH_MODES
from .data.formats import FORMATS
from .errors import MissingInput
from .losses import LOSS_KINDS
from .models.decoders import BLOCK_KINDS
from .models.registry import MODELS

# One strict-TOML machinery (reading, --set, errors, writing) for the renderer and the trainer.
from pipeline.core.config.strict_toml import (ConfigError, apply_sets, check_number, dump_tables, parse_set,  # noqa: E402
                                       read_toml, sections, tables_to_dataclasses)


@dataclass(frozen=True)
class ModelConfig:
    name: str = "vita_dual"  # registry key, see train.models.MODELS
    block: str = "paper"  # decoder block: paper | transposed | bilinear (public code)
    drop_path: float = 0.0  # encoder stochastic-depth rate
    pretrained: str = ""  # MAE / timm encoder weights, local path; "" = random init
    init_from: str = ""  # ViTA-Seg checkpoint to start from (COCOA-then-synthetic transfer)


@dataclass(frozen=True)
class DataConfig:
    root: str = ""  # dataset folder in this project's layout: DIR/annotations/<split>.json
    format: str = "auto"  # auto | amodal_studio | uoais | cocoa_cls | kins2020
    train_split: str = "train"  # split name under root
    val_split: str = "val"  # split name under root; "" = no validation
    train_ann: str = ""  # explicit annotation file, overrides root + train_split
    train_images: str = ""  # image folder for train_ann (file_name is relative to it)
    val_ann: str = ""  # explicit validation annotation file
    val_images: str = ""  # image folder for val_ann
    crop_size: int = 224  # network input side, pixels (multiple of 16)
    crop_pad: float = 0.2  # context on each side, fraction of the box size
    crop_enlarge: float = 0.0  # > 0: scale the box about its centre instead (KINS / C2F: 2.0)
    crop_on: str = "visible"  # visible (paper) | amodal (public code on COCOA)
    min_visible_area: int = 1  # instances with fewer visible pixels are skipped
    num_workers: int = 2  # DataLoader worker processes per rank
    cache_mb: int = 1024  # per worker: decoded images kept in memory, MiB (and as much again for masks); 0 = none
    depth: str = "none"  # depth input: none (RGB + mask) | ideal (records' depth_file) | sensor (depth_sensor_file)


@dataclass(frozen=True)
class AugmentConfig:
    enabled: bool = True  # false = no augmentation at all
    hflip: float = 0.5  # flip probability
    color_jitter: float = 0.2  # max relative brightness / contrast / saturation change
    mask_morph: float = 0.3  # probability of eroding or dilating the input visible mask
    mask_morph_max: int = 3  # largest erosion / dilation radius, crop pixels
    box_jitter: float = 0.0  # crop-box shift / scale noise, fraction of the box size


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 5e-6  # peak AdamW learning rate (the paper's)
    betas: tuple[float, float] = (0.9, 0.999)  # AdamW betas
    weight_decay: float = 0.01  # AdamW weight decay (public code); not on norms, biases, embeddings
    batch_size: int = 8  # crops per process per micro-batch
    grad_accum: int = 1  # micro-batches per optimiser step (public code: 2)
    clip_grad: float = 0.1  # max gradient L2 norm (public code); 0 = off
    warmup_steps: int = 1000  # linear warm-up, optimiser steps
    schedule: str = "constant"  # after warm-up: constant | cosine
    min_lr_ratio: float = 0.0  # cosine floor, fraction of lr


@dataclass(frozen=True)
class LossConfig:
    kind: str = "bce"  # bce (paper) | bce_dice (public code)
    amodal_weight: float = 1.0
    occluded_weight: float = 0.25  # dual head only


@dataclass(frozen=True)
class TrainConfig:
    out_dir: str = "runs/vita"  # checkpoints, log.jsonl, curves.png, config.json
    epochs: int = 100  # passes over the training instances
    max_steps: int = 0  # > 0: stop after this many optimiser steps instead
    seed: int = 0  # model init, data order and augmentation
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: int = 0  # CPU threads for torch; 0 = torch's default (one per core)
    amp: str = "auto"  # auto (bf16 on CUDA) | bf16 | off
    log_every: int = 10  # optimiser steps between log lines
    eval_every: int = 0  # optimiser steps between validations; 0 = every epoch; -1 = never
    eval_max_images: int = 0  # validate on the first N images only; 0 = all
    ckpt_every: int = 0  # optimiser steps between checkpoints; 0 = every epoch
    keep_checkpoints: int = 3  # step checkpoints kept besides last.pt


@sections
class Config:
    model: ModelConfig
    data: DataConfig
    augment: AugmentConfig
    optim: OptimConfig
    loss: LossConfig
    train: TrainConfig


CHOICES = {
    ("model", "name"): tuple(MODELS),
    ("model", "block"): BLOCK_KINDS,
    ("data", "format"): ("auto",) + FORMATS,
    ("data", "crop_on"): ("visible", "amodal"),
    ("data", "depth"): DEPTH_MODES,
    ("optim", "schedule"): ("constant", "cosine"),
    ("loss", "kind"): LOSS_KINDS,
    ("train", "amp"): ("auto", "bf16", "off"),
}


def _convert(value, hint, where: str):
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} numbers, got {value!r}")
        return tuple(_convert(v, a, where) for v, a in zip(value, args))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, float) and not (value.is_integer() or not math.isfinite(value)):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if isinstance(value, float):  # 2.0 is 2, as in the renderer's presets; nan/inf are refused
            return check_number(value, True, where)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if hint is float:
        return check_number(value, False, where)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {type(value).__name__} {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {hint}")


def _convert_field(value, hint, fld, where, section, key):
    value = _convert(value, hint, where)
    choices = CHOICES.get((section, key))
    if choices and value not in choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(choices)}")
    return value


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Build a validated ``Config`` from nested dicts; missing keys take their defaults.

    Raises:
        ConfigError: naming ``source`` and the offending key.
    """
    cfg = tables_to_dataclasses(data, Config, source, _convert_field)
    _check_ranges(cfg, source)
    return cfg


def _check_ranges(cfg: Config, source: str) -> None:
    m, d, a, o, lo, t = cfg.model, cfg.data, cfg.augment, cfg.optim, cfg.loss, cfg.train
    checks = [
        ("model.drop_path", 0 <= m.drop_path < 1, "in [0, 1)"),
        ("data.crop_size", crop_size_ok(d.crop_size), CROP_SIZE_RULE),
        ("data.crop_pad", d.crop_pad >= 0, ">= 0"),
        ("data.crop_enlarge", d.crop_enlarge >= 0, ">= 0"),
        ("data.min_visible_area", d.min_visible_area >= 0, ">= 0"),
        ("data.num_workers", 0 <= d.num_workers <= 256, "in 0..256"),
        ("data.cache_mb", d.cache_mb >= 0, ">= 0"),
        ("augment.hflip", 0 <= a.hflip <= 1, "a probability in [0, 1]"),
        ("augment.color_jitter", 0 <= a.color_jitter <= 1, "in [0, 1]"),
        ("augment.mask_morph", 0 <= a.mask_morph <= 1, "a probability in [0, 1]"),
        ("augment.mask_morph_max", 0 <= a.mask_morph_max <= 64, "in 0..64 pixels"),
        ("augment.box_jitter", 0 <= a.box_jitter <= 1, "in [0, 1]"),
        ("optim.lr", o.lr > 0, "> 0"),
        ("optim.betas", all(0 <= b < 1 for b in o.betas), "two numbers in [0, 1)"),
        ("optim.weight_decay", o.weight_decay >= 0, ">= 0"),
        ("optim.batch_size", o.batch_size >= 1, ">= 1"),
        ("optim.grad_accum", o.grad_accum >= 1, ">= 1"),
        ("optim.clip_grad", o.clip_grad >= 0, ">= 0"),
        ("optim.warmup_steps", o.warmup_steps >= 0, ">= 0"),
        ("optim.min_lr_ratio", 0 <= o.min_lr_ratio <= 1, "in [0, 1]"),
        ("loss.amodal_weight", lo.amodal_weight >= 0, ">= 0"),
        ("loss.amodal_weight", lo.amodal_weight > 0 or ("dual" in m.name and lo.occluded_weight > 0),
         "> 0 (or, for a dual head, loss.occluded_weight > 0): with no term left the loss is 0 and nothing is learned"),
        ("loss.occluded_weight", lo.occluded_weight >= 0, ">= 0"),
        ("train.epochs", t.epochs >= 1 or t.max_steps > 0, ">= 1 (or set train.max_steps)"),
        ("train.max_steps", t.max_steps >= 0, ">= 0"),
        ("train.seed", 0 <= t.seed < 2**32, "in 0..2**32-1"),
        ("train.device", re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", t.device) is not None, "auto, cpu, mps, cuda or cuda:N"),
        ("train.threads", 0 <= t.threads <= 1024, "in 0..1024"),
        ("train.log_every", t.log_every >= 1, ">= 1"),
        ("train.eval_every", t.eval_every >= -1, ">= -1 (-1 = never, 0 = every epoch)"),
        ("train.eval_max_images", t.eval_max_images >= 0, ">= 0"),
        ("train.ckpt_every", t.ckpt_every >= 0, ">= 0"),
        ("train.keep_checkpoints", t.keep_checkpoints >= 0, ">= 0"),
    ]
    for key, ok, want in checks:
        if not ok:
            raise ConfigError(f"{source}: {key} must be {want}")


def parse_override(text: str) -> tuple[list[str], object]:
    """``"section.key=value"`` -> (["section", "key"], parsed value)."""
    section, key, value = parse_set(text)
    return [section, key], value


def config_to_dict(cfg: Config) -> dict:
    """Plain nested dict (lists for tuples), for JSON and checkpoints."""
    out = dataclasses.asdict(cfg)
    out["optim"]["betas"] = list(cfg.optim.betas)
    return out


def load_config(path: str | Path | None, overrides: list[str] = (), base: dict | None = None) -> Config:
    """Read a TOML config (or start from ``base`` / defaults) and apply ``--set`` overrides.

    Raises:
        FileNotFoundError: naming a missing config file.
        ConfigError: naming the file or override and the bad key.
    """
    data: dict = {k: dict(v) for k, v in (base or {}).items()} if isinstance(base, dict) else base
    source = "<defaults>" if base is None else "<stored config>"
    if path:
        path = Path(path)
        if not path.exists():
            raise MissingInput(f"config file not found: {path}")
        data = read_toml(path, "config")
        source = str(path)
    cfg = config_from_dict(data or {}, source)
    if overrides:
        data = apply_sets(config_to_dict(cfg), overrides, Config, _convert_field)
        cfg = config_from_dict(data, "--set")
    return cfg


def dump_toml(data: dict) -> str:
    """TOML text of nested ``{section: {key: value}}`` dicts (e.g. ``config_to_dict(cfg)``)."""
    return dump_tables(data)
