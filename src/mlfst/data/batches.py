"""Batches of windows for Lightning: each split's windows computed once from the memory-mapped
step arrays, then mirrored and scaled per batch."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch
from torch.utils.data import (
    BatchSampler,
    DataLoader,
    Dataset,
    RandomSampler,
    Sampler,
    SequentialSampler,
)

from mlfst.data.windows import (
    Scaling,
    future_targets,
    load_scaling,
    load_split,
    raw_inputs,
    scale_inputs,
)
from mlfst.kinematics import MIRROR_AXIS, mirror_features


class WindowBatches(Dataset):
    """Indexed by an array of window numbers; returns one batch as a dict of tensors.

    Every window's unscaled inputs, targets and labels are computed once, at construction, in
    chunks of `chunk` windows: they are the same every epoch, and gathering them per batch was a
    quarter of an epoch's time on one core. What changes per batch stays per batch: with
    `mirror` > 0 each window of a batch is mirrored (x -> -x in the heading frame, inputs and
    target alike) with that probability, from a seeded generator, then scaled. `ahead` holds
    the labels `ahead_steps` after each window's t (the anticipation targets; a mirror leaves
    them).
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], scaling: Scaling, ws: int, hs: int,
                 hz: float, target: str = "cv_residual", mirror: float = 0.0,
                 seed: int = 0, ahead_steps: Sequence[int] = (), chunk: int = 1024) -> None:
        self.scaling, self.mirror = scaling, mirror
        self.rng = np.random.default_rng(seed)
        ends = np.asarray(arrays["ends"])
        ahead = np.asarray(ahead_steps, dtype=np.int64)
        labels = arrays["labels"]
        parts: dict[str, list[np.ndarray]] = {"x": [], "y": [], "state": [], "ahead": []}
        # at least one chunk, so that a split without windows gives arrays of their shapes
        for i in range(0, max(len(ends), 1), chunk):
            e = ends[i:i + chunk]
            parts["x"].append(raw_inputs(arrays, e, ws, scaling.channels, scaling.features))
            # float32 here, before any mirror: a sign flip commutes with the rounding
            parts["y"].append(future_targets(arrays, e, hs, hz, target, scaling.frame)
                              .astype(np.float32))
            parts["state"].append(np.asarray(labels[e], dtype=np.float32))
            # (n, A, 5): the labels A steps after each t
            parts["ahead"].append(np.asarray(labels[e[:, None] + ahead[None, :]],
                                             dtype=np.float32)
                                  .reshape(len(e), len(ahead), np.shape(labels)[1]))
        self.windows = {k: np.concatenate(v) for k, v in parts.items()}

    def __len__(self) -> int:
        return len(self.windows["x"])

    def __getitem__(self, windows: list[int] | np.ndarray) -> dict[str, torch.Tensor]:
        pick = np.asarray(windows)
        w = self.windows
        x, y = w["x"][pick], w["y"][pick]
        if self.mirror > 0:
            flip = self.rng.random(len(pick)) < self.mirror
            x = mirror_features(x, self.scaling.features, flip)
            y[flip, :, MIRROR_AXIS] *= -1.0
        return {
            "x": torch.from_numpy(scale_inputs(x, self.scaling)),
            "y_m": torch.from_numpy(y),
            "state": torch.from_numpy(w["state"][pick]),
            "ahead": torch.from_numpy(w["ahead"][pick]),
        }


class RankBatches(Sampler[list[int]]):
    """Rank `rank`'s share of every epoch's batches under DDP: every `world`-th batch, as many on
    every rank (a rank with one batch more would wait for the others' gradients forever). Every
    rank draws the same seeded order, so the shares are disjoint."""

    def __init__(self, batches: BatchSampler, rank: int, world: int) -> None:
        if len(batches) < world:
            raise ValueError(f"{len(batches)} training batches cannot be shared by {world} "
                             "DDP processes: lower train.batch_size or trainer.devices")
        self.batches, self.rank, self.world = batches, rank, world

    def __len__(self) -> int:
        return len(self.batches) // self.world

    def __iter__(self) -> Iterator[list[int]]:
        every = list(self.batches)
        yield from every[self.rank::self.world][:len(self)]


def batch_loader(ds: WindowBatches, batch_size: int, shuffle: bool, seed: int = 0,
                 rank: int = 0, world: int = 1) -> DataLoader:
    """One dataset call per batch (vectorised gather) instead of one per window. Under DDP
    (`world` processes), training takes its share of the batches (`RankBatches`) and
    evaluation every `world`-th window from `rank` on: every window once over all ranks, so
    that the synced validation metrics are those of the whole set."""
    if shuffle:
        sampler = RandomSampler(ds, generator=torch.Generator().manual_seed(seed))
    else:
        sampler = SequentialSampler(ds) if world == 1 else range(rank, len(ds), world)
    # drop_last in training: BatchNorm cannot normalise a batch of one.
    drop_last = shuffle and len(ds) > batch_size
    batches: Sampler[list[int]] = BatchSampler(sampler, batch_size=batch_size,
                                               drop_last=drop_last)
    if shuffle and world > 1:
        batches = RankBatches(batches, rank, world)
    return DataLoader(ds, sampler=batches, batch_size=None, num_workers=0)


class WindowDataModule(pl.LightningDataModule):
    def __init__(self, windows_dir: Path, ws: int, hs: int, hz: float, batch_size: int,
                 target: str = "cv_residual", seed: int = 0, mirror: float = 0.0,
                 ahead_steps: Sequence[int] = ()) -> None:
        super().__init__()
        self.windows_dir, self.ws, self.hs, self.hz = Path(windows_dir), ws, hs, hz
        self.ahead_steps = list(ahead_steps)
        self.batch_size, self.target, self.seed, self.mirror = batch_size, target, seed, mirror
        self.scaling = load_scaling(self.windows_dir)

    def split(self, name: str, mirror: float = 0.0) -> WindowBatches:
        return WindowBatches(load_split(self.windows_dir / name), self.scaling, self.ws, self.hs,
                             self.hz, self.target, mirror, self.seed, self.ahead_steps)

    def _shard(self) -> dict[str, int]:
        t = self.trainer
        return {"rank": t.global_rank, "world": t.world_size} if t is not None else {}

    def train_dataloader(self) -> DataLoader:
        return batch_loader(self.split("train", self.mirror), self.batch_size, shuffle=True,
                            seed=self.seed, **self._shard())

    def val_dataloader(self) -> DataLoader:
        return batch_loader(self.split("val"), 1024, shuffle=False, **self._shard())
