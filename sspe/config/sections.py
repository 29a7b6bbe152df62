"""The four sections of a :class:`sspe.config.Config`, mirroring the paper: the model (Section 2),
the loss (Eq. 7), the augmentation and the training schedule (Section 3.1). Each validates its
fields when made; the defaults are the paper's values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["MAX_SEED", "ModelConfig", "LossConfig", "AugmentConfig", "TrainConfig"]

#: Largest ``train.seed`` (and ``--seed`` of every command): numpy's legacy ``np.random.seed`` takes 32 bits.
MAX_SEED = 2**32 - 1


def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"expected {name} in {choices}, got {value!r}")


def _check_range(name: str, value: Any, low: float, high: float) -> None:
    if not (isinstance(value, tuple) and len(value) == 2 and low <= value[0] <= value[1] <= high):
        raise ValueError(f"expected {name} a (min, max) tuple within [{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class ModelConfig:
    """The network: PVNet correspondence estimator plus the SSPE pose head (Section 2).

    Attributes:
        n_keypoints: n, 3D keypoints per object (bbox centre + 8 farthest points).
        m_vectors: m, direction vectors sampled per keypoint (Section 3.1: 200). Even for pairs.
        in_channels: image channels (3: RGB).
        base_channels: ResNet-18 width; 64 is the standard ResNet-18 (64-128-256-512 channels) and
            the decoder widths scale with it (clean-pvnet's 256/128/64/32/32 at 64).
        pose_head: False for the two-stage PVNet baseline (no pose estimator at all).
        pairwise: feed pairs [u_ik, u_il] to Phi_s (Eq. 1) instead of single vectors u_ik.
        aggregator: Lambda of Eq. (4), ``"max"`` (SSPE) or ``"mean"`` (ours).
        local_widths: Phi_s layer widths after the 4 (single) or 8 (pairs) inputs; SSPE's
            1x1-conv MLP is 4 -> 128 -> 128 -> 128, so D = local_widths[-1].
        global_widths: hidden widths of Phi_g; its input is the n*D concatenated group features
            (SSPE: 8 * 128 = 1024 -> 512 -> 256 -> 7) and its output is 4 (q) + 3 (t).
        translation: how Phi_g's 3 translation outputs map to t in mm: ``"size"`` (centre from
            the pixels' centroid, depth from their apparent size, the default), ``"centre_logdepth"``
            (object origin in normalised camera coordinates and log-depth about depth_ref_mm) or
            ``"direct"`` (t = depth_ref_mm * output), or ``"keypoints"`` (no translation output: t
            solved from the rotation and the voted keypoints, beyond the paper). See :mod:`sspe.nn.pose_head`.
        depth_ref_mm: reference depth in mm of ``"centre_logdepth"`` and ``"direct"`` (LINEMOD
            objects lie 0.6-1.2 m from the camera).
        input_norm: ``"centroid"`` (pixel coordinates relative to the sampled pixels' centroid in
            units of their RMS radius, the default) or ``"none"`` (the paper's raw [x, y, dx, dy]).
        rotation: ``"6d"`` (Zhou et al.'s continuous representation, the default) or ``"quaternion"``
            (the paper's).
        rotation_frame: ``"allocentric"`` (relative to the viewing ray of the predicted translation,
            the default) or ``"camera"`` (the rotation itself).
        pair_features: feed each pair's line intersection and ``|sin|`` of its angle to Phi_s (beyond
            the paper; pairs only).
        anchor: the frame of the head's inputs and of its ``"size"`` translation: ``"pixels"`` (the
            sampled pixels' centroid and RMS radius, the default) or ``"keypoints"`` (those of the
            keypoints that a differentiable voting layer finds from the vectors; beyond the paper).
        keypoint_inputs: also feed the voted keypoints to Phi_g (beyond the paper).
        vote_vectors: M, vectors per keypoint sampled for the voting layer (0: m, the default); Phi_s
            reads the first m of them (M >= m; only with a keypoint mode above; beyond the paper).
            The vote's cost grows as M^2 and Phi_s' does not grow at all, so a CPU budget's small m
            can locate the keypoints from more vectors.
        size_prior_mm: k of the ``"size"`` translation, mm (z = k / s for pixels of RMS radius s); the
            trainers replace it by the training split's estimate, stored with the weights.
        sample_train: mask the m pixels are sampled from while training, ``"gt"`` (paper's
            reading, default) or ``"pred"`` (the authors' code).
        sample_test: mask sampled from at test time, ``"pred"`` (default) or ``"gt"`` (oracle).
        pretrained: optional local path to torchvision-format ResNet-18 weights; None trains from
            scratch (ImageNet weights cannot be downloaded here).
    """

    n_keypoints: int = 9
    m_vectors: int = 200
    in_channels: int = 3
    base_channels: int = 64
    pose_head: bool = True
    pairwise: bool = True
    aggregator: str = "mean"
    local_widths: tuple = (128, 128, 128)
    global_widths: tuple = (512, 256)
    translation: str = "size"
    depth_ref_mm: float = 1000.0
    input_norm: str = "centroid"
    rotation: str = "6d"
    rotation_frame: str = "allocentric"
    pair_features: bool = False
    anchor: str = "pixels"
    keypoint_inputs: bool = False
    vote_vectors: int = 0
    size_prior_mm: float = 50.0
    sample_train: str = "gt"
    sample_test: str = "pred"
    pretrained: str | None = None

    def __post_init__(self) -> None:
        for name in ("n_keypoints", "m_vectors", "in_channels"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"expected model.{name} a positive int, got {getattr(self, name)!r}")
        if not (isinstance(self.base_channels, int) and self.base_channels >= 2
                and self.base_channels % 2 == 0):
            raise ValueError(f"expected model.base_channels an even int >= 2, got {self.base_channels!r}")
        if self.pairwise and self.m_vectors % 2:
            raise ValueError(f"expected an even model.m_vectors for pairs, got {self.m_vectors}")
        _check_choice("model.aggregator", self.aggregator, ("max", "mean"))
        _check_choice("model.translation", self.translation, ("size", "centre_logdepth", "direct", "keypoints"))
        _check_choice("model.input_norm", self.input_norm, ("centroid", "none"))
        _check_choice("model.rotation", self.rotation, ("6d", "quaternion"))
        _check_choice("model.rotation_frame", self.rotation_frame, ("allocentric", "camera"))
        if not isinstance(self.pair_features, bool):
            raise ValueError(f"expected model.pair_features a bool, got {self.pair_features!r}")
        if self.pair_features and not self.pairwise:
            raise ValueError("expected model.pair_features False for single vectors (it needs pairs)")
        _check_choice("model.anchor", self.anchor, ("pixels", "keypoints"))
        if not isinstance(self.keypoint_inputs, bool):
            raise ValueError(f"expected model.keypoint_inputs a bool, got {self.keypoint_inputs!r}")
        if ((self.anchor == "keypoints" or self.keypoint_inputs or self.translation == "keypoints")
                and self.input_norm != "centroid"):
            raise ValueError("expected model.input_norm 'centroid' with model.anchor 'keypoints', "
                             "model.keypoint_inputs or model.translation 'keypoints' (the voting layer "
                             "reads the centroid frame)")
        if not (isinstance(self.vote_vectors, int) and (self.vote_vectors == 0 or self.vote_vectors >= self.m_vectors)):
            raise ValueError(f"expected model.vote_vectors 0 or an int >= model.m_vectors = {self.m_vectors}, "
                             f"got {self.vote_vectors!r}")
        if self.vote_vectors and not self.votes:
            raise ValueError("expected model.vote_vectors 0 without a voting layer (model.anchor 'keypoints', "
                             "model.keypoint_inputs or model.translation 'keypoints')")
        _check_choice("model.sample_train", self.sample_train, ("gt", "pred"))
        _check_choice("model.sample_test", self.sample_test, ("gt", "pred"))
        for name in ("local_widths", "global_widths"):
            widths = getattr(self, name)
            if not (isinstance(widths, tuple) and len(widths) >= 1
                    and all(isinstance(w, int) and w >= 1 for w in widths)):
                raise ValueError(f"expected model.{name} a non-empty tuple of positive ints, got {widths!r}")
        for name in ("depth_ref_mm", "size_prior_mm"):
            if not (isinstance(getattr(self, name), (int, float)) and getattr(self, name) > 0):
                raise ValueError(f"expected model.{name} > 0, got {getattr(self, name)!r}")

    @property
    def votes(self) -> bool:
        """Whether the head has the voting layer (a keypoint anchor, keypoint inputs or translation)."""
        return self.anchor == "keypoints" or self.keypoint_inputs or self.translation == "keypoints"

    @property
    def sampled_vectors(self) -> int:
        """The number of vectors sampled per keypoint, M = vote_vectors when set, else m."""
        return self.vote_vectors or self.m_vectors


@dataclass(frozen=True)
class LossConfig:
    """Weights and options of the loss, Eq. (7): L = ls Ls + lk Lk + lp Lp + lt Lt.

    Attributes:
        lambda_s: weight of the cross-entropy segmentation loss.
        lambda_k: weight of the vector-field regression loss.
        lambda_p: weight of the pose loss, Eq. (6); 0 turns the pose estimator's loss off.
        lambda_t: weight of the triplet regularisation, Eq. (2); 0 in variants without it.
        margin: alpha of Eq. (2).
        mining: ``"random"`` (default, the authors' code: one random positive and negative per
            anchor) or ``"hardest"`` (batch-hard, another reading of the paper's "online"; with
            outlier pairs it collapses the features, the triplet study of
            :mod:`sspe.experiments.head_design`).
        vector_loss: ``"l1"`` (paper) or ``"smooth_l1"`` (the authors' and clean-pvnet's code).
        pose_points: points of Eq. (6): ``"keypoints"`` (the n 3D keypoints, paper) or ``"cube"``
            (8 unit-cube corners, the authors' code).
        pose_unit_mm: length unit of the pose loss in mm: 1 (mm, default) or e.g. 1000 (metres, the
            unit of the poses in clean-pvnet and its fork); it sets lambda_p L_p against the other
            terms (see :func:`sspe.losses.pose_loss`).
        pose_split: Eq. (6) split in two (beyond the paper): L_p(R_hat, t) + L_p(sg(R_hat), t_hat), with t
            the true translation and sg no gradient, so that the rotation learns from its own error and
            not from the translation's. Meant for ``model.translation = "keypoints"``, whose t is solved
            from R_hat: there a poor early t swamps the rotation's gradient (see
            :func:`sspe.losses.total_loss`).
    """

    lambda_s: float = 1.0
    lambda_k: float = 1.0
    lambda_p: float = 0.01
    lambda_t: float = 0.1
    margin: float = 0.1
    mining: str = "random"
    vector_loss: str = "l1"
    pose_points: str = "keypoints"
    pose_unit_mm: float = 1.0
    pose_split: bool = False

    def __post_init__(self) -> None:
        for name in ("lambda_s", "lambda_k", "lambda_p", "lambda_t", "margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ValueError(f"expected loss.{name} a number >= 0, got {value!r}")
        _check_choice("loss.mining", self.mining, ("hardest", "random"))
        _check_choice("loss.vector_loss", self.vector_loss, ("l1", "smooth_l1"))
        _check_choice("loss.pose_points", self.pose_points, ("keypoints", "cube"))
        if not self.pose_unit_mm > 0:
            raise ValueError(f"expected loss.pose_unit_mm > 0, got {self.pose_unit_mm!r}")
        if not isinstance(self.pose_split, bool):
            raise ValueError(f"expected loss.pose_split a bool, got {self.pose_split!r}")


@dataclass(frozen=True)
class AugmentConfig:
    """Training-image augmentation (Section 3.1); pose-consistent, applied by ``sspe.data.augment``.

    Defaults follow clean-pvnet where it states a value (rotation +-30 deg, resize 0.8-1.2,
    colour jitter 0.1/0.1/0.05/0.05) and Zhong et al.'s random erasing (probability 0.5).

    Attributes:
        erase_fraction: (min, max) fraction of the object's box area erased (Table 2:
            (0.1, 0.3) for SSPE-m, (0.3, 0.9) for the others).
        erase_prob: probability of applying random erasing to an image.
        scale_range: (min, max) isotropic scale factor.
        translate_frac: maximum shift as a fraction of the image size.
        rotate_deg: (min, max) in-plane rotation in degrees.
        blur_prob: probability of a Gaussian blur.
        blur_sigma: (min, max) blur sigma in pixels.
        brightness: colour-jitter strength of the brightness (torchvision's meaning).
        contrast: the same for the contrast.
        saturation: the same for the saturation.
        hue: the same for the hue.
        pose_update: how the pose target follows the geometric warp (``sspe.data.augment``):
            ``"exact"`` (camera-rotation homography, the default) or ``"pnp"`` (a 2D similarity
            warp, then the pose re-derived by PnP under the fixed K, as the authors' code does).
    """

    erase_fraction: tuple = (0.3, 0.9)
    erase_prob: float = 0.5
    scale_range: tuple = (0.8, 1.2)
    translate_frac: float = 0.1
    rotate_deg: tuple = (-30.0, 30.0)
    blur_prob: float = 0.5
    blur_sigma: tuple = (0.1, 2.0)
    brightness: float = 0.1
    contrast: float = 0.1
    saturation: float = 0.05
    hue: float = 0.05
    pose_update: str = "exact"

    def __post_init__(self) -> None:
        _check_choice("augment.pose_update", self.pose_update, ("exact", "pnp"))  # augment.POSE_UPDATES
        _check_range("augment.erase_fraction", self.erase_fraction, 0.0, 1.0)
        _check_range("augment.scale_range", self.scale_range, 1e-3, 1e3)
        _check_range("augment.rotate_deg", self.rotate_deg, -180.0, 180.0)
        _check_range("augment.blur_sigma", self.blur_sigma, 0.0, 1e3)
        for name in ("erase_prob", "blur_prob", "translate_frac", "brightness", "contrast",
                     "saturation", "hue"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise ValueError(f"expected augment.{name} in [0, 1], got {value!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation schedule (Section 3.1: Adam 1e-3, /10 after 50, 75, 90 % of the data).

    Attributes:
        input_size: (H, W) of the network input in pixels.
        batch_size: images per optimiser step.
        epochs: passes over the training set.
        max_steps: optional number of optimiser steps, replacing ``epochs`` (CI, quick runs; the
            data still cycles epoch by epoch); None runs ``epochs`` full passes.
        lr: Adam learning rate.
        lr_milestones: fractions of the total steps after which the rate is multiplied by lr_gamma.
        lr_gamma: the factor applied at each milestone.
        num_workers: data-loader worker processes.
        amp: mixed precision (bf16 autocast, fp16 with loss scaling where bf16 is unsupported) on
            CUDA; ignored on a CPU.
        channels_last: channels-last memory format for the convolutions on CUDA; ignored on a CPU.
        log_every: steps between updates of the progress bar's loss terms (``log.jsonl`` gets
            every step).
        ckpt_every: optimiser steps between checkpoints (``last.pt``; one is also written at the
            end, on SIGTERM / Ctrl-C and at ``--stop-after-steps``).
        seed: seed of every random generator of the run.
        split: the dataset split trained on (``"train"`` for the synthetic benchmark,
            ``"train_pbr"`` or ``"train"`` for BOP's LINEMOD).
        min_visib_fract: training instances with a smaller visible fraction are left out (an
            empty mask teaches nothing about the object and gives the pose head no pixel).
        crop: the input policy (see :mod:`sspe.data.pipeline`): ``"full"`` feeds the whole image,
            letterboxed to ``input_size`` (at the paper's 480 x 640 the image itself); ``"object"``
            feeds a window around the object resized to ``input_size``, found at test time from
            the predicted mask of a first, whole-image pass.
        crop_margin: the object window's side is this many times the larger side of the object's
            visible-mask box (the ground truth's in training, the first pass's prediction at test
            time).
        full_view_prob: with ``crop="object"``, the fraction of training samples shown as the
            whole letterboxed image instead of a window, so that the network also learns the
            first pass's view.
        full_view_size: with ``crop="object"``, the (H, W) the whole image of a whole-image view
            is letterboxed to, of which a random ``input_size`` tile is shown (half of the tiles
            contain the centre of the object's visible-mask box, the others lie anywhere): the
            first pass's scale and clutter (set it to ``first_pass_size``); None (default): the
            whole image letterboxed to ``input_size``.
        first_pass_size: with ``crop="object"``, the (H, W) the whole image is letterboxed to for
            the first pass at test time; None (default): ``input_size``. A test-time setting (the
            network is fully convolutional): at 64 x 64 an object of 100 pixels is 10 pixels wide
            in the first pass and its window comes out loose (``cpu-e2e``).
        first_pass_near: with ``crop="object"``, a test-time setting of the first pass's window
            (:func:`sspe.data.windows.mask_window`'s ``near``): the predicted mask's components
            farther than this many times the largest one's size from it are left out (a false
            positive on another object no longer stretches the window); None (default): every
            comparable component counts.
        first_pass_candidates: with ``crop="object"`` and ``first_pass_near`` set, a test-time
            setting: up to this many candidate windows (one per large component of the first
            pass's mask) each get a second pass, and the most confident is kept (1, default: the
            window of the largest).
        warmup_steps: linear learning-rate warm-up: the rate of optimiser step s (1-based) is
            multiplied by min(1, s / warmup_steps) on top of the milestones; 0 (the paper): none.
        augment_after_steps: augmentation curriculum: the batches of the first this many optimiser
            steps are neither augmented nor whole-image views (``full_view_prob``), later ones are
            both as configured; 0 (the paper): the configured augmentation from the start.
        pose_after_steps: two-phase schedule, beyond the paper: lambda_p and lambda_t are 0 in the
            first this many optimiser steps (segmentation and vector terms only, the pose head
            untrained), then the variant's; 0 (the paper): Eq. (7) from the start.
        cache_images: keep each decoded training sample (image, mask) in memory after its first
            read, so that later epochs skip PNG decoding; batches are bit-identical to reading the
            files (about 1.2 MB per 640 x 480 instance, per loader process).
        eval_every: optimiser steps between learning-curve points (``curve.jsonl`` of the run
            folder, :mod:`sspe.learning_curve`: the network through the full test pipeline on
            ``eval_images`` images of ``eval_split``), plus one at step 0 and one at the end; 0: none.
        eval_images: images of the learning-curve subset (evenly spaced instances of the object in
            ``eval_split``, as ``sspe.evaluate --max-images``).
        eval_split: the split the learning curve is measured on.
    """

    input_size: tuple = (480, 640)
    batch_size: int = 32
    epochs: int = 300
    max_steps: int | None = None
    lr: float = 1e-3
    lr_milestones: tuple = (0.5, 0.75, 0.9)
    lr_gamma: float = 0.1
    num_workers: int = 4
    amp: bool = True
    channels_last: bool = True
    log_every: int = 50
    ckpt_every: int = 1000
    seed: int = 0
    split: str = "train"
    min_visib_fract: float = 0.1
    crop: str = "full"
    crop_margin: float = 1.5
    full_view_prob: float = 0.2
    warmup_steps: int = 0
    augment_after_steps: int = 0
    pose_after_steps: int = 0
    cache_images: bool = False
    eval_every: int = 0
    eval_images: int = 20
    eval_split: str = "test_lm"
    first_pass_size: tuple | None = None
    full_view_size: tuple | None = None
    first_pass_near: float | None = None
    first_pass_candidates: int = 1

    def __post_init__(self) -> None:
        size = self.input_size
        first = self.first_pass_size
        if first is not None and not (isinstance(first, tuple) and len(first) == 2
                                      and all(isinstance(s, int) and s >= 8 for s in first)):
            raise ValueError(f"expected train.first_pass_size None or an (H, W) tuple of ints >= 8, got {first!r}")
        if not (isinstance(size, tuple) and len(size) == 2 and all(isinstance(s, int) and s >= 8 for s in size)):
            raise ValueError(f"expected train.input_size an (H, W) tuple of ints >= 8, got {size!r}")
        full = self.full_view_size
        if full is not None and not (isinstance(full, tuple) and len(full) == 2
                                     and all(isinstance(s, int) and s >= lo for s, lo in zip(full, size))):
            raise ValueError(f"expected train.full_view_size None or an (H, W) tuple of ints at least "
                             f"train.input_size {size}, got {full!r}")
        for name in ("batch_size", "epochs", "log_every", "ckpt_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"expected train.{name} a positive int, got {getattr(self, name)!r}")
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"expected train.max_steps None or a positive int, got {self.max_steps!r}")
        ms = self.lr_milestones
        if not (isinstance(ms, tuple) and all(0 < a < 1 for a in ms) and list(ms) == sorted(ms)):
            raise ValueError(f"expected train.lr_milestones increasing fractions in (0, 1), got {ms!r}")
        if not (self.lr > 0 and 0 < self.lr_gamma <= 1):
            raise ValueError(f"expected train.lr > 0 and 0 < train.lr_gamma <= 1, got {self.lr!r}, {self.lr_gamma!r}")
        if not (isinstance(self.num_workers, int) and self.num_workers >= 0):
            raise ValueError(f"expected train.num_workers an int >= 0, got {self.num_workers!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and 0 <= self.seed <= MAX_SEED):
            raise ValueError(f"expected train.seed an int in [0, {MAX_SEED}], got {self.seed!r}")
        if not (isinstance(self.split, str) and self.split):
            raise ValueError(f"expected train.split a non-empty str, got {self.split!r}")
        _check_choice("train.crop", self.crop, ("full", "object"))
        for name in ("min_visib_fract", "full_view_prob"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise ValueError(f"expected train.{name} in [0, 1], got {value!r}")
        near = self.first_pass_near
        if near is not None and not (isinstance(near, (int, float)) and not isinstance(near, bool) and near >= 0):
            raise ValueError(f"expected train.first_pass_near None or a number >= 0, got {near!r}")
        k = self.first_pass_candidates
        if not (isinstance(k, int) and not isinstance(k, bool) and k >= 1) or (k > 1 and near is None):
            raise ValueError(f"expected train.first_pass_candidates a positive int (above 1 only with "
                             f"train.first_pass_near set), got {k!r}")
        if not (isinstance(self.crop_margin, (int, float)) and self.crop_margin >= 1):
            raise ValueError(f"expected train.crop_margin a number >= 1, got {self.crop_margin!r}")
        for name in ("warmup_steps", "augment_after_steps", "pose_after_steps", "eval_every"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                raise ValueError(f"expected train.{name} an int >= 0 (0: off), got {value!r}")
        if not (isinstance(self.eval_images, int) and not isinstance(self.eval_images, bool) and self.eval_images >= 1):
            raise ValueError(f"expected train.eval_images a positive int, got {self.eval_images!r}")
        if not isinstance(self.cache_images, bool):
            raise ValueError(f"expected train.cache_images a bool, got {self.cache_images!r}")
        if not (isinstance(self.eval_split, str) and self.eval_split):
            raise ValueError(f"expected train.eval_split a non-empty str, got {self.eval_split!r}")
