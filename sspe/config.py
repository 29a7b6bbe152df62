"""Configuration: dataclasses, the variant table (Table 2) and the scale presets.

Everything a run needs is one :class:`Config`, made of four parts that mirror the paper:

* :class:`ModelConfig` - Section 2: the correspondence estimator (PVNet, ResNet-18 width) and the
  pose estimator (``n`` keypoints, ``m`` direction vectors, single vectors or pairs (Eq. 1), the
  aggregator Lambda (Eq. 4), the MLPs Phi_s and Phi_g (Eq. 5)).
* :class:`LossConfig` - Eq. (7): the weights lambda_s, lambda_k, lambda_p, lambda_t, the triplet
  margin alpha (Eq. 2) and the paper-versus-code options.
* :class:`AugmentConfig` - Section 3.1: scaling, translation, rotation, random erasing, blur, colour.
* :class:`TrainConfig` - Section 3.1: input size, batch size, epochs, Adam schedule.

Which preset the book runs at (``SSPE_QUICK``) is read by :mod:`sspe.scale`, not here.

Presets (:data:`PRESETS`; the defaults of the dataclasses are the paper's values). What a step of
each costs is measured by ``python -m sspe.bench train`` (``book/results/bench/train.json``,
shown in the book's training chapter), not written here:

* ``paper`` - Section 3.1: the whole 640 x 480 image (``train.crop = "full"``), a ResNet-18 of
  standard width (64), batch 32, 300 epochs, Adam 1e-3 divided by 10 at 50/75/90 %.
* ``cpu`` - one model (one object, one variant) on 2 CPU cores: a 128 x 128 window around the
  object (``train.crop = "object"``, side 1.5 x the visible mask's larger side; at test time from
  the first pass's predicted mask, :mod:`sspe.data.pipeline`), 20 % of the samples the whole image
  letterboxed to 128 x 128; ResNet-18 at half width (32); 1500 steps of batch 8 (12000 images,
  about 12 epochs of an object's ~1000 training instances).
* ``cpu-e2e`` - the recipe for end-to-end training on 2 CPU cores that trained the shipped model
  (``book/models/holepuncher_SSPE-ours.pt``, ``make model``; its record holds the learning curve
  and the metrics, the book's training chapter shows them and what limits the model): 64 x 64
  object windows, width 32, batch 8, Adam 1e-3 with a 100-step linear warm-up
  (``train.warmup_steps``) then /10 at 50/75/90 % of 16000 steps; no augmentation and no
  whole-image views before step 3000 (``train.augment_after_steps``); the pose and triplet terms
  from step 4000 (``train.pose_after_steps``), the pose loss in metres (``loss.pose_unit_mm``),
  m = 64 vectors per keypoint; decoded images cached in memory (``train.cache_images``), a
  learning-curve point every 500 steps on 20 ``test_lm`` images (``train.eval_every``), and the
  test-time first pass on the whole image letterboxed to 256 x 256 (``train.first_pass_size``).
* ``tiny`` - CI: 64 x 64 windows, width 16, 4 steps of batch 2; exercises every code path.

``VARIANTS`` is the single table of the variants that the paper compares (its Table 2). Each row
says *what* differs; :func:`apply_variant` turns a row into config fields, the same way for every
row, and nothing else in the library looks at a variant's name.

>>> cfg = make_config("SSPE-ours", preset="tiny", **{"train.batch_size": 4})
>>> cfg.model.pairwise, cfg.model.aggregator, cfg.loss.lambda_t, cfg.train.batch_size
(True, 'mean', 0.1, 4)
>>> Config.from_dict(cfg.to_dict()) == cfg
True
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ModelConfig", "LossConfig", "AugmentConfig", "TrainConfig", "Config", "Variant", "VARIANTS",
    "PRESETS", "variant", "preset", "apply_variant", "make_config", "parse_override",
]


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
            ``"direct"`` (t = depth_ref_mm * output). See :mod:`sspe.nn.pose_head`.
        depth_ref_mm: reference depth in mm of ``"centre_logdepth"`` and ``"direct"`` (LINEMOD
            objects lie 0.6-1.2 m from the camera).
        input_norm: ``"centroid"`` (pixel coordinates relative to the sampled pixels' centroid in
            units of their RMS radius, the default) or ``"none"`` (the paper's raw [x, y, dx, dy]).
        rotation: ``"6d"`` (Zhou et al.'s continuous representation, the default) or ``"quaternion"``
            (the paper's).
        rotation_frame: ``"allocentric"`` (relative to the viewing ray of the predicted translation,
            the default) or ``"camera"`` (the rotation itself).
        pair_features: feed each pair's line intersection and |sin| of its angle to Phi_s (beyond
            the paper; pairs only).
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
        _check_choice("model.translation", self.translation, ("size", "centre_logdepth", "direct"))
        _check_choice("model.input_norm", self.input_norm, ("centroid", "none"))
        _check_choice("model.rotation", self.rotation, ("6d", "quaternion"))
        _check_choice("model.rotation_frame", self.rotation_frame, ("allocentric", "camera"))
        if not isinstance(self.pair_features, bool):
            raise ValueError(f"expected model.pair_features a bool, got {self.pair_features!r}")
        if self.pair_features and not self.pairwise:
            raise ValueError("expected model.pair_features False for single vectors (it needs pairs)")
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
        brightness, contrast, saturation, hue: colour-jitter strengths (torchvision's meaning).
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
        first_pass_size: with ``crop="object"``, the (H, W) the whole image is letterboxed to for
            the first pass at test time; None (default): ``input_size``. A test-time setting (the
            network is fully convolutional): at 64 x 64 an object of 100 pixels is 10 pixels wide
            in the first pass and its window comes out loose (``cpu-e2e``).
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
            folder, :mod:`sspe.curve`: the network through the full test pipeline on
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

    def __post_init__(self) -> None:
        size = self.input_size
        first = self.first_pass_size
        if first is not None and not (isinstance(first, tuple) and len(first) == 2
                                      and all(isinstance(s, int) and s >= 8 for s in first)):
            raise ValueError(f"expected train.first_pass_size None or an (H, W) tuple of ints >= 8, got {first!r}")
        if not (isinstance(size, tuple) and len(size) == 2 and all(isinstance(s, int) and s >= 8 for s in size)):
            raise ValueError(f"expected train.input_size an (H, W) tuple of ints >= 8, got {size!r}")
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
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ValueError(f"expected train.seed an int >= 0, got {self.seed!r}")
        if not (isinstance(self.split, str) and self.split):
            raise ValueError(f"expected train.split a non-empty str, got {self.split!r}")
        _check_choice("train.crop", self.crop, ("full", "object"))
        for name in ("min_visib_fract", "full_view_prob"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise ValueError(f"expected train.{name} in [0, 1], got {value!r}")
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


_SECTIONS = {"model": ModelConfig, "loss": LossConfig, "augment": AugmentConfig, "train": TrainConfig}


def _kinds(annotation: Any) -> list[str]:
    """``"int | None"`` -> ``["int", "None"]`` (the fields' annotations are strings here)."""
    return [k.strip() for k in str(annotation).split("|")]


_EXPECTED = {"bool": "true or false", "int": "an int", "float": "a finite number", "str": "a str",
             "tuple": "a list", "None": "null"}


def _coerce_one(kind: str, value: Any, default: Any) -> tuple[bool, Any]:
    """(whether ``value`` is of ``kind``, the value converted); bools are not numbers here."""
    is_bool = isinstance(value, bool) or type(value).__name__ == "bool_"  # numpy's bool too
    if kind == "None":
        return value is None, None
    if kind == "bool":
        return is_bool, bool(value) if is_bool else value
    if kind == "int":
        ok = isinstance(value, numbers.Integral) and not is_bool
        return ok, int(value) if ok else value
    if kind == "float":
        ok = isinstance(value, numbers.Real) and not is_bool and math.isfinite(float(value))
        return ok, float(value) if ok else value
    if kind == "str":
        return isinstance(value, str), value
    if kind == "tuple":
        if not isinstance(value, (list, tuple)):
            return False, value
        # elements: of the default's element type where the default has one (ints, or numbers)
        element = {type(v) for v in default} if isinstance(default, tuple) and default else set()
        if element == {int}:
            ok = all(_coerce_one("int", v, None)[0] for v in value)
            return ok, tuple(int(v) for v in value) if ok else value
        if element <= {int, float} and float in element:
            ok = all(_coerce_one("float", v, None)[0] for v in value)
            return ok, tuple(float(v) for v in value) if ok else value
        return True, tuple(value)
    return True, value  # an annotation this parser does not know: left to __post_init__


def _coerce(where: str, annotation: Any, value: Any, default: Any) -> Any:
    """``value`` as the field's declared type (ints become floats for float fields, lists tuples).

    Raises:
        ValueError: naming the field, the expected type and the value.
    """
    kinds = _kinds(annotation)
    for kind in kinds:
        ok, converted = _coerce_one(kind, value, default)
        if ok:
            return converted
    if isinstance(default, tuple) and default and isinstance(value, (list, tuple)):
        what = "ints" if all(type(v) is int for v in default) else "finite numbers"
        expected = f"a list of {what}"
    else:
        expected = " or ".join(_EXPECTED.get(k, k) for k in kinds)
    raise ValueError(f"expected {where} {expected}, got {value!r}")


def _section_from_dict(cls: type, values: dict, where: str):
    """Build a section dataclass from a JSON-like dict, each value parsed against its field's type
    (``bool``, ``int``, finite ``float``, ``str``, ``tuple``, ``... | None``)."""
    if not isinstance(values, dict):
        raise ValueError(f"expected a dict for {where}, got {type(values).__name__}")
    defaults = cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown field(s) {unknown} in {where}; valid fields: {list(fields)}")
    kwargs = {key: _coerce(f"{where}.{key}", fields[key].type, value, getattr(defaults, key))
              for key, value in values.items()}
    return dataclasses.replace(defaults, **kwargs)


def parse_override(key: str, text: str) -> Any:
    """The value of ``--set KEY=TEXT``, parsed against the type of the field ``KEY`` names.

    ``TEXT`` is JSON (``true``, ``16``, ``1e-3``, ``[96, 96]``, ``null``); for a ``str`` field it may
    also be the bare text (``loss.mining=random``). NaN and infinities are refused.

    >>> parse_override("train.lr", "1e-3"), parse_override("loss.mining", "random")
    (0.001, 'random')
    >>> parse_override("train.batch_size", "true")
    Traceback (most recent call last):
    ...
    ValueError: --set train.batch_size=true: expected train.batch_size an int, got True

    Raises:
        ValueError: an unknown section or field, or a value of another type, naming both.
    """
    section, dot, name = key.partition(".")
    if not dot or section not in _SECTIONS:
        raise ValueError(f"unknown override {key!r}; expected 'section.field' with a section of {list(_SECTIONS)}")
    fields = {f.name: f for f in dataclasses.fields(_SECTIONS[section])}
    if name not in fields:
        raise ValueError(f"unknown field(s) {[name]} in {section}; valid fields: {list(fields)}")
    kinds = _kinds(fields[name].type)
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if "str" in kinds and not isinstance(value, str) and not (value is None and "None" in kinds):
        value = text  # a str field takes the text as it is (split=123 is the split "123")
    try:
        return _coerce(key, fields[name].type, value, getattr(_SECTIONS[section](), name))
    except ValueError as err:
        raise ValueError(f"--set {key}={text}: {err}") from None


@dataclass(frozen=True)
class Config:
    """One run: the variant and preset it came from, and the four sections."""

    variant: str = "SSPE-ours"
    preset: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        """JSON-able nested dict (tuples become lists); inverse of :meth:`from_dict`."""

        def plain(value):
            if isinstance(value, (tuple, list)):
                return [plain(v) for v in value]
            return value

        out: dict[str, Any] = {"variant": self.variant, "preset": self.preset}
        for name in _SECTIONS:
            section = getattr(self, name)
            out[name] = {f.name: plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "Config":
        """Rebuild a config written by :meth:`to_dict` (a checkpoint's or a result file's)."""
        if not isinstance(values, dict):
            raise ValueError(f"expected a dict, got {type(values).__name__}")
        allowed = ["variant", "preset", *_SECTIONS]
        unknown = sorted(set(values) - set(allowed))
        if unknown:
            raise ValueError(f"unknown key(s) {unknown} in config dict; valid keys: {allowed}")
        sections = {name: _section_from_dict(sec, values.get(name, {}), name) for name, sec in _SECTIONS.items()}
        return cls(variant=values.get("variant", "SSPE-ours"), preset=values.get("preset", "paper"), **sections)


# ---------------------------------------------------------------------------------------------
# The variant table (Table 2 of the paper)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    """One row of Table 2.

    Attributes:
        pose_head: True for the end-to-end SSPE family; False for PVNet, the two-stage baseline:
            the same correspondence network trained with the segmentation and vector losses only
            (lambda_p = lambda_t = 0, no pose estimator built), whose pose comes from RANSAC
            voting + PnP at test time.
        pairwise: pairs [u_ik, u_il] (Eq. 1) instead of single vectors.
        aggregator: Lambda of Eq. (4); ignored without a pose head.
        triplet: whether the triplet regularisation of Eq. (2) is on (lambda_t = 0.1) or off (0).
        erase_fraction: random-erasing (min, max) area fraction.
        description: one line for tables and the book.
    """

    pose_head: bool
    pairwise: bool
    aggregator: str
    triplet: bool
    erase_fraction: tuple
    description: str


#: Table 2: what each compared variant changes. The order is the paper's.
VARIANTS: dict[str, Variant] = {
    "SSPE-m": Variant(True, False, "max", False, (0.1, 0.3),
                      "SSPE as published: single vectors, max pooling, mild erasing"),
    "SSPE-r": Variant(True, False, "max", False, (0.3, 0.9),
                      "SSPE with strong random erasing"),
    "SSPE-rp": Variant(True, False, "mean", False, (0.3, 0.9),
                       "SSPE-r with mean pooling"),
    "SSPE-lc": Variant(True, True, "mean", False, (0.3, 0.9),
                       "local constraint: pairwise features (Eq. 1), mean pooling"),
    "SSPE-ours": Variant(True, True, "mean", True, (0.3, 0.9),
                         "local + global constraints: pairs and triplet regularisation (Eq. 2)"),
    "PVNet": Variant(False, False, "mean", False, (0.3, 0.9),
                     "two-stage baseline: seg + vector losses, RANSAC voting + PnP"),
}


def variant(name: str) -> Config:
    """The paper-scale config of a variant of Table 2 (``preset="paper"``)."""
    return make_config(name, preset="paper")


def apply_variant(config: Config, name: str) -> Config:
    """Return ``config`` with the settings of row ``name`` of :data:`VARIANTS` applied."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid variants: {list(VARIANTS)}")
    row = VARIANTS[name]
    model = dataclasses.replace(config.model, pose_head=row.pose_head, pairwise=row.pairwise,
                                aggregator=row.aggregator,
                                pair_features=config.model.pair_features and row.pairwise)
    default_loss = LossConfig()
    loss = dataclasses.replace(
        config.loss,
        lambda_p=default_loss.lambda_p if row.pose_head else 0.0,
        lambda_t=default_loss.lambda_t if (row.pose_head and row.triplet) else 0.0,
    )
    augment = dataclasses.replace(config.augment, erase_fraction=row.erase_fraction)
    return dataclasses.replace(config, variant=name, model=model, loss=loss, augment=augment)


# ---------------------------------------------------------------------------------------------
# Presets (scales)
# ---------------------------------------------------------------------------------------------

#: Per-preset section overrides of the defaults (which are the paper's values).
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # CI: seconds. 64 x 64 input, a 16-channel ResNet-18, a few optimiser steps; the pose head
    # keeps the paper's size (it costs little next to the backbone).
    "tiny": {
        "model": {"base_channels": 16},
        "train": {"input_size": (64, 64), "batch_size": 2, "epochs": 1, "max_steps": 4, "crop": "object",
                  "num_workers": 0, "log_every": 1, "ckpt_every": 2},
    },
    # The book's embedded default on a 2-core CPU: one model (one object, one variant) in about
    # 15 minutes; the measurements behind it are in the module docstring.
    "cpu": {
        "model": {"base_channels": 32},
        "train": {"input_size": (128, 128), "batch_size": 8, "epochs": 12, "max_steps": 1500, "crop": "object",
                  "num_workers": 1, "log_every": 20, "ckpt_every": 200},
    },
    # End-to-end training on 2 CPU cores: the shipped model's recipe (module docstring).
    "cpu-e2e": {
        "model": {"base_channels": 32, "m_vectors": 64},
        "loss": {"pose_unit_mm": 1000.0},
        "train": {"input_size": (64, 64), "batch_size": 8, "epochs": 128, "max_steps": 16000, "crop": "object",
                  "lr": 1e-3, "warmup_steps": 100, "augment_after_steps": 3000, "pose_after_steps": 4000,
                  "cache_images": True, "eval_every": 500, "eval_images": 20, "eval_split": "test_lm",
                  "first_pass_size": (256, 256),
                  "num_workers": 1, "log_every": 20, "ckpt_every": 500},
    },
    # Section 3.1: 640 x 480, batch 32, 300 epochs, Adam 1e-3 /10 at 50/75/90 %, ResNet-18.
    "paper": {
        "model": {"base_channels": 64},
        "train": {"input_size": (480, 640), "batch_size": 32, "epochs": 300, "crop": "full",
                  "num_workers": 8, "ckpt_every": 1000},
    },
}


def preset(name: str) -> Config:
    """The SSPE-ours config at scale ``name`` (a key of :data:`PRESETS`: ``"tiny"``, ``"cpu"``, ...)."""
    return make_config("SSPE-ours", preset=name)


def apply_overrides(config: Config, overrides: dict[str, Any]) -> Config:
    """Apply ``{"train.batch_size": 4}`` style and ``{"train": {...}}`` style overrides."""
    per_section: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if key in _SECTIONS and isinstance(value, dict):
            per_section.setdefault(key, {}).update(value)
            continue
        section, dot, name = key.partition(".")
        if not dot or section not in _SECTIONS:
            raise ValueError(
                f"unknown override {key!r}; expected 'section.field' or a dict for one of {list(_SECTIONS)}"
            )
        per_section.setdefault(section, {})[name] = value
    changes = {}
    for section, values in per_section.items():
        current = dataclasses.asdict(getattr(config, section))
        names = list(current)
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"unknown field(s) {unknown} in {section}; valid fields: {names}")
        changes[section] = _section_from_dict(_SECTIONS[section], {**current, **values}, section)
    return dataclasses.replace(config, **changes)


def make_config(variant: str, preset: str = "tiny", **overrides: Any) -> Config:
    """Config of a variant at a preset scale, with optional overrides.

    Args:
        variant: a row of :data:`VARIANTS` (``"SSPE-ours"``, ``"PVNet"``, ...).
        preset: a key of :data:`PRESETS` (``"tiny"``, ``"cpu"``, ``"cpu-e2e"``, ``"paper"``).
        **overrides: dotted keys (``**{"train.batch_size": 4}``) or one dict per section
            (``train={"batch_size": 4}``), applied after the preset and the variant.

    Returns:
        The frozen :class:`Config`.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {list(PRESETS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid variants: {list(VARIANTS)}")
    base = apply_overrides(Config(variant=variant, preset=preset), PRESETS[preset])
    return apply_overrides(apply_variant(base, variant), overrides)
