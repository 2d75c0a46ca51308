"""Deterministic, resumable, rank-sharded order of training samples.

Epoch ``e`` uses the permutation drawn from ``(seed, e)``; global micro-batch ``b`` holds
positions ``[b * world * B, (b + 1) * world * B)`` of it and rank ``r`` takes its ``r``-th
slice. Each sample carries a seed derived from ``(seed, e, index)`` for its augmentation, so
resuming at micro-batch ``m`` replays exactly what an uninterrupted run would have drawn.
"""

from __future__ import annotations

import numpy as np
import torch


def micro_batches_per_epoch(n: int, batch_size: int, world_size: int) -> int:
    """Full micro-batches each rank gets per epoch (the remainder is dropped)."""
    return n // (batch_size * world_size)


class EpochBatches(torch.utils.data.Sampler):
    """Batch sampler for one epoch, starting at micro-batch ``start``.

    Yields lists of ``(index, sample_seed)`` keys for ``CropDataset``.
    """

    def __init__(self, n: int, batch_size: int, seed: int, epoch: int, rank: int = 0, world_size: int = 1, start: int = 0):
        self.n, self.batch_size, self.seed, self.epoch = n, batch_size, seed, epoch
        self.rank, self.world_size, self.start = rank, world_size, start
        self.count = micro_batches_per_epoch(n, batch_size, world_size)

    def __len__(self) -> int:
        return max(0, self.count - self.start)

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        order = torch.randperm(self.n, generator=g).tolist()
        span = self.batch_size * self.world_size
        for b in range(self.start, self.count):
            lo = b * span + self.rank * self.batch_size
            idx = order[lo : lo + self.batch_size]
            yield [(i, sample_seed(self.seed, self.epoch, i)) for i in idx]


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """A 63-bit seed for one sample's augmentation in one epoch."""
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(2, np.uint64)[0] >> np.uint64(1))
