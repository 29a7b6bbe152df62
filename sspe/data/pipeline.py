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

   Both are :func:`crop_and_resize`, with K adjusted exactly (``K' = A K``,
   R and t unchanged), so 3D pose targets stay in the camera frame of the original image.

2. **Keypoints**: ``kpts_3d`` from :meth:`BopDataset.keypoints` (bbox centre + farthest points).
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
from sspe.data.augment import augment, check_sample
from sspe.data.targets import vector_field_targets
from sspe.geometry import project_points

__all__ = [
    "crop_and_resize", "letterbox", "first_pass_tile", "mask_window", "candidate_windows", "object_window",
    "PoseDataset", "to_tensors", "collate", "add_targets", "EpochSampler", "worker_init", "make_loader",
]

#: Components of a mask smaller than this fraction of its largest one are dropped by mask_window.
COMPONENT_FRACTION = 0.2


def letterbox(sample: Mapping, out_hw: Sequence[int]) -> dict:
    """The whole image scaled to fit ``out_hw`` (aspect kept), centred, zero-padded; K adjusted.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K``, ``R``, ``t`` (mm)
            and optionally ``kpts_3d`` (n, 3) mm.
        out_hw: (height, width) of the network input.

    Returns:
        :func:`crop_and_resize`'s dict (``kpts_2d`` with ``kpts_3d``).
    """
    h, w = np.asarray(sample["mask"]).shape
    out_h, out_w = (int(v) for v in out_hw)
    scale = min(out_h / h, out_w / w)
    return crop_and_resize(sample, (out_h, out_w), center=((w - 1) / 2, (h - 1) / 2), scale=scale)


def mask_window(mask: np.ndarray, margin: float = 1.5,
                near: float | None = None) -> tuple[tuple[float, float], float] | None:
    """Square window around the object of a (possibly noisy) visible mask.

    The mask's 8-connected components smaller than ``COMPONENT_FRACTION`` of the largest are
    dropped (stray false positives of a predicted mask; an occluder that splits a true mask leaves
    comparable pieces, which are kept); with ``near``, so are those whose box lies farther from the
    largest component's box than ``near`` times that box's larger side (a false positive on another
    object, away from this one: a first pass's window would grow to cover both). The window is
    centred on the box of what remains and its side is ``margin`` times the box's larger side.

    Args:
        mask: (H, W) bool mask.
        margin: side / larger box side, >= 1.
        near: None (every comparable component), or the largest gap, in units of the largest
            component's larger box side, at which a component still counts (``train.first_pass_near``).

    Returns:
        ((cx, cy), side) in the mask's pixels (centres at integers), or None for an empty mask.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"expected mask of shape (H, W), got {mask.shape}")
    if not margin >= 1:
        raise ValueError(f"expected margin >= 1, got {margin!r}")
    if near is not None and not near >= 0:
        raise ValueError(f"expected near None or >= 0, got {near!r}")
    if not mask.any():
        return None
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]  # (count - 1,) component areas, label 0 is background
    keep = np.flatnonzero(areas >= COMPONENT_FRACTION * areas.max()) + 1
    x0s, y0s = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    x1s, y1s = x0s + stats[:, cv2.CC_STAT_WIDTH] - 1, y0s + stats[:, cv2.CC_STAT_HEIGHT] - 1  # inclusive
    if near is not None:
        big = int(np.argmax(areas)) + 1
        reach = near * max(stats[big, cv2.CC_STAT_WIDTH], stats[big, cv2.CC_STAT_HEIGHT])
        gap_x = np.maximum(0, np.maximum(x0s[keep] - x1s[big], x0s[big] - x1s[keep]))  # box-to-box gaps
        gap_y = np.maximum(0, np.maximum(y0s[keep] - y1s[big], y0s[big] - y1s[keep]))
        keep = keep[np.maximum(gap_x, gap_y) <= reach]
    x0, y0, x1, y1 = x0s[keep].min(), y0s[keep].min(), x1s[keep].max(), y1s[keep].max()
    side = float(margin) * float(max(x1 - x0 + 1, y1 - y0 + 1))
    return (0.5 * (x0 + x1), 0.5 * (y0 + y1)), side


def candidate_windows(mask: np.ndarray, margin: float, near: float, k: int) -> list:
    """Up to ``k`` windows of a predicted mask, one per seed: each of its ``k`` largest comparable
    components (area order) with the components within ``near`` of it (:func:`mask_window`);
    the same window twice is kept once. The first is ``mask_window(mask, margin, near)``.

    Returns:
        A list of ((cx, cy), side); empty for an empty mask.
    """
    mask = np.asarray(mask, bool)
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"expected k a positive int, got {k!r}")
    if not mask.any():
        return []
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    seeds = [int(c) + 1 for c in np.argsort(-areas, kind="stable")[:k]
             if areas[c] >= COMPONENT_FRACTION * areas.max()]
    out = []
    for seed in seeds:  # the seed, and the comparable components near it that are not larger
        keep = np.zeros_like(mask)
        keep[labels == seed] = True
        x0, y0, w, h = (int(v) for v in stats[seed, :4])
        reach = near * max(w, h)
        for c in range(1, count):
            if c == seed or areas[c - 1] < COMPONENT_FRACTION * areas.max() or areas[c - 1] > areas[seed - 1]:
                continue  # a larger component is another seed's object
            cx0, cy0, cw, ch = (int(v) for v in stats[c, :4])
            gap = max(0, cx0 - (x0 + w - 1), x0 - (cx0 + cw - 1), cy0 - (y0 + h - 1), y0 - (cy0 + ch - 1))
            if gap <= reach:
                keep |= labels == c
        window = mask_window(keep, margin)
        if window not in out:
            out.append(window)
    return out


def object_window(sample: Mapping, out_hw: Sequence[int], center: Sequence[float], side: float) -> dict:
    """Cut the square window of ``side`` source pixels centred at ``center`` and resize it to ``out_hw``.

    Returns:
        :func:`crop_and_resize`'s dict (zero padding outside the image, K' = A K).
    """
    if not side > 0:
        raise ValueError(f"expected a positive window side, got {side!r}")
    out_h, out_w = (int(v) for v in out_hw)
    return crop_and_resize(sample, (out_h, out_w), center=tuple(center), scale=min(out_h, out_w) / side)


def first_pass_tile(sample: Mapping, full_hw: Sequence[int], out_hw: Sequence[int],
                    rng: np.random.Generator) -> dict:
    """A random ``out_hw`` tile of the whole image letterboxed to ``full_hw``: the first pass's view.

    With probability 1/2 (and a visible object) the tile contains the centre of the object's
    visible-mask box, uniformly placed around it; otherwise it lies uniformly anywhere in the
    letterboxed image. Its scale is the first pass's, so the network learns to segment the object,
    and to find nothing, among the clutter it will see there (``train.full_view_size``).

    Returns:
        :func:`crop_and_resize`'s dict of size ``out_hw`` (K' = A K, zero padding outside).
    """
    full_h, full_w = (int(v) for v in full_hw)
    out_h, out_w = (int(v) for v in out_hw)
    if full_h < out_h or full_w < out_w:
        raise ValueError(f"expected the letterboxed size {tuple(full_hw)} at least the tile's {tuple(out_hw)}")
    view = letterbox(sample, (full_h, full_w))
    mask = np.asarray(view["mask"], bool)
    draw = rng.random()
    if draw < 0.5 and mask.any():
        ys, xs = np.nonzero(mask)
        cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())  # the box centre, view px
        cx += rng.uniform(-0.5, 0.5) * (out_w - 1)
        cy += rng.uniform(-0.5, 0.5) * (out_h - 1)
    else:
        cx = rng.uniform(0.5 * (out_w - 1), full_w - 1 - 0.5 * (out_w - 1))
        cy = rng.uniform(0.5 * (out_h - 1), full_h - 1 - 0.5 * (out_h - 1))
    return crop_and_resize(view, (out_h, out_w), center=(float(cx), float(cy)), scale=1.0)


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


# -- crop and resize (letterbox and object_window use it) ------------------------------------------
def crop_and_resize(
    sample: Mapping,
    out_hw: tuple[int, int],
    center: tuple[float, float] | None = None,
    scale: float | None = None,
    *,
    margin: float = 1.5,
) -> dict:
    """Crop a window around the object and resize it to ``out_hw``, adjusting K exactly.

    The window, ``out_hw / scale`` source pixels (rounded to whole pixels) centred on ``center``, is
    cut out (zero padding outside the image) and resized with ``cv2.resize`` (area averaging when
    shrinking, bilinear when enlarging); the mask uses nearest neighbour at the same pixel centres.
    The map from source to output pixels is the affine ``A``, and ``K' = A K`` with R, t unchanged.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K``, ``R``, ``t`` and
            optionally ``kpts_3d`` (n, 3) mm (then ``kpts_2d`` is returned).
        out_hw: (height, width) of the output in pixels.
        center: (x, y) window centre in source pixels; default the projected centre of the 3D
            keypoints' bbox, or the centre of the mask's bbox without keypoints.
        scale: output pixels per source pixel; default fits the object's extent (the 2D keypoints'
            bbox, or the mask bbox) times ``margin`` into the shorter output side.
        margin: extent multiplier for the default scale.

    Returns:
        New dict with ``image`` (out_h, out_w, 3), ``mask`` (out_h, out_w), ``K`` = A K, ``R``, ``t``
        and ``kpts_2d`` when ``kpts_3d`` is given.
    """
    s = check_sample(sample, ("image", "mask", "K", "R", "t"))
    try:
        out_h, out_w = (int(v) for v in out_hw)
    except (TypeError, ValueError):
        raise ValueError(f"expected out_hw as (height, width), got {out_hw!r}") from None
    if out_h < 1 or out_w < 1:
        raise ValueError(f"expected positive out_hw, got {out_hw}")
    if center is None or scale is None:
        if "kpts_3d" in s:
            pts = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        elif s["mask"].any():
            ys, xs = np.nonzero(s["mask"])
            lo, hi = np.array([xs.min(), ys.min()]), np.array([xs.max(), ys.max()])
        else:
            raise ValueError("crop_and_resize needs kpts_3d or a non-empty mask unless center and "
                             "scale are given")
        if center is None:
            center = 0.5 * (lo + hi)
        if scale is None:
            if margin <= 0:
                raise ValueError(f"expected margin > 0, got {margin}")
            scale = min(out_h, out_w) / (margin * max(float(np.max(hi - lo)), 1.0))
    cx, cy = (float(v) for v in center)
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"expected scale > 0, got {scale}")
    ws, hs = max(1, round(out_w / scale)), max(1, round(out_h / scale))
    x0, y0 = round(cx - (ws - 1) / 2), round(cy - (hs - 1) / 2)

    h, w = s["mask"].shape
    crop = np.zeros((hs, ws, 3), np.uint8)
    crop_mask = np.zeros((hs, ws), bool)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + ws, w), min(y0 + hs, h)
    if sx0 < sx1 and sy0 < sy1:
        crop[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = s["image"][sy0:sy1, sx0:sx1]
        crop_mask[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = s["mask"][sy0:sy1, sx0:sx1]
    fx, fy = out_w / ws, out_h / hs
    interp = cv2.INTER_AREA if fx < 1 or fy < 1 else cv2.INTER_LINEAR
    s["image"] = cv2.resize(crop, (out_w, out_h), interpolation=interp)
    # Nearest source pixel of each output pixel centre: x_src = (x_out + 0.5) / fx - 0.5.
    cols = np.minimum(((np.arange(out_w) + 0.5) / fx).astype(int), ws - 1)
    rows = np.minimum(((np.arange(out_h) + 0.5) / fy).astype(int), hs - 1)
    s["mask"] = crop_mask[rows[:, None], cols[None, :]]
    # cv2.resize maps a crop pixel x_c to fx (x_c + 0.5) - 0.5, and x_c = x_src - x0.
    A = np.array([[fx, 0, fx * (0.5 - x0) - 0.5], [0, fy, fy * (0.5 - y0) - 0.5], [0, 0, 1.0]])
    s["K"] = A @ s["K"]  # K' = A K
    if "kpts_3d" in s:
        s["kpts_2d"] = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])
    return s
