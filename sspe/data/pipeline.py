"""From BOP samples to network inputs and training batches (paper Section 3.1, "Training").

One model is trained per object (as PVNet, SSPE and the paper): :class:`PoseDataset` wraps a
:class:`~sspe.data.bop.BopDataset` of one object and turns each instance into a training sample:

1. **Input policy** (``config.train.crop``), the same function at training and at test time:

   * ``"full"``: the whole image, letterboxed to ``train.input_size`` (scaled to fit, centred,
     zero-padded; at the paper's 480 x 640 the image itself), see :func:`letterbox`.
   * ``"object"`` (the ``tiny`` and ``cpu`` presets): a square window around the object, resized to
     ``input_size``, see :func:`object_window`. Its centre and side come from a *visible mask*
     through :func:`mask_window`: in training the ground-truth mask; at test time
     (:mod:`sspe.evaluate`) the mask that the same network predicts on a first, letterboxed,
     whole-image pass - never the ground-truth pose. So that the network also knows that first
     view, a fraction ``train.full_view_prob`` of the training samples is letterboxed instead
     (with ``train.full_view_size``: a random tile of the image letterboxed at the first pass's
     scale, :func:`first_pass_tile`).

   Both are :func:`~sspe.data.windows.crop_and_resize` (:mod:`sspe.data.windows`, re-exported
   here), with K adjusted exactly (``K' = A K``, R and t unchanged), so 3D pose targets stay in the
   camera frame of the original image.

2. **Keypoints**: ``kpts_3d`` from :meth:`sspe.data.bop.BopDataset.keypoints` (bbox centre + farthest points).
3. **Augmentation** (training only): :func:`sspe.data.augment.augment` with the
   variant's ``config.augment`` (random-erasing fraction of Table 2), applied to the small input
   (cheaper than on the full image; its shift and zoom also jitter the object window, as the
   first-pass window at test time is only approximate).
4. **Targets**: unit vector fields (:func:`sspe.data.targets.vector_field_targets`), in
   :func:`collate` or, for large inputs, on the training device (:func:`add_targets`).

Determinism: every random draw of sample ``index`` in epoch ``epoch`` comes from
``numpy.random.default_rng([seed, epoch, index])``, so a batch does not depend on the number of
loader workers, on which worker made it, or on an interruption; :class:`EpochSampler` hands the
dataset ``(index, epoch)`` keys - ``(index, epoch, step)`` when it knows the batch size - and can
start an epoch part-way (resuming a run).

Recipe options (``config.train``, all off by default):

* ``augment_after_steps`` (a curriculum): a sample of a batch whose 0-based step (optimiser steps
  taken before it) is below it is neither augmented nor a whole-image view; keys without a step
  (``ds[i]``, ``ds[i, epoch]``) get the configured augmentation.
* ``cache_images``: the dataset's decoded sample (image, mask, pose) is kept in memory after its
  first read; image and mask are stored read-only and every later view is computed from them as
  from the files, so batches are bit-identical with and without the cache.
"""

from __future__ import annotations

import multiprocessing
import random
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from sspe.config import Config
from sspe.data.augment import augment
from sspe.data.targets import vector_field_targets
from sspe.data.windows import (candidate_windows, crop_and_resize, first_pass_tile, letterbox, mask_window,
                               object_window)
from sspe.geometry import project_points

__all__ = [
    "crop_and_resize", "letterbox", "first_pass_tile", "mask_window", "candidate_windows", "object_window",
    "PoseDataset", "to_tensors", "collate", "add_targets", "EpochSampler", "worker_init", "make_loader",
]

def to_tensors(sample: Mapping) -> dict[str, Any]:
    """Numpy sample -> torch: ``image`` (3, H, W) float32 in [0, 1], ``mask`` (H, W) bool, ``K``,
    ``R`` (3, 3), ``t`` (3,) mm, ``kpts_3d`` (n, 3) mm, ``kpts_2d`` (n, 2) px as float32; ids as int."""
    image = torch.from_numpy(np.ascontiguousarray(sample["image"])).permute(2, 0, 1).float().div_(255.0)
    out: dict[str, Any] = {
        "image": image.contiguous(),  # (3, H, W)
        "mask": torch.from_numpy(np.ascontiguousarray(sample["mask"], dtype=bool)),
    }
    for key in ("K", "R", "t", "kpts_3d", "kpts_2d"):
        out[key] = torch.as_tensor(np.asarray(sample[key], dtype=np.float64), dtype=torch.float32)
    for key in ("obj_id", "scene_id", "im_id", "gt_id", "index", "epoch"):
        if key in sample:
            out[key] = int(sample[key])
    return out


class PoseDataset(Dataset):
    """Training (or oracle-window evaluation) samples of one object.

    Args:
        dataset: a :class:`~sspe.data.bop.BopDataset` holding the object.
        obj_id: the object (id or name, :meth:`~sspe.data.bop.BopDataset.object_id`); only its instances
            are used.
        config: the run's :class:`~sspe.config.Config` (``train.input_size``, ``train.crop``,
            ``train.crop_margin``, ``train.full_view_prob``, ``augment``, ``model.n_keypoints``).
        train: augment and mix in whole-image views (True), or neither (False: the deterministic
            view of the input policy, with the window from the ground-truth mask).
        seed: seed of the per-sample generators; default ``config.train.seed``.

    ``ds[key]`` takes an index, an ``(index, epoch)`` pair or an ``(index, epoch, step)`` triple
    (what :class:`EpochSampler` yields; ``step`` drives ``train.augment_after_steps``) and returns
    :func:`to_tensors`' dict plus ``index`` and ``epoch``.
    """

    def __init__(self, dataset, obj_id, config: Config, train: bool = True, seed: int | None = None) -> None:
        if not isinstance(config, Config):
            raise ValueError(f"expected a Config, got {type(config).__name__}")
        self.dataset = dataset
        self.obj_id = dataset.object_id(obj_id)
        self.indices = [i for i, s in enumerate(dataset.samples) if s.obj_id == self.obj_id]
        if not self.indices:
            raise ValueError(f"no instance of object {obj_id!r} in {dataset!r}")
        self.config = config
        self.train = bool(train)
        self.seed = int(config.train.seed if seed is None else seed)
        self.kpts_3d = dataset.keypoints(self.obj_id, n=config.model.n_keypoints)  # (n, 3) mm
        self._cache: dict[int, dict] | None = {} if config.train.cache_images else None

    def __len__(self) -> int:
        return len(self.indices)

    def _key(self, key) -> tuple[int, int, int | None]:
        parts = tuple(key) if isinstance(key, (tuple, list)) else (key, 0)
        if len(parts) not in (2, 3):
            raise ValueError(f"expected an index, (index, epoch) or (index, epoch, step), got {key!r}")
        index, epoch = int(parts[0]), int(parts[1])
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        return index, epoch, int(parts[2]) if len(parts) == 3 else None

    def _read(self, index: int) -> dict:
        """The dataset's sample ``index`` (from the in-memory cache with ``train.cache_images``)."""
        if self._cache is None:
            return dict(self.dataset[self.indices[index]])
        cached = self._cache.get(index)
        if cached is None:
            cached = dict(self.dataset[self.indices[index]])
            for key in ("image", "mask"):  # shared by every later view: a write would raise
                cached[key].setflags(write=False)
            self._cache[index] = cached
        return {k: v.copy() if isinstance(v, np.ndarray) and v.flags.writeable else v for k, v in cached.items()}

    def __getitem__(self, key) -> dict[str, Any]:
        index, epoch, step = self._key(key)
        rng = np.random.default_rng([self.seed, epoch, index])
        sample = self._read(index)
        sample["kpts_3d"] = self.kpts_3d
        cfg = self.config.train
        augmented = self.train and (step is None or step >= cfg.augment_after_steps)  # the curriculum
        whole = cfg.crop == "full" or (self.train and rng.random() < cfg.full_view_prob and augmented)
        window = None if whole else mask_window(sample["mask"], cfg.crop_margin)
        if window is None and not whole:  # no visible pixel: frame the projected keypoints instead
            kpts = project_points(self.kpts_3d, sample["K"], sample["R"], sample["t"])
            lo, hi = kpts.min(axis=0), kpts.max(axis=0)
            window = (tuple(0.5 * (lo + hi)), cfg.crop_margin * max(float(np.max(hi - lo)), 1.0))
        if window is None and whole and cfg.crop == "object" and cfg.full_view_size is not None:
            sample = first_pass_tile(sample, cfg.full_view_size, cfg.input_size, rng)
        elif window is None:
            sample = letterbox(sample, cfg.input_size)
        else:
            sample = object_window(sample, cfg.input_size, *window)
        if augmented:
            sample = augment(sample, rng, self.config.augment)
        sample.update(index=index, epoch=epoch)
        return to_tensors(sample)


_STACKED = ("image", "mask", "K", "R", "t", "kpts_3d", "kpts_2d")


def collate(samples: Sequence[Mapping], targets: bool = True) -> dict[str, torch.Tensor]:
    """Stack :class:`PoseDataset` samples into a batch.

    Args:
        samples: dicts from :class:`PoseDataset`.
        targets: also compute ``vectors``, the (B, n, 2, H, W) unit vector-field targets
            (False leaves that to :func:`add_targets` on the training device).

    Returns:
        ``image`` (B, 3, H, W) float32, ``mask`` (B, H, W) bool, ``K``, ``R`` (B, 3, 3), ``t``
        (B, 3) mm, ``kpts_3d`` (B, n, 3) mm, ``kpts_2d`` (B, n, 2) px, ids as (B,) int64 and,
        with ``targets``, ``vectors``.
    """
    if not samples:
        raise ValueError("expected at least one sample to collate, got none")
    batch = {key: torch.stack([s[key] for s in samples]) for key in _STACKED}
    for key in ("obj_id", "scene_id", "im_id", "gt_id", "index", "epoch"):
        if all(key in s for s in samples):
            batch[key] = torch.tensor([s[key] for s in samples], dtype=torch.int64)
    return add_targets(batch) if targets else batch


def collate_without_targets(samples: Sequence[Mapping]) -> dict[str, torch.Tensor]:
    """:func:`collate` with ``targets=False`` (a picklable callable for loader workers)."""
    return collate(samples, targets=False)


def add_targets(batch: dict) -> dict:
    """Add ``batch["vectors"]``: unit vectors from every mask pixel to every keypoint (on mask's device)."""
    batch["vectors"] = vector_field_targets(batch["mask"], batch["kpts_2d"])  # (B, n, 2, H, W)
    return batch


class EpochSampler(DistributedSampler):
    """A :class:`~torch.utils.data.DistributedSampler` that yields ``(index, epoch)`` keys.

    The order of epoch e is torch's DistributedSampler order for ``seed`` and e (a permutation
    shared by all ranks, each rank taking every ``num_replicas``-th index), so one process
    (``num_replicas=1``) and several agree on the data of an epoch. :meth:`set_epoch` can skip the
    first samples of this rank's share (``start``), which is how a resumed run continues an epoch.

    With ``batch_size`` (per process, full batches) the keys are ``(index, epoch, step)``, ``step``
    the 0-based optimiser step of the sample's batch: ``epoch * (num_samples // batch_size) +
    position // batch_size``, the position counted from the start of this rank's share.
    """

    def __init__(self, dataset, num_replicas: int = 1, rank: int = 0, shuffle: bool = True, seed: int = 0,
                 batch_size: int | None = None):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=False)
        if batch_size is not None and not (isinstance(batch_size, int) and batch_size >= 1):
            raise ValueError(f"expected batch_size None or a positive int, got {batch_size!r}")
        self.batch_size = batch_size
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        """Select epoch ``epoch`` and skip this rank's first ``start`` samples of it."""
        if not 0 <= start <= self.num_samples:
            raise ValueError(f"expected start in [0, {self.num_samples}], got {start}")
        super().set_epoch(epoch)
        self.start = int(start)

    def __iter__(self):
        indices = list(super().__iter__())[self.start:]
        if self.batch_size is None:
            return iter([(i, self.epoch) for i in indices])
        first = self.epoch * (self.num_samples // self.batch_size)  # step of this epoch's first batch
        return iter([(i, self.epoch, first + (self.start + p) // self.batch_size) for p, i in enumerate(indices)])

    def __len__(self) -> int:
        return self.num_samples - self.start


def worker_init(worker_id: int) -> None:
    """Loader-worker setup: one OpenCV and one torch thread, and global generators seeded from torch's worker seed
    (the samples themselves draw only from their own (seed, epoch, index) generator)."""
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


def make_loader(dataset: PoseDataset, batch_size: int, num_workers: int = 0, rank: int = 0,
                world_size: int = 1, targets: bool = True, pin_memory: bool = False):
    """Training loader of ``batch_size`` samples per process, and its :class:`EpochSampler`.

    Batches are full (the incomplete last batch of an epoch is dropped). Workers are persistent and
    start by ``forkserver`` (``spawn`` where there is none), not ``fork``: a forked child of a
    process that has used OpenCV's thread pool can deadlock in its first OpenCV call. The sampler
    yields ``(index, epoch, step)`` keys (``train.augment_after_steps``). Returns (loader,
    sampler); call ``sampler.set_epoch(epoch, start)`` before iterating an epoch.
    """
    if not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"expected a positive batch_size, got {batch_size!r}")
    sampler = EpochSampler(dataset, num_replicas=world_size, rank=rank, shuffle=True, seed=dataset.seed,
                           batch_size=batch_size)
    context = None
    if num_workers > 0:  # not fork: a forked child of a process that used OpenCV's threads can hang
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    loader = DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
        collate_fn=collate if targets else collate_without_targets, drop_last=True,
        worker_init_fn=worker_init if num_workers > 0 else None, pin_memory=pin_memory,
        persistent_workers=num_workers > 0, multiprocessing_context=context,
    )
    return loader, sampler
