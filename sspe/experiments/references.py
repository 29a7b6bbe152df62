"""Two reference rows of Study A that explain the gap between the heads and voting.

* ``"keypoint head"``: the head's pose regressor given perfect keypoints - a :class:`PoseHead` with
  one input per keypoint, [x_n, y_n, 0, 0] of the keypoint's true projection plus N(0, 1 px^2)
  noise, trained on the same pose stream as the variants (same instances, augmentation and
  schedule). It bounds what Phi_g can do once Phi_s and the pooling have located the keypoints.
* ``"voting on the head's vectors"``: RANSAC voting + PnP on exactly the vectors per keypoint a
  head reads (:func:`sspe.experiments.evaluation.sampled_field`; M = ``model.vote_vectors`` of a head
  with a voting layer, else m): the information the head sees, used by a robust estimator.

With the variants and dense voting (``"voting"``) they order the sources of error: locating
keypoints from few noisy unit vectors (heads vs voting on their vectors), regressing a pose from
keypoints (keypoint head vs PnP), and using every pixel (voting on m vectors vs all of them).
Files: ``<out>/study_a/<scale>/<object>/reference_<split>_seed<s>.json``, variant ``"reference"``.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import time

import numpy as np
import torch

from sspe.config import HEADS, Config
from sspe.nn.pose_head import PoseHead

from sspe.experiments.evaluation import (evaluate_voting, image_record, instance_generator, method_result,
                                         simulated_fields)
from sspe.experiments.batch_sampler import make_sampler
from sspe.experiments.head_training import HeadOptions, _Run
from sspe.experiments.instances import keypoint_size_prior

__all__ = ["KEYPOINT_HEAD", "SPARSE_VOTING", "REFERENCE_VARIANT", "keypoint_config", "keypoint_inputs",
           "train_keypoint_head", "evaluate_keypoint_head", "keypoint_head",
           "reference_methods"]

KEYPOINT_HEAD = "keypoint head"
SPARSE_VOTING = "voting on the head's vectors"
REFERENCE_VARIANT = "reference"
NOISE_PX = 1.0


def keypoint_config(config: Config) -> Config:
    """The keypoint head's config: ``config``'s head and training with one single input per keypoint,
    and the ``"pixels"`` head of :data:`sspe.config.HEADS` (one input per keypoint leaves nothing to
    vote from: the reference regresses t from the true keypoints' projections)."""
    model = dataclasses.replace(config.model, m_vectors=1, pairwise=False, aggregator="max", pair_features=False,
                                **HEADS["pixels"]["model"])
    loss = dataclasses.replace(config.loss, lambda_t=0.0, **HEADS["pixels"]["loss"])
    return dataclasses.replace(config, variant=KEYPOINT_HEAD, model=model, loss=loss)


def keypoint_inputs(R: torch.Tensor, t: torch.Tensor, kpts_3d: torch.Tensor, noise: torch.Tensor,
                    generator: torch.Generator) -> torch.Tensor:
    """(B, n, 1, 4) inputs [x_n, y_n, 0, 0]: the keypoints' projections in normalised coordinates + noise.

    Args:
        R: (B, 3, 3), t: (B, 3) mm, poses. kpts_3d: (n, 3) mm. noise: (B, 2) standard deviation in
            normalised units (1 px / (fx, fy)). generator: draws the noise.
    """
    X = kpts_3d[None] @ R.transpose(1, 2) + t[:, None]  # (B, n, 3) camera frame
    xy = X[..., :2] / X[..., 2:3]  # x_n = X / Z
    xy = xy + noise[:, None, :] * torch.randn(xy.shape, generator=generator, dtype=xy.dtype)
    return torch.cat([xy, torch.zeros_like(xy)], dim=-1)[:, :, None, :]


def train_keypoint_head(config: Config, options: HeadOptions, obj, instances, sim, seed: int):
    """Train the keypoint head on the pose stream of ``config``'s sampler; returns (head, stats)."""
    kp_config = keypoint_config(config)
    sampler = make_sampler(obj, instances, config, options, sim, seed)
    run = _Run(kp_config, options, seed, keypoint_size_prior(obj.kpts_3d, instances))
    generator = torch.Generator().manual_seed(int(seed) * 104729 + 3)
    kpts_3d = torch.from_numpy(obj.kpts_3d).float()
    focal = torch.from_numpy(np.stack([instances.K[:, 0, 0], instances.K[:, 1, 1]], 1).mean(0)).float()
    sampling = 0.0
    for step in range(options.steps):
        start = time.perf_counter()
        batch = sampler.batch(options.batch_size)
        B = len(batch["R"])
        u = keypoint_inputs(batch["R"], batch["t"], kpts_3d, (NOISE_PX / focal).expand(B, 2), generator)
        sampling += time.perf_counter() - start
        run.step(step, {**batch, "u": u, "valid": torch.ones(B, dtype=torch.bool)}, kpts_3d)
    return run.head.eval(), run.stats(sampling, 1)


def evaluate_keypoint_head(head: PoseHead, obj, inst, seed: int, sim, indices) -> dict:
    """Score the keypoint head on the test instances (noise drawn per instance; invisible ones fail)."""
    records, seconds = [], 0.0
    kpts_3d = torch.from_numpy(obj.kpts_3d).float()
    for f in simulated_fields(obj, inst, seed, sim, indices):
        if f.mask is None:
            records.append(image_record(obj, inst, f.index, None, None))
            continue
        start = time.perf_counter()
        i = f.index
        R, t = torch.from_numpy(inst.R[i][None]).float(), torch.from_numpy(inst.t[i][None]).float()
        noise = torch.tensor([[NOISE_PX / inst.K[i][0, 0], NOISE_PX / inst.K[i][1, 1]]], dtype=torch.float32)
        u = keypoint_inputs(R, t, kpts_3d, noise, instance_generator(*f.generator_key))
        with torch.no_grad():
            out = head(u)
        seconds += time.perf_counter() - start
        records.append(image_record(obj, inst, i, out["R"][0].double().numpy(), out["translation"][0].double().numpy()))
    return method_result(obj, records, seconds)


def keypoint_head(ctx, config: Config, options: HeadOptions, data, seed: int):
    """The trained keypoint head of ``config``'s stream: from the head cache, or trained and cached."""
    kp_config = keypoint_config(config)
    path = ctx.head_path(kp_config, options, data, seed)
    try:
        saved = torch.load(path, weights_only=True)
        head = PoseHead.from_config(kp_config.model)
        head.load_state_dict(saved["state_dict"])
        return head.eval(), json.loads(saved["stats"])
    except (OSError, RuntimeError, KeyError, ValueError, EOFError, pickle.UnpicklingError):
        pass  # absent, unreadable or stale: train
    head, stats = train_keypoint_head(config, options, data.model, data.train, ctx.scale.simulator, seed)
    ctx.save_head(path, head, kp_config, options, stats)
    return head, stats


def reference_methods(ctx, config: Config, options: HeadOptions, data, split: str, seed: int) -> tuple[dict, dict]:
    """``({method: result}, keypoint-head stats)`` of the two reference rows on one split."""
    inst = data.tests[split]
    indices = ctx.test_indices(inst)
    head, stats = keypoint_head(ctx, config, options, data, seed)
    methods = {KEYPOINT_HEAD: evaluate_keypoint_head(head, data.model, inst, seed, ctx.scale.simulator, indices),
               SPARSE_VOTING: evaluate_voting(data.model, inst, seed, ctx.scale.simulator, indices,
                                              sampled_m=config.model.sampled_vectors)}
    return methods, stats
