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

from sspe.config.core import Config, apply_overrides, flat_config, make_config, parse_override, parse_overrides, preset, variant
from sspe.scale.training import HEADS, PRESETS
from sspe.config.sections import AugmentConfig, LossConfig, ModelConfig, TrainConfig
from sspe.config.variants import VARIANTS, Variant, apply_variant

__all__ = [
    "ModelConfig", "LossConfig", "AugmentConfig", "TrainConfig", "Config", "Variant", "VARIANTS",
    "PRESETS", "HEADS", "variant", "preset", "apply_variant", "apply_overrides", "make_config", "parse_override",
    "parse_overrides", "flat_config",
]
