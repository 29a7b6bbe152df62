"""Training a pose head alone on simulated direction vectors (Studies A and D; Section 2, Eqs. 1-7).

Only the pose estimator of a variant is trained: :class:`sspe.nn.pose_head.PoseHead` built from the
variant's :class:`sspe.config.Config`, with the pose loss L_p (Eq. 6) and, for SSPE-ours, the triplet
term L_t (Eq. 2), weighted by the config's lambdas through :func:`sspe.losses.total_loss` (L_s and L_k
belong to the correspondence network, which is not trained here). Adam with the config's learning
rate and step schedule (the paper: /10 after 50, 75 and 90 % of the steps).

A training sample is one training instance of the object (its real rendered mask and pose), redrawn
every time it is used:

1. pose augmentation (``HeadOptions.pose_augment``): an in-plane rotation (``augment.rotate_deg``)
   and a zoom (``augment.scale_range``) about the object's projected centre, applied to mask and
   pose by :func:`sspe.data.augment.warp_sample` (``pose_update`` "exact": the camera-rotation
   homography; "pnp": a 2D similarity and PnP, as the authors' code) on a window around the object.
   The shift of ``augment`` is not used: the training poses already cover the image;
2. random erasing with probability ``augment.erase_prob`` of a fraction ``augment.erase_fraction`` of
   the object's box (the variant's: 10-30 % for SSPE-m, 30-90 % otherwise), by
   :func:`sspe.data.augment.random_erase`; erased pixels leave the mask;
3. m pixels per keypoint drawn from the remaining mask with the rule of
   :func:`sspe.nn.sampling.sample_pixels` (the end-to-end model's: a uniform subset without
   replacement, with replacement below m pixels, none for an empty mask, which is left out of the
   loss), by :func:`sample_indices` in numpy (10x cheaper than the torch call per sample);
4. their vectors simulated there by :func:`sspe.simulate.simulate_at`, and u = [x_n, y_n, dx, dy]
   built as :func:`sspe.nn.sampling.gather_direction_vectors` does (normalised camera coordinates).

:class:`TrainingSampler` draws these samples one at a time in numpy (the reference path,
``HeadOptions.sampler = "numpy"``, and the only one for ``pose_update="pnp"``);
:class:`sspe.experiments.batch_sampler.BatchedSampler`, the default, draws a whole batch at once in
torch with the same distribution (:func:`sspe.experiments.batch_sampler.make_sampler` picks one).

Each head's ``size_prior_mm`` (k of the ``"size"`` translation) is set from the object's training
instances (:func:`sspe.experiments.instances.size_prior_of`). The training statistics hold a
learning curve (the loss terms over 20 windows) and, for SSPE-ours, the norms of the gradients of lambda_p L_p and lambda_t L_t on Phi_s
at 11 steps: the balance of the two terms of Eq. (7).

Random streams: a generator seeded by (seed, object) draws instances and steps 1-4; each head has its
own torch generator for the random triplets; ``torch.manual_seed(seed)`` initialises it. All variants
at one seed thus see the same sequence of instances, erasures (erasing consumes the same draws
whatever the fraction) and noise: paired comparisons. :func:`train_heads` trains the heads of one
stream together on shared batches (the simulation is then paid once), with results identical to
training each alone.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from sspe.config import Config
from sspe.data.augment import random_erase, warp_sample
from sspe.geometry import project_points
from sspe.losses import total_loss
from sspe.nn.pose_head import PoseHead
from sspe.schedule import lr_factor
from sspe.simulate import SimulatorConfig, mask_box, simulate_at

from sspe.experiments.instances import Instances, ObjectModel, size_prior_of

__all__ = ["HeadOptions", "build_head", "sample_indices", "erase_object", "direction_vectors",
           "TrainingSampler", "sampler_key", "train_heads", "train_head"]

POSE_UPDATES = ("exact", "pnp")
FEW_PIXELS = ("resample", "zero_pose")
SAMPLERS = ("batched", "numpy")


@dataclass(frozen=True)
class HeadOptions:
    """Head-training choices that are not part of :class:`sspe.config.Config`.

    Attributes:
        steps: optimiser steps.
        batch_size: training samples per step.
        pose_augment: rotate and zoom masks and poses (see the module docstring).
        pose_update: ``"exact"`` (default) or ``"pnp"`` (the authors' code re-derives the pose by PnP).
        few_pixels: masks with fewer than m pixels: ``"resample"`` (the library: sample with
            replacement) or ``"zero_pose"`` (the authors' code: a zero pose, R = 0 and t = 0, enters
            the pose loss - a defect, offered only to measure it).
        sampler: ``"batched"`` (default: :class:`sspe.experiments.batch_sampler.BatchedSampler`, a
            batch at a time in torch; with ``pose_update`` "pnp" the numpy sampler is used anyway)
            or ``"numpy"`` (:class:`TrainingSampler`, one sample at a time: the reference).
    """

    steps: int = 100
    batch_size: int = 32
    pose_augment: bool = True
    pose_update: str = "exact"
    few_pixels: str = "resample"
    sampler: str = "batched"

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"expected {name} a positive int, got {value!r}")
        if self.pose_update not in POSE_UPDATES:
            raise ValueError(f"expected pose_update in {POSE_UPDATES}, got {self.pose_update!r}")
        if self.few_pixels not in FEW_PIXELS:
            raise ValueError(f"expected few_pixels in {FEW_PIXELS}, got {self.few_pixels!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"expected sampler in {SAMPLERS}, got {self.sampler!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def build_head(config: Config) -> PoseHead:
    """The pose head of a config (the same module :func:`sspe.nn.build_model` puts on PVNet)."""
    if not config.model.pose_head:
        raise ValueError(f"variant {config.variant!r} has no pose head (model.pose_head is False)")
    return PoseHead.from_config(config.model)


def sample_indices(count: int, n: int, m: int, rng: np.random.Generator) -> np.ndarray:
    """(n, m) indices into ``count`` pixels: per row a uniform subset if count >= m, else with replacement.

    The rule of :func:`sspe.nn.sampling.sample_pixels`. Subsets come from rejection of rows with a
    repeated index when ``count`` is large (cheap: O(n m)), else from the m smallest of ``count``
    uniform keys per row.
    """
    if count < 1 or n < 1 or m < 1:
        raise ValueError(f"expected count, n and m >= 1, got {count}, {n}, {m}")
    if count < m:
        return rng.integers(count, size=(n, m))
    if count < 4 * m * m:  # rejection would be slow: smallest keys
        return np.argpartition(rng.random((n, count)), m - 1, axis=1)[:, :m]
    idx = rng.integers(count, size=(n, m))
    while True:
        s = np.sort(idx, axis=1)
        repeated = (s[:, 1:] == s[:, :-1]).any(axis=1)
        if not repeated.any():
            return idx
        idx[repeated] = rng.integers(count, size=(int(repeated.sum()), m))


def erase_object(mask: np.ndarray, rng: np.random.Generator, fraction: tuple):
    """Step 2: random erasing of a rectangle of ``fraction`` of the mask's box (Zhong et al.).

    :func:`sspe.data.augment.random_erase` on the mask alone (a blank image; one-colour fill, which
    draws the fewest numbers). Returns the new mask and the erased rectangle (x0, y0, x1, y1) or None.
    """
    _, out, rect = random_erase(np.zeros((*mask.shape, 3), np.uint8), mask, rng, fraction, fill="colour")
    return out, rect


def direction_vectors(crop: np.ndarray, box: tuple, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                      kpts_3d: np.ndarray, m: int, rng: np.random.Generator, sim: SimulatorConfig):
    """Steps 3 and 4: m simulated direction vectors per keypoint from one (erased) mask crop.

    Args:
        crop: (h, w) bool mask on the box ``(x0, y0, x1, y1)`` of the full image.
        K, R, t: the full image's camera and the pose (mm).
        kpts_3d: (n, 3) keypoints, mm. m: vectors per keypoint.
        rng: draws the pixels (:func:`sample_indices`), then the simulation (:func:`simulate_at`).
        sim: the simulator's parameters.

    Returns:
        (u, count): u (n, m, 4) float32 [x_n, y_n, dx, dy] as
        :func:`sspe.nn.sampling.gather_direction_vectors` builds it (zeros for an empty mask), and
        the number of mask pixels.
    """
    n = len(kpts_3d)
    u = np.zeros((n, m, 4), np.float32)
    count = int(crop.sum())
    if count == 0:
        return u, 0
    flat = np.flatnonzero(crop)[sample_indices(count, n, m, rng)]  # (n, m) indices into the crop
    ys, xs = np.divmod(flat, crop.shape[1])
    kpts = project_points(kpts_3d, K, R, t) - np.array(box[:2], np.float64)  # in crop pixels
    u[..., 0] = (xs + box[0] - K[0, 2]) / K[0, 0]  # normalised camera coordinates of the pixel centre
    u[..., 1] = (ys + box[1] - K[1, 2]) / K[1, 1]
    u[..., 2:] = simulate_at(crop, kpts, xs, ys, rng, sim)  # (n, m, 2)
    return u, count


class TrainingSampler:
    """Draws training batches of direction vectors for one object (steps 1-4 of the module docstring).

    Args:
        obj: the object (keypoints).
        instances: its training instances (instances with empty masks are skipped).
        config: the variant's config (``model.m_vectors``, ``augment``).
        options: head-training options.
        sim: the simulator's parameters.
        seed: seed of the numpy and torch generators.
    """

    def __init__(self, obj: ObjectModel, instances: Instances, config: Config, options: HeadOptions,
                 sim: SimulatorConfig, seed: int) -> None:
        self.obj, self.inst, self.config, self.options, self.sim = obj, instances, config, options, sim
        self.usable = instances.nonempty()
        if len(self.usable) == 0:
            raise ValueError(f"no training instance of object {obj.name} has a visible pixel")
        self.rng = np.random.default_rng([int(seed), obj.obj_id])
        self.n, self.m = len(obj.kpts_3d), config.model.sampled_vectors

    def augment_pose(self, crop: np.ndarray, box: tuple, K: np.ndarray, R: np.ndarray, t: np.ndarray):
        """Step 1: rotate and zoom one instance about its projected centre, on a window around it.

        Returns:
            (crop, box, R, t): the warped mask on its new box (full-image pixels) and the new pose;
            K is unchanged (``warp_sample``'s depth mode and PnP mode keep it).
        """
        aug, rng = self.config.augment, self.rng
        rotate = rng.uniform(*aug.rotate_deg)
        scale = rng.uniform(*aug.scale_range)
        c_m = 0.5 * (self.obj.kpts_3d.min(axis=0) + self.obj.kpts_3d.max(axis=0))
        c_px = project_points(c_m[None], K, R, t)[0]  # the centre warp_sample turns and zooms about
        x0, y0, x1, y1 = box
        corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], np.float64)
        radius = np.linalg.norm(corners - c_px, axis=1).max()
        half = int(math.ceil(radius * max(scale, 1.0))) + 2
        wx0, wy0 = int(round(c_px[0])) - half, int(round(c_px[1])) - half
        window = np.zeros((2 * half + 1, 2 * half + 1), bool)
        window[y0 - wy0:y1 - wy0, x0 - wx0:x1 - wx0] = crop
        K_w = K.copy()
        K_w[0, 2] -= wx0
        K_w[1, 2] -= wy0
        sample = {"image": np.zeros((*window.shape, 3), np.uint8), "mask": window, "K": K_w, "R": R, "t": t,
                  "kpts_3d": self.obj.kpts_3d}
        out = warp_sample(sample, rotate_deg=rotate, scale=scale, pose_update=self.options.pose_update)
        new_box = mask_box(out["mask"])
        if new_box is None:
            return crop, box, R, t
        a0, b0, a1, b1 = new_box
        return (out["mask"][b0:b1, a0:a1], (a0 + wx0, b0 + wy0, a1 + wx0, b1 + wy0), out["R"], out["t"])

    def sample(self):
        """One training sample: (u (n, m, 4) float32, R (3, 3), t (3,) mm, valid, few)."""
        rng, m = self.rng, self.m
        i = int(self.usable[rng.integers(len(self.usable))])
        crop, box = self.inst.masks[i], tuple(int(v) for v in self.inst.boxes[i])
        K, R, t = self.inst.K[i], self.inst.R[i], self.inst.t[i]
        if self.options.pose_augment:
            crop, box, R, t = self.augment_pose(crop, box, K, R, t)
        aug = self.config.augment
        if rng.random() < aug.erase_prob:
            crop, _ = erase_object(crop, rng, aug.erase_fraction)
        u, count = direction_vectors(crop, box, K, R, t, self.obj.kpts_3d, m, rng, self.sim)
        return u, R, t, count > 0, count < m

    def batch(self, size: int) -> dict:
        """``size`` samples: ``u`` (B, n, m, 4), ``R`` (B, 3, 3), ``t`` (B, 3), ``valid``, ``few`` (B,)."""
        items = [self.sample() for _ in range(size)]
        return {"u": torch.from_numpy(np.stack([x[0] for x in items])),
                "R": torch.from_numpy(np.stack([x[1] for x in items])).float(),
                "t": torch.from_numpy(np.stack([x[2] for x in items])).float(),
                "valid": torch.tensor([x[3] for x in items]), "few": torch.tensor([x[4] for x in items])}


def sampler_key(config: Config, options: HeadOptions) -> tuple:
    """What determines a head's stream of training samples: heads with equal keys share batches."""
    return (repr(config.augment), config.model.sampled_vectors, config.model.n_keypoints, options.steps,
            options.batch_size, options.pose_augment, options.pose_update, options.sampler)


class _Run:
    """One head being trained: its model, optimiser, loss config and statistics."""

    def __init__(self, config: Config, options: HeadOptions, seed: int, size_prior_mm: float,
                 kpts_3d: np.ndarray | None = None) -> None:
        self.config, self.options = config, options
        torch.manual_seed(int(seed))
        self.head = build_head(config).train()
        self.head.size_prior_mm.fill_(size_prior_mm)  # k of the "size" translation, this object's
        if self.head.translation == "keypoints":  # the object's 3D keypoints, for the translation solve
            if kpts_3d is None:
                raise ValueError("translation='keypoints' needs the object's kpts_3d")
            self.head.keypoints_mm.copy_(torch.as_tensor(np.asarray(kpts_3d), dtype=torch.float32))
        self.size_prior_mm = size_prior_mm
        self.optimiser = torch.optim.Adam(self.head.parameters(), lr=config.train.lr)
        self.loss_cfg = dataclasses.replace(config.loss, lambda_s=0.0, lambda_k=0.0)
        self.generator = torch.Generator().manual_seed(int(seed) * 7919 + 17)  # random triplet mining
        self.sums: dict[str, float] = {}
        self.seconds = 0.0
        self.few = 0
        self.curve: list[dict] = []  # loss terms averaged over windows of steps // CURVE_POINTS steps
        self._window: dict[str, float] = {}
        self.gradients: list[dict] = []  # the weighted terms' gradient norms on Phi_s (two-term losses)

    def step(self, step: int, batch: dict, kpts_3d: torch.Tensor) -> dict:
        start = time.perf_counter()
        tc, steps = self.config.train, self.options.steps
        for group in self.optimiser.param_groups:
            group["lr"] = tc.lr * lr_factor(step, steps, tc.lr_milestones, tc.lr_gamma)  # no warm-up for the heads
        out = self.head(batch["u"])
        valid = batch["valid"]
        if self.options.few_pixels == "zero_pose":  # the authors' code: a zero pose still enters the loss
            zero = batch["few"]
            out = dict(out, R=torch.where(zero[:, None, None], torch.zeros_like(out["R"]), out["R"]),
                       translation=torch.where(zero[:, None], torch.zeros_like(out["translation"]),
                                               out["translation"]))
            valid = torch.ones_like(valid)
        self.few += int(batch["few"].sum())
        targets = {"R": batch["R"], "t": batch["t"], "kpts_3d": kpts_3d}
        outputs = dict(out, valid=valid)
        if self.loss_cfg.lambda_p > 0 and self.loss_cfg.lambda_t > 0 and step in _probe_steps(steps):
            self.gradients.append({"step": step, **self._gradient_norms(outputs, targets)})
        loss, terms = total_loss(outputs, targets, self.loss_cfg, generator=self.generator)
        if not torch.isfinite(loss):
            bad = [k for k, v in terms.items() if not torch.isfinite(v)]
            raise FloatingPointError(f"non-finite loss term(s) {bad} at step {step} of {self.config.variant}")
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        if step >= steps - max(1, steps // 10):
            for k, v in terms.items():
                self.sums[k] = self.sums.get(k, 0.0) + float(v)
        window = max(1, steps // CURVE_POINTS)
        for k, v in terms.items():
            self._window[k] = self._window.get(k, 0.0) + float(v)
        if (step + 1) % window == 0 or step == steps - 1:
            count = (step % window) + 1
            self.curve.append({"step": step + 1, **{k: v / count for k, v in self._window.items()}})
            self._window = {}
        self.seconds += time.perf_counter() - start
        return terms

    def _gradient_norms(self, outputs: dict, targets: dict) -> dict:
        """|d(lambda_p L_p)/d theta_s| and |d(lambda_t L_t)/d theta_s| on Phi_s's parameters (the
        balance of Eq. 7's pose and triplet terms), without touching the training's gradients or
        its random triplet stream."""
        params = [q for q in self.head.phi_s.parameters()]
        out = {}
        for name, cfg in (("pose", dataclasses.replace(self.loss_cfg, lambda_t=0.0)),
                          ("triplet", dataclasses.replace(self.loss_cfg, lambda_p=0.0))):
            generator = torch.Generator().set_state(self.generator.get_state())
            loss, _ = total_loss(outputs, targets, cfg, generator=generator)
            grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            out[name] = float(torch.sqrt(sum((g.square().sum() for g in grads if g is not None),
                                              torch.tensor(0.0))))
        return out

    def stats(self, sampling_s: float, n_shared: int) -> dict:
        steps, tail = self.options.steps, max(1, self.options.steps // 10)
        samples = steps * self.options.batch_size
        seconds = self.seconds + sampling_s / n_shared  # its own compute and its share of the batches
        return {"steps": steps, "samples": samples, "seconds": round(seconds, 3),
                "samples_per_s": round(samples / max(seconds, 1e-9), 1),
                "few_pixel_fraction": self.few / samples,
                "final_loss": {k: v / tail for k, v in self.sums.items()},
                "torch_threads": torch.get_num_threads(), "heads_sharing_batches": n_shared,
                "size_prior_mm": self.size_prior_mm, "curve": self.curve,
                "gradient_norms_phi_s": self.gradients}


#: Points of the recorded learning curve (``stats["curve"]``).
CURVE_POINTS = 20


def _probe_steps(steps: int) -> set:
    """The 11 steps (0, 10 %, ..., the last) at which the terms' gradient norms are recorded."""
    return {min(steps - 1, round(f * steps / 10)) for f in range(11)}


def train_heads(specs: list[tuple[Config, HeadOptions]], obj: ObjectModel, instances: Instances,
                sim: SimulatorConfig, seed: int, progress: bool = False, position: int = 0,
                desc: str | None = None) -> list[tuple[PoseHead, dict]]:
    """Train several pose heads; heads whose sample streams are equal (:func:`sampler_key`) share batches.

    Each head is exactly what :func:`train_head` would give alone (its own initialisation, optimiser
    and triplet generator; the batches do not depend on the heads), but a batch is simulated once for
    all the heads that use it - e.g. SSPE-r, -rp, -lc and -ours at one seed.

    Args:
        specs: (config, options) per head: the variant's config (model, loss weights and options,
            augment, lr schedule) and the head-training options.
        obj: the object. instances: its training instances.
        sim: the simulator's parameters.
        seed: seed of the heads' initialisation and of every draw.
        progress: show a tqdm bar per group of heads (loss and samples/s); position: its line.
        desc: the bars' label.

    Returns:
        [(head in eval mode, stats)] in the order of ``specs``; stats is a JSON-able dict with
        ``steps``, ``samples``, ``seconds`` (own compute plus a share of the simulation),
        ``samples_per_s``, ``few_pixel_fraction`` (samples whose mask had fewer than m pixels),
        ``final_loss`` (mean of each term over the last 10 % of the steps), ``heads_sharing_batches``.
    """
    from sspe.experiments.batch_sampler import make_sampler  # it imports this module

    groups: dict[tuple, list[int]] = {}
    for i, (config, options) in enumerate(specs):
        if not isinstance(config, Config) or not isinstance(options, HeadOptions):
            raise ValueError(f"expected specs of (Config, HeadOptions), got ({type(config).__name__}, "
                             f"{type(options).__name__}) at {i}")
        groups.setdefault(sampler_key(config, options), []).append(i)
    results: list = [None] * len(specs)
    kpts_3d = torch.from_numpy(obj.kpts_3d).float()
    priors: dict[str, float] = {}  # k per anchor

    def prior(config: Config) -> float:
        anchor = config.model.anchor
        if anchor not in priors:
            priors[anchor] = size_prior_of(instances, anchor, obj.kpts_3d)
        return priors[anchor]

    for members in groups.values():
        config, options = specs[members[0]]
        sampler = make_sampler(obj, instances, config, options, sim, seed)
        runs = [_Run(*specs[i], seed, prior(specs[i][0]), obj.kpts_3d) for i in members]
        bar = None
        if progress:
            from tqdm.auto import tqdm

            names = ",".join(r.config.variant for r in runs)
            bar = tqdm(total=options.steps, desc=desc or names, position=position, leave=False, unit="step",
                       dynamic_ncols=True)
        sampling = 0.0
        start = time.perf_counter()
        for step in range(options.steps):
            t0 = time.perf_counter()
            batch = sampler.batch(options.batch_size)
            sampling += time.perf_counter() - t0
            terms = [r.step(step, batch, kpts_3d) for r in runs]
            if bar is not None:
                rate = (step + 1) * options.batch_size * len(runs) / max(time.perf_counter() - start, 1e-9)
                bar.set_postfix({"pose": f"{float(terms[-1]['pose']):.4f}", "samples/s": f"{rate:.0f}"},
                                refresh=False)
                bar.update(1)
        if bar is not None:
            bar.close()
        for i, r in zip(members, runs):
            results[i] = (r.head.eval(), r.stats(sampling, len(runs)))
    return results


def train_head(config: Config, options: HeadOptions, obj: ObjectModel, instances: Instances,
               sim: SimulatorConfig, seed: int, progress: bool = False, position: int = 0,
               desc: str | None = None) -> tuple[PoseHead, dict]:
    """Train one pose head on simulated fields of ``obj``'s training instances (see :func:`train_heads`).

    Returns:
        (head in eval mode, stats dict).
    """
    return train_heads([(config, options)], obj, instances, sim, seed, progress, position, desc)[0]
