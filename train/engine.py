"""The training loop: AdamW, warm-up, accumulation, clipping, bf16, DDP, exact resume."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import time
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel

from pipeline.core.base.fileio import atomic_write
from pipeline.core.base.runner import Failed

from .checkpoint import TrainState, check_finite, load_checkpoint, save_checkpoint, set_rng_state
from .config import Config, ConfigError, config_to_dict, dump_toml
from .data import AugmentSpec, CropDataset, CropSpec, finish_batch, load_annotations, resolve_split
from .data.depth import input_channels
from .data.formats import AmodalSet
from .errors import InputError
from .fingerprint import History, resume_changes, run_fingerprint
from .distributed import DistInfo, barrier, cleanup, replicas_in_sync, setup_distributed
from .logs import append_jsonl, format_duration, plot_curves, read_jsonl
from .losses import vita_loss
from .models import build_model, load_encoder_weights, load_matching_weights
from .device import autocast_for, precision_note, resolve_device
from .predictor import Predictor
from .sampler import EpochBatches, micro_batches_per_epoch
from .scoring import score_split


def load_split(cfg: Config, which: str) -> AmodalSet | None:
    """The train or val ``AmodalSet`` named by the config (None when no val split)."""
    d = cfg.data
    ann, images = (d.train_ann, d.train_images) if which == "train" else (d.val_ann, d.val_images)
    split = d.train_split if which == "train" else d.val_split
    if not ann:
        if not d.root:
            raise ConfigError(f"data.root or data.{which}_ann must be set")
        if not split:
            return None
        ann, root = resolve_split(d.root, split)
        images = images or root
    elif not images:
        images = Path(ann).parent
    return load_annotations(ann, images, d.format, d.min_visible_area)


def crop_spec(cfg: Config) -> CropSpec:
    return CropSpec(cfg.data.crop_size, cfg.data.crop_pad, cfg.data.crop_enlarge)


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """No weight decay on norms, biases, position embedding and CLS token (as MAE fine-tuning)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if p.ndim <= 1 or name.endswith(("pos_embed", "cls_token")):
            no_decay.append(p)
        else:
            decay.append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def lr_factor(step: int, warmup: int, total: int, schedule: str, floor: float) -> float:
    """LR multiplier at optimiser step ``step``: linear warm-up, then constant or cosine."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if schedule == "cosine":
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))
    return 1.0


def _worker_errors_unwrapped(loader):
    """The loader's batches; an error raised in a DataLoader worker comes back as its own one line.

    PyTorch re-raises a worker's exception with the worker's traceback folded into the message;
    the error's last line is what went wrong (an image that does not decode, named).
    """
    try:
        yield from loader
    except Exception as exc:
        text = str(exc)
        if "in DataLoader worker process" not in text.split("\n", 1)[0]:
            raise
        last = [line for line in text.splitlines() if line.strip()][-1]
        message = re.sub(r"^[\w.]+: ", "", last.strip())
        try:
            unwrapped = type(exc)(message)
        except Exception:  # an exception type that takes other arguments
            unwrapped = RuntimeError(message)
        raise unwrapped from None


class Trainer:
    """Owns the model, optimiser, data and state of one training run.

    Args:
        cfg: the resolved config.
        resume: checkpoint to continue from exactly, or None.
        log: print progress lines (rank 0 only).
        allow_change: fingerprint names (``optim.lr``, ...) a resume may change deliberately;
            any other change from what the checkpoint was made of is refused.

    Nothing is written until ``fit``: everything that can be refused is checked here.
    """

    def __init__(self, cfg: Config, resume: str | Path | None = None, log: bool = True, allow_change=()):
        self.cfg = cfg
        if cfg.train.threads > 0:
            torch.set_num_threads(cfg.train.threads)
        self.device = resolve_device(cfg.train.device, "train.device")
        self.dist: DistInfo = setup_distributed(self.device.type)
        if self.dist.enabled and self.device.type == "cuda":
            self.device = torch.device("cuda", self.dist.local_rank)
        self.verbose = log and self.dist.is_main
        self.out = Path(cfg.train.out_dir)
        torch.manual_seed(cfg.train.seed)
        self.train_set = load_split(cfg, "train")
        self.val_set = load_split(cfg, "val")
        for data in (self.train_set, self.val_set):
            if data is not None:
                data.check_images()  # missing, undecodable or resized pictures: refused before any write
                data.check_depth(cfg.data.depth)  # an RGB-D run: every image has its depth source
        self.fingerprint = run_fingerprint(cfg)
        aug = AugmentSpec(**{k: v for k, v in config_to_dict(cfg)["augment"].items() if k != "enabled"})
        self.dataset = CropDataset(self.train_set, crop_spec(cfg), aug if cfg.augment.enabled else None, cfg.data.crop_on,
                                   cache_mb=cfg.data.cache_mb, raw=True, depth=cfg.data.depth)
        self._data = None  # the DataLoader, made once: its workers (and their caches) live across epochs
        self._saved_step = -1  # the step last.pt holds, so the run's end does not write it twice
        o = cfg.optim
        self.micro_per_epoch = micro_batches_per_epoch(len(self.dataset), o.batch_size, self.dist.world_size)
        self.steps_per_epoch = self.micro_per_epoch // o.grad_accum
        if self.steps_per_epoch == 0:
            raise InputError(
                f"{len(self.dataset)} training instances are fewer than one optimiser step needs "
                f"(batch {o.batch_size} x accumulation {o.grad_accum} x {self.dist.world_size} ranks)"
            )
        self.total_steps = cfg.train.max_steps or cfg.train.epochs * self.steps_per_epoch
        self.input_channels = input_channels(cfg.data.depth)
        self.model = build_model(cfg.model.name, cfg.data.crop_size, cfg.model.block, cfg.model.drop_path,
                                 in_chans=len(self.input_channels))
        self.state = TrainState()
        self.resumed_from, self.changes = resume, {}
        ckpt = load_checkpoint(resume) if resume else None
        if ckpt is None:
            self._initialise_weights()
        else:
            check_finite(ckpt["model"], resume)
            self.changes = resume_changes(ckpt, self.fingerprint, allow_change, resume, self.out / "history.jsonl")
        self.model.to(self.device)
        self.optimizer = torch.optim.AdamW(param_groups(self.model, o.weight_decay), lr=o.lr, betas=o.betas)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, o.warmup_steps, self.total_steps, o.schedule, o.min_lr_ratio)
        )
        if ckpt is not None:
            self._restore(ckpt, resume)
        self.ddp = DistributedDataParallel(self.model) if self.dist.enabled else self.model

    def _print(self, msg: str) -> None:
        if self.verbose:
            print(msg, flush=True)

    def _initialise_weights(self) -> None:
        m = self.cfg.model
        if m.pretrained:
            report = load_encoder_weights(self.model.encoder, m.pretrained)
            self._print(f"encoder weights from {m.pretrained}:\n{report.summary()}")
        if m.init_from:
            report = load_matching_weights(self.model, m.init_from)
            self._print(f"initialised from {m.init_from}:\n{report.summary()}")

    def _restore(self, ckpt: dict, path) -> None:
        try:
            self.model.load_state_dict(ckpt["model"])
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.scheduler.load_state_dict(ckpt["scheduler"])
            self.state = TrainState(**ckpt["state"])
            set_rng_state(ckpt["rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            first = (str(e).strip().splitlines() or [""])[0][:200]
            raise InputError(f"{path}: does not fit this run's model / optimiser ({type(e).__name__}: {first})") from None
        self._apply_allowed_changes(ckpt.get("config", {}).get("optim", {}))
        if self.dist.is_main:
            self._trim_log()
        self._print(f"resumed from {path} at step {self.state.step} (epoch {self.state.epoch}, micro-batch {self.state.micro})")

    def _apply_allowed_changes(self, old: dict) -> None:
        """Make a deliberate change (``--allow-change``) take effect instead of the checkpoint's values.

        The optimiser state restores the old learning rate, betas and weight decay; another
        batch size or accumulation re-counts the position within the epoch in samples.
        """
        o, s = self.cfg.optim, self.state
        if (old.get("lr"), list(old.get("betas", [])), old.get("weight_decay")) != (o.lr, list(o.betas), o.weight_decay):
            for i, g in enumerate(self.optimizer.param_groups):
                g["initial_lr"], g["betas"] = o.lr, tuple(o.betas)
                g["weight_decay"] = o.weight_decay if i == 0 else 0.0  # param_groups: decay, then no decay
            self.scheduler.base_lrs = [o.lr] * len(self.optimizer.param_groups)
            for g, factor in zip(self.optimizer.param_groups, self.scheduler.lr_lambdas):
                g["lr"] = o.lr * factor(self.scheduler.last_epoch)
            self.scheduler._last_lr = [g["lr"] for g in self.optimizer.param_groups]
        if (old.get("batch_size"), old.get("grad_accum")) != (o.batch_size, o.grad_accum) and s.micro:
            micro = s.micro * int(old.get("batch_size", o.batch_size)) // o.batch_size
            s.micro = micro - micro % o.grad_accum
            if s.micro >= self.steps_per_epoch * o.grad_accum:
                s.epoch, s.micro = s.epoch + 1, 0

    def _trim_log(self) -> None:
        """Drop log records past the resumed step (a killed run logged steps it never saved)."""
        log = self.out / "log.jsonl"
        if not log.is_file():
            return
        keep = [r for r in read_jsonl(log) if r.get("step", 0) <= self.state.step]
        atomic_write(str(log), "".join(json.dumps(r) + "\n" for r in keep).encode())

    def _loader(self) -> torch.utils.data.DataLoader:
        """The DataLoader, positioned at the current epoch and micro-batch.

        One loader for the whole run: with workers they persist between epochs, keeping their
        decoded-image caches; the batch sampler is moved to the next epoch before each pass.
        """
        o, d = self.cfg.optim, self.cfg.data
        if self._data is None:
            sampler = EpochBatches(len(self.dataset), o.batch_size, self.cfg.train.seed, self.state.epoch,
                                   self.dist.rank, self.dist.world_size, self.state.micro)
            # Its own generator: creating an iterator must not draw from the global RNG, or a
            # resumed run (one extra iterator) would drift from an uninterrupted one.
            gen = torch.Generator().manual_seed(self.cfg.train.seed * 100_003)
            self._data = torch.utils.data.DataLoader(
                self.dataset, batch_sampler=sampler, num_workers=d.num_workers, generator=gen,
                pin_memory=self.device.type == "cuda", persistent_workers=d.num_workers > 0,
                prefetch_factor=4 if d.num_workers > 0 else None,
            )
        sampler = self._data.batch_sampler
        sampler.epoch, sampler.start = self.state.epoch, self.state.micro
        return self._data

    def validate(self) -> dict | None:
        """ViTA-Seg metrics of the current model on the val split (rank 0), or None."""
        if self.val_set is None or not self.dist.is_main:
            return None
        predictor = Predictor(self.model, crop_spec(self.cfg), self.device, self.cfg.optim.batch_size * 2, self.cfg.train.amp,
                              depth_source=self.cfg.data.depth)
        result = score_split(self.val_set, predictor, crop_on=self.cfg.data.crop_on, max_images=self.cfg.train.eval_max_images,
                             depth=self.cfg.data.depth)
        self.model.train()
        return result

    def save(self, tag: str | None = None) -> Path | None:
        """Write ``last.pt`` (and ``checkpoints/step_N.pt``) on rank 0.

        The step checkpoint is a hard link to the ``last.pt`` just written (a copy where the
        file system has no links): a ViT-B checkpoint with its AdamW state is about 1.1 GB,
        and the next save replaces ``last.pt`` by a rename, which leaves the link's file as it is.
        """
        if not self.dist.is_main:
            return None
        cfgd, fp = config_to_dict(self.cfg), self.fingerprint
        path = save_checkpoint(self.out / "last.pt", self.model, self.optimizer, self.scheduler, self.state, cfgd, fp,
                               input_channels=self.input_channels)
        self._saved_step = self.state.step
        if tag:
            step_dir = self.out / "checkpoints"
            step_dir.mkdir(parents=True, exist_ok=True)
            target, tmp = step_dir / f"{tag}.pt", step_dir / f"{tag}.pt.tmp"
            tmp.unlink(missing_ok=True)
            try:
                os.link(path, tmp)
            except OSError:
                shutil.copyfile(path, tmp)
            os.replace(tmp, target)
            old = sorted(step_dir.glob("step_*.pt"))[: -self.cfg.train.keep_checkpoints or None]
            for p in old if self.cfg.train.keep_checkpoints > 0 else []:
                p.unlink()
        return path

    def _samples_per_step(self) -> int:
        return self.cfg.optim.batch_size * self.cfg.optim.grad_accum * self.dist.world_size

    def _throughput(self) -> float:
        """Training samples per second (all ranks) since the last call, validation excluded."""
        now = time.perf_counter()
        done = self.state.step * self._samples_per_step()
        last_t, last_n = self._rate_mark
        self._rate_mark = (now, done)
        return (done - last_n) / max(now - last_t, 1e-9)

    def _validations_left(self) -> int:
        """Validations between the current step and this run's stop (each epoch's end for
        ``eval_every = 0``, and always one at the last step)."""
        t, s = self.cfg.train, self.state
        if t.eval_every < 0 or self.val_set is None or s.step >= self._stop_at:
            return 0
        n = t.eval_every or self.steps_per_epoch  # every epoch has steps_per_epoch steps
        marks = self._stop_at // n - s.step // n
        return marks + (1 if self._stop_at == self.total_steps and self.total_steps % n else 0)

    def _eta(self, interval_steps_per_s: float, validate_now: bool) -> tuple[float, float]:
        """(steps/s, seconds left to this run's stop): the training rate since the first logged
        step (start-up excluded; the interval's rate before that), plus the last validation's
        duration for each validation still to come (``validate_now``: one runs after this step)."""
        s = self.state
        now = time.perf_counter()
        if self._eta_mark is None:
            self._eta_mark = (now, s.step, self._val_seconds_total)
            rate = interval_steps_per_s
        else:
            t_mark, step_mark, val_mark = self._eta_mark
            train_s = now - t_mark - (self._val_seconds_total - val_mark)
            rate = (s.step - step_mark) / train_s if train_s > 0 and s.step > step_mark else interval_steps_per_s
        left = (self._stop_at - s.step) / rate if rate > 0 else math.inf
        return rate, left + (self._validations_left() + validate_now) * self._val_seconds_last

    def _step_done(self, parts: dict, t0: float, end_of_epoch: bool) -> None:
        t, s = self.cfg.train, self.state
        every = lambda n: (n > 0 and s.step % n == 0) or (n == 0 and end_of_epoch) or s.step == self.total_steps  # noqa: E731
        validate_now = t.eval_every >= 0 and every(t.eval_every)
        if self.dist.is_main and (s.step % t.log_every == 0 or s.step == 1):
            rate = self._throughput()
            steps_rate, eta = self._eta(rate / self._samples_per_step(), validate_now)
            rec = {"kind": "train", "step": s.step, "epoch": s.epoch, "lr": self.scheduler.get_last_lr()[0],
                   "seconds": round(time.time() - t0, 2), "samples_per_s": round(rate, 2),
                   "steps_per_s": round(steps_rate, 4), "eta_s": round(eta, 1) if math.isfinite(eta) else None,
                   **{k: round(v, 6) for k, v in parts.items()}}
            append_jsonl(self.out / "log.jsonl", rec)
            self._print(f"step {s.step}/{self.total_steps} epoch {s.epoch} loss {parts['loss']:.4f} lr {rec['lr']:.3g} "
                        f"{rate:.3g} samples/s {steps_rate:.3g} steps/s ETA {format_duration(eta)}")
        if validate_now:
            v0 = time.perf_counter()
            result = self.validate()
            if result is not None:
                self._val_seconds_last = time.perf_counter() - v0
                self._val_seconds_total += self._val_seconds_last
            self._rate_mark = (time.perf_counter(), self._rate_mark[1])  # validation time is not training time
            if result is not None:
                rec = {"kind": "val", "step": s.step, **{k: result[k] for k in ("mIoU_A", "mIoU_V", "mIoU_O", "n_instances")},
                       "seconds": round(self._val_seconds_last, 2)}
                append_jsonl(self.out / "log.jsonl", rec)
                self._print(f"  val mIoU_A {result['mIoU_A']} mIoU_V {result['mIoU_V']} mIoU_O {result['mIoU_O']}")
            barrier(self.dist)
        if every(t.ckpt_every):
            self.save(f"step_{s.step:07d}")
            if self.dist.is_main:
                plot_curves(self.out / "log.jsonl", self.out / "curves.png")

    def fit(self, stop_after: int | None = None) -> Path:
        """Train to ``total_steps`` (or stop after ``stop_after`` more steps, checkpointed).

        Returns:
            The path of ``last.pt``.
        """
        cfg, o, s = self.cfg, self.cfg.optim, self.state
        if self.dist.is_main:
            self._record_start()
        self._print(
            f"training {cfg.model.name} on {len(self.dataset)} instances ({self.train_set.format}), "
            f"{self.dist.world_size} rank(s) on {self.device}, {self.steps_per_epoch} steps/epoch, {self.total_steps} steps, "
            f"{precision_note(self.device, cfg.train.amp)}"
        )
        stop_at = min(self.total_steps, s.step + stop_after) if stop_after else self.total_steps
        self._stop_at = stop_at
        t0 = time.time()
        self._rate_mark = (time.perf_counter(), s.step * self._samples_per_step())
        self._eta_mark, self._val_seconds_last, self._val_seconds_total = None, 0.0, 0.0
        self.ddp.train()
        usable = self.steps_per_epoch * o.grad_accum
        while s.step < stop_at:
            for batch in _worker_errors_unwrapped(self._loader()):
                s.micro += 1
                sync = s.micro % o.grad_accum == 0
                parts = self._forward_backward(batch, sync)
                if not sync:
                    continue
                self._check_and_clip_gradients(parts)
                self.optimizer.step()
                self.scheduler.step()
                self.optimizer.zero_grad(set_to_none=True)
                s.step += 1
                end_of_epoch = s.micro >= usable
                if end_of_epoch:
                    s.epoch, s.micro = s.epoch + 1, 0
                self._step_done(parts, t0, end_of_epoch)
                if end_of_epoch or s.step >= stop_at:
                    break
        in_sync = replicas_in_sync(self.model, self.dist)
        if self.dist.is_main:
            end = {"kind": "end", "step": s.step, "world_size": self.dist.world_size, "replicas_in_sync": in_sync,
                   "seconds": round(time.time() - t0, 2), "device": str(self.device),
                   "precision": precision_note(self.device, cfg.train.amp)}
            if self.device.type == "cuda":
                end["gpu"] = torch.cuda.get_device_name(self.device)
                end["cuda_max_memory_mib"] = round(torch.cuda.max_memory_allocated(self.device) / 2**20)
            append_jsonl(self.out / "log.jsonl", end)
        if not in_sync:
            raise RuntimeError("DDP replicas diverged: parameters differ between ranks")
        path = self.save() if self._saved_step != s.step else self.out / "last.pt"
        if self.dist.is_main:
            plot_curves(self.out / "log.jsonl", self.out / "curves.png")
        barrier(self.dist)
        self._print(f"done at step {s.step}; checkpoint {path}")
        return self.out / "last.pt"

    def _record_start(self) -> None:
        """The run folder's record: its first config (written once, never overwritten by a resume)
        and a history entry for this start or resume, with any deliberate change."""
        self.out.mkdir(parents=True, exist_ok=True)
        fresh = self.resumed_from is None
        if fresh:  # a new run: records of an earlier, checkpoint-less attempt go
            (self.out / "log.jsonl").unlink(missing_ok=True)
        cfgd = config_to_dict(self.cfg)
        if fresh or not (self.out / "config.toml").is_file():
            atomic_write(str(self.out / "config.json"), json.dumps(cfgd, indent=2).encode())
            atomic_write(str(self.out / "config.toml"), dump_toml(cfgd).encode())
        entry = {"event": "start" if fresh else "resume", "step": self.state.step}
        if not fresh:
            entry.update(checkpoint=str(self.resumed_from), changes=self.changes)
        History(self.out / "history.jsonl").append({**entry, "fingerprint": self.fingerprint})

    def _check_and_clip_gradients(self, parts: dict) -> None:
        """Stop a diverged run before its step writes NaN into the weights; clip to ``optim.clip_grad``.

        The gradients are all-reduced by now, so every rank computes the same norm and stops at
        the same step. Nothing is saved: the last checkpoint stays as it was.

        Raises:
            Failed: naming the step, the loss and how to go on.
        """
        params = [p for p in self.model.parameters() if p.grad is not None]
        norm = torch.nn.utils.get_total_norm([p.grad for p in params])
        if not bool(torch.isfinite(norm)):
            kept = f"its last checkpoint {self.out / 'last.pt'} is kept" if (self.out / "last.pt").is_file() \
                else "no checkpoint was written"
            raise Failed(f"training diverged at step {self.state.step + 1}: the gradient norm is {float(norm)} "
                         f"(loss {parts['loss']:.4g}); nothing of this step was saved and {kept}; lower optim.lr "
                         f"(on a resume: --set optim.lr=... --allow-change optim.lr)")
        if self.cfg.optim.clip_grad > 0:
            torch.nn.utils.clip_grads_with_norm_(params, self.cfg.optim.clip_grad, norm)

    def _forward_backward(self, batch: dict, sync: bool) -> dict:
        batch = finish_batch(batch, self.device)
        ctx = self.ddp.no_sync() if (self.dist.enabled and not sync) else torch.enable_grad()
        with ctx:
            with autocast_for(self.device, self.cfg.train.amp):
                outputs = self.ddp(batch["input"])
            loss, parts = vita_loss(outputs, batch, self.cfg.loss.kind, self.cfg.loss.amodal_weight, self.cfg.loss.occluded_weight)
            (loss / self.cfg.optim.grad_accum).backward()
        return parts

    def close(self) -> None:
        cleanup(self.dist)

