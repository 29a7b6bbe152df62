"""The learning-rate schedule of every trainer in the library (paper Section 3.1).

:func:`lr_factor` multiplies the base rate: :mod:`sspe.train` (the networks) and
:mod:`sspe.experiments.head_training` (the pose heads on simulated fields) both use it, and
:mod:`sspe.viz.training` plots it.
"""

from __future__ import annotations

__all__ = ["lr_factor"]


def lr_factor(step: int, total_steps: int, milestones: tuple, gamma: float, warmup_steps: int = 0) -> float:
    """Multiplier of the base rate after ``step`` optimiser steps (the rate of step ``step + 1``).

    factor = gamma^|{m in milestones : step >= round(m total_steps)}| * min(1, (step + 1) / warmup_steps),
    the warm-up factor only when ``warmup_steps`` > 0 (``train.warmup_steps``).

    >>> [lr_factor(s, 100, (0.5,), 0.1, warmup_steps=4) for s in (0, 1, 3, 50)]
    [0.25, 0.5, 1.0, 0.1]

    Raises:
        ValueError: a negative step, a total below 1 or a negative warm-up.
    """
    if step < 0 or total_steps < 1 or warmup_steps < 0:
        raise ValueError(f"expected step >= 0, total_steps >= 1 and warmup_steps >= 0, got {step}, "
                         f"{total_steps}, {warmup_steps}")
    factor = gamma ** sum(step >= round(m * total_steps) for m in milestones)
    if warmup_steps > 0:
        factor *= min(1.0, (step + 1) / warmup_steps)
    return factor
