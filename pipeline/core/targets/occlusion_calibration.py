"""A targeted run's saved calibration, ``DIR/occlusion.json``: what it holds, how it is sealed,
and how a resume (``pipeline/occlusion_run.py``) and the checker read it back.

The file holds the calibration's key (the preset but its image counts, :func:`calibration_key`),
its ``pool`` (instances per occlusion bin of every calibration drop), the ``target`` and the
prediction, sealed with the SHA-256 of that content (``CALIBRATION_DIGEST``, as image records
are, ``folder/writer.py``): a pool edited to other valid counts would change what a resume
predicts and refuses, with nothing in the images to show it, so a resume refuses an edited
file and the checker names it.
"""

from __future__ import annotations

import hashlib
import json
import os

from ..base.fileio import read_json, write_json
from ..config.config import ConfigError, SceneConfig, config_to_dict

__all__ = ["CALIBRATION_NAME", "CALIBRATION_DIGEST", "calibration_key", "calibration_digest", "write_calibration",
           "read_calibration", "calibration_problems"]

CALIBRATION_NAME = "occlusion.json"
# The key that holds the SHA-256 of the rest of the file (absent: written before calibrations were sealed).
CALIBRATION_DIGEST = "calibration_sha256"

_AGAIN = "delete it to calibrate again"


def calibration_key(cfg: SceneConfig) -> dict:
    """What the calibration depends on: the whole preset except how many images are rendered."""
    data = config_to_dict(cfg)
    data["output"] = {k: v for k, v in data["output"].items() if k not in ("num_train", "num_val")}
    return data


def calibration_digest(data: dict) -> str:
    """Hex SHA-256 of a calibration's content: its JSON with sorted keys, ``CALIBRATION_DIGEST`` left out."""
    body = {k: v for k, v in data.items() if k != CALIBRATION_DIGEST}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
                          ).hexdigest()


def write_calibration(out_dir: str, data: dict) -> None:
    """Write ``DIR/occlusion.json`` (atomically), sealed with its :func:`calibration_digest`."""
    write_json(os.path.join(out_dir, CALIBRATION_NAME), {**data, CALIBRATION_DIGEST: calibration_digest(data)})


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _load(path: str) -> dict:
    """The file's object; ConfigError naming ``path`` when it does not parse or is not an object."""
    try:
        data = read_json(path)
    except ValueError as exc:
        raise ConfigError(f"{exc}; {_AGAIN}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object (the run's occlusion calibration), got "
                          f"{type(data).__name__}; {_AGAIN}")
    return data


def _sealed_problem(data: dict) -> str | None:
    if CALIBRATION_DIGEST not in data:
        return None
    try:
        got = calibration_digest(data)
    except ValueError:
        got = None
    if got != data[CALIBRATION_DIGEST]:
        return (f"edited since the run wrote it (its content no longer has the {CALIBRATION_DIGEST} it was "
                f"written with)")
    return None


def _pool_problem(pool) -> str | None:
    if not isinstance(pool, list) or not pool:
        return f"pool: expected a non-empty list of [low, medium, high] instance counts, got {json.dumps(pool)[:60]}"
    for n, row in enumerate(pool):
        if not (isinstance(row, list) and len(row) == 3 and all(_is_count(v) for v in row)):
            return (f"pool[{n}]: expected 3 non-negative integers (instances per occlusion bin), got "
                    f"{json.dumps(row)[:60]}")
    if not any(sum(row) for row in pool):
        return "pool: the calibration drops hold no instances"
    return None


def read_calibration(out_dir: str, cfg: SceneConfig) -> list | None:
    """The saved calibration pool of ``cfg``'s run in ``out_dir``: a list of [low, medium, high]
    counts, or None when there is none to reuse (no file, or one of another preset: calibrate).

    Raises:
        ConfigError: naming the file (exit 2) when it does not parse, is not an object, or is
            this preset's but edited since it was written or holds no valid pool.
    """
    path = os.path.join(out_dir, CALIBRATION_NAME)
    if not os.path.exists(path):
        return None
    data = _load(path)
    if data.get("config") != calibration_key(cfg):
        return None  # another preset's (or an edited config): calibrated again and overwritten
    problem = _sealed_problem(data) or _pool_problem(data.get("pool"))
    if problem:
        raise ConfigError(f"{path}: {problem}; {_AGAIN}")
    return data["pool"]


def calibration_problems(root: str, cfg: SceneConfig) -> list[str]:
    """What the checker finds wrong with dataset folder ``root``'s ``occlusion.json`` against its
    ``config.toml`` (``cfg``): none when both agree on the occlusion target.

    A targeted run writes the file before its first image, so a targeted ``config.toml``
    without it, a file whose ``target`` or ``config.occlusion`` differs from ``config.toml``'s
    ``[occlusion]`` (one of the two edited), an edited, damaged or unsealed-and-malformed
    file, or a file beside an untargeted ``config.toml`` are each a violation.
    """
    path = os.path.join(root, CALIBRATION_NAME)
    toml = os.path.join(root, "config.toml")
    target = list(cfg.occlusion.target) if cfg.occlusion.target else None
    if not os.path.exists(path):
        if target is None:
            return []
        return [f"{toml} sets occlusion.target {target} but {path} (the run's calibration, written before its "
                f"first image) is missing"]
    try:
        data = _load(path)
    except ConfigError as exc:
        return [str(exc).replace(f"; {_AGAIN}", "")]
    out = []
    sealed = _sealed_problem(data)
    if sealed:
        out.append(f"{path}: {sealed}")
    saved = data.get("config")
    saved_occlusion = saved.get("occlusion") if isinstance(saved, dict) else None
    if target is None:
        out.append(f"{path} holds the calibration of occlusion.target {data.get('target')} but {toml} sets no "
                   f"occlusion.target")
        return out
    if data.get("target") != target:
        out.append(f"{path} says occlusion.target {data.get('target')} but {toml} says {target}: one of the two "
                   f"was edited")
    if saved_occlusion != config_to_dict(cfg)["occlusion"]:
        out.append(f"{path} config.occlusion {json.dumps(saved_occlusion, sort_keys=True)} differs from {toml} "
                   f"[occlusion] {json.dumps(config_to_dict(cfg)['occlusion'], sort_keys=True)}: one of the two "
                   f"was edited")
    pool = _pool_problem(data.get("pool"))
    if pool:
        out.append(f"{path}: {pool}")
    return out
