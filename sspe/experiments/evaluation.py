"""Scoring pose heads and RANSAC voting + PnP on identical simulated test fields (Section 3.2).

Every test instance gets one simulated field, a function of (seed, split, scene, image, gt) only:
:func:`field_rng` seeds :func:`sspe.simulate.simulate_crop` on the instance's visible mask, so every
method of a seed sees the same vectors. The pose heads read m pixels per keypoint drawn by
:func:`sspe.nn.sampling.sample_pixels` with a per-instance torch generator (the same pixels for every
head with the same m) and :func:`sspe.nn.sampling.gather_direction_vectors`, exactly what
:meth:`sspe.nn.pose_head.PoseHead.forward_dense` does; the two-stage baseline runs
:func:`sspe.voting.voting_pnp` on the whole (dense) field of the crop. Fields live on the crop of the
mask's bounding box with K shifted accordingly, which leaves normalised coordinates, voting and PnP
unchanged.

Metrics (:mod:`sspe.metrics`): ADD at 0.1 d (ADD-S for symmetric objects), d from ``models_info``;
the 2D projection error at 5 px; rotation and translation errors. An instance without visible pixels
is a counted failure (``valid`` False) for every method. :func:`method_result` packs per-image
records and the summary in the schema of :mod:`sspe.results`.
"""

from __future__ import annotations

import math
import time
import zlib

import numpy as np
import torch

from sspe.geometry import project_points
from sspe.metrics import method_summary, pose_record
from sspe.nn.pose_head import PoseHead
from sspe.nn.sampling import gather_direction_vectors, sample_pixels
from sspe.simulate import SimulatorConfig, simulate_crop
from sspe.voting import voting_pnp

from sspe.experiments.instances import Instances, ObjectModel

__all__ = ["field_rng", "instance_generator", "image_record", "SimulatedField", "simulated_fields", "head_inputs", "evaluate_heads",
           "sampled_field", "evaluate_voting", "method_result"]



def field_rng(seed: int, split: str, ids) -> np.random.Generator:
    """The generator of one test instance's field: seeded by (seed, split, scene, image, gt)."""
    scene, im, gt = (int(v) for v in ids)
    return np.random.default_rng([int(seed), zlib.crc32(split.encode()), scene, im, gt])


def instance_generator(seed: int, split: str, ids) -> torch.Generator:
    """The torch generator of one test instance's pixel draw: seeded by (seed, split, scene, image, gt)."""
    scene, im, gt = (int(v) for v in ids)
    key = zlib.crc32(f"{seed}/{split}/{scene}/{im}/{gt}".encode())
    return torch.Generator().manual_seed(key)


class SimulatedField:
    """One test instance's simulated field on its crop (``mask`` None for an invisible instance).

    Attributes:
        index: the instance's index in its :class:`Instances`.
        mask: (h, w) bool crop of the visible mask, or None.
        vectors: (n, 2, h, w) float32 simulated vectors, or None.
        K_crop: (3, 3) K of the crop (principal point shifted by the box's corner).
        generator_key: (seed, split, ids), seeds the per-instance pixel draw.
    """

    def __init__(self, index, mask, vectors, K_crop, generator_key):
        self.index, self.mask, self.vectors, self.K_crop = index, mask, vectors, K_crop
        self.generator_key = generator_key


def simulated_fields(obj: ObjectModel, inst: Instances, seed: int, sim: SimulatorConfig, indices=None):
    """Yield the :class:`SimulatedField` of each instance (in ``indices`` order, default all)."""
    for i in (range(len(inst)) if indices is None else indices):
        i = int(i)
        ids = inst.ids[i]
        K_crop = inst.K[i].copy()
        mask = inst.masks[i]
        if mask.size == 0 or not mask.any():
            yield SimulatedField(i, None, None, K_crop, (seed, inst.split, ids))
            continue
        x0, y0, x1, y1 = (int(v) for v in inst.boxes[i])
        K_crop[0, 2] -= x0
        K_crop[1, 2] -= y0
        kpts = project_points(obj.kpts_3d, inst.K[i], inst.R[i], inst.t[i])
        vectors, box = simulate_crop(inst.full_mask(i), kpts, field_rng(seed, inst.split, ids), sim)
        if box != (x0, y0, x1, y1):
            raise RuntimeError(f"instance {i}: stored box {(x0, y0, x1, y1)} is not the mask's box {box}")
        yield SimulatedField(i, mask, vectors, K_crop, (seed, inst.split, ids))


def image_record(obj: ObjectModel, inst: Instances, i: int, R_est, t_est) -> dict:
    """Per-image record of :mod:`sspe.results` (errors None when invalid, :func:`sspe.metrics.pose_record`)."""
    scene, im, gt = (int(v) for v in inst.ids[i])
    visib = float(inst.visib_fract[i])
    return {"scene_id": scene, "im_id": im, "gt_id": gt, "visib_fract": visib if math.isfinite(visib) else None,
            **pose_record(obj.points, inst.K[i], R_est, t_est, inst.R[i], inst.t[i], obj.symmetric)}


def method_result(obj: ObjectModel, records: list[dict], seconds: float) -> dict:
    """``{"summary": ..., "per_image": records}`` of one method (:func:`sspe.metrics.method_summary`;
    recalls count invalid images as failures)."""
    summary = method_summary(records, obj.obj_id, obj.diameter, obj.symmetric)
    summary["time_per_image_s"] = seconds / len(records) if records else None
    return {"summary": summary, "per_image": records}


def head_inputs(fields: list[SimulatedField], n: int, m: int) -> torch.Tensor:
    """The pose heads' input for a batch of visible fields: (B, n, m, 4) direction vectors.

    Each instance's m pixels per keypoint come from :func:`sspe.nn.sampling.sample_pixels` with its
    own generator (so they do not depend on the batch), on its crop zero-padded to the batch's size;
    :func:`sspe.nn.sampling.gather_direction_vectors` reads u there with the crop's K.
    """
    H = max(f.mask.shape[0] for f in fields)
    W = max(f.mask.shape[1] for f in fields)
    B = len(fields)
    vectors = torch.zeros(B, n, 2, H, W)
    pixels = torch.zeros(B, n, m, dtype=torch.long)
    for b, f in enumerate(fields):
        h, w = f.mask.shape
        vectors[b, :, :, :h, :w] = torch.from_numpy(f.vectors)
        pad = torch.zeros(1, H, W, dtype=torch.bool)
        pad[0, :h, :w] = torch.from_numpy(f.mask)
        pixels[b] = sample_pixels(pad, n, m, instance_generator(*f.generator_key))[0][0]
    K = torch.from_numpy(np.stack([f.K_crop for f in fields])).float()
    return gather_direction_vectors(vectors, pixels, K)


def evaluate_heads(heads: dict[str, PoseHead], obj: ObjectModel, inst: Instances, seed: int,
                   sim: SimulatorConfig, indices=None, batch_size: int = 32, features: bool = False):
    """Score several heads on the same simulated fields.

    Args:
        heads: {method name: head}; heads with the same m read the same pixels.
        obj, inst: the object and its test instances. seed: the field seed. sim: the simulator.
        indices: instances to use (default all). batch_size: instances per forward.
        features: also return each head's local features.

    Returns:
        {name: method_result dict}, and with ``features`` also {name: [(index, (n, h, D) float32)]}.
    """
    records = {name: [] for name in heads}
    seconds = {name: 0.0 for name in heads}
    feats = {name: [] for name in heads}
    n = len(obj.kpts_3d)

    def flush(batch):
        visible = [f for f in batch if f.mask is not None]
        outs, inputs = {}, {}
        for name, head in heads.items():
            if visible:
                start = time.perf_counter()
                m = head.sampled_vectors
                if m not in inputs:  # the same pixels for every head with this m
                    inputs[m] = head_inputs(visible, n, m)
                with torch.no_grad():
                    out = head(inputs[m])
                seconds[name] += time.perf_counter() - start
                outs[name] = out
        for name in heads:
            j = 0
            for f in batch:
                if f.mask is None:
                    records[name].append(image_record(obj, inst, f.index, None, None))
                    continue
                out = outs[name]
                R = out["R"][j].double().numpy()
                t = out["translation"][j].double().numpy()
                records[name].append(image_record(obj, inst, f.index, R, t))
                if features:
                    feats[name].append((f.index, out["features"][j].float().numpy()))
                j += 1

    batch = []
    for field in simulated_fields(obj, inst, seed, sim, indices):
        batch.append(field)
        if len(batch) == batch_size:
            flush(batch)
            batch = []
    if batch:
        flush(batch)
    results = {name: method_result(obj, records[name], seconds[name]) for name in heads}
    return (results, feats) if features else results


def sampled_field(mask: torch.Tensor, vectors: torch.Tensor, m: int, generator: torch.Generator):
    """The part of a field that a head with m vectors per keypoint reads (the information it sees).

    The pixels are :func:`sspe.nn.sampling.sample_pixels`' draw for the instance (the heads' draw:
    :func:`head_inputs` pads crops only to the right and bottom, which keeps the raster order of the
    mask's pixels, so the same generator picks the same pixels); each keypoint keeps its vectors at
    its own m pixels and zero (no vote) elsewhere.

    Args:
        mask: (h, w) bool crop. vectors: (n, 2, h, w). m: vectors per keypoint.
        generator: the instance's generator (advanced by the draw).

    Returns:
        (mask, vectors): the union of the drawn pixels (h, w) and the sparse (n, 2, h, w) field.
    """
    n, _, h, w = vectors.shape
    pixels = sample_pixels(mask[None], n, m, generator)[0][0]  # (n, m) flat indices
    keep = torch.zeros(n, h * w, dtype=torch.bool)
    keep.scatter_(1, pixels, True)
    sparse = torch.where(keep.view(n, 1, h, w), vectors, torch.zeros_like(vectors))
    return keep.any(0).view(h, w), sparse


def evaluate_voting(obj: ObjectModel, inst: Instances, seed: int, sim: SimulatorConfig, indices=None,
                    sampled_m: int | None = None, **voting_kwargs) -> dict:
    """Score RANSAC voting + PnP (the two-stage PVNet baseline) on the same simulated fields.

    With ``sampled_m`` each keypoint votes only with the m vectors a head with m vectors per
    keypoint reads (:func:`sampled_field`): the information the head sees, used by a robust
    estimator. ``voting_kwargs`` go to :func:`sspe.voting.voting_pnp` (PVNet's defaults otherwise:
    all mask pixels, 128 hypotheses a round, inlier cosine 0.99).
    """
    records, seconds = [], 0.0
    for f in simulated_fields(obj, inst, seed, sim, indices):
        if f.mask is None:
            records.append(image_record(obj, inst, f.index, None, None))
            continue
        start = time.perf_counter()
        mask, vectors = torch.from_numpy(f.mask), torch.from_numpy(f.vectors)
        generator = instance_generator(*f.generator_key)
        if sampled_m is not None:
            mask, vectors = sampled_field(mask, vectors, int(sampled_m), generator)
        R, t, valid = voting_pnp(mask[None], vectors[None], obj.kpts_3d, f.K_crop, generator=generator,
                                 **voting_kwargs)
        seconds += time.perf_counter() - start
        records.append(image_record(obj, inst, f.index, R[0] if valid[0] else None, t[0] if valid[0] else None))
    return method_result(obj, records, seconds)
