"""The variant table (Table 2 of the paper): :data:`VARIANTS` says what each compared variant
changes; :func:`apply_variant` turns a row into config fields, the same way for every row, and
nothing else in the library looks at a variant's name.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sspe.config.sections import LossConfig

if TYPE_CHECKING:
    from sspe.config.core import Config

__all__ = ["Variant", "VARIANTS", "ABLATION_VARIANTS", "apply_variant"]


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

#: The variants of the paper's ablation (Table 2, the end-to-end family), in its order.
ABLATION_VARIANTS = tuple(name for name, row in VARIANTS.items() if row.pose_head)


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
