"""Sizes of the synthetic benchmark: ``tiny`` (CI), ``cpu`` (the book's default), ``paper``.

The paper (Sec. 3.2) adds 10000 cut-and-paste multi-object images and 8 x 10000 rendered
single-object images to LINEMOD's training data; its test sets are LINEMOD's (about 1000 images per
object) and Occlusion LINEMOD's 1214 images. ``paper`` uses those sizes; ``cpu`` gives about 1000
training images per object (700 single renders plus ~340 composites showing it), 100 LINEMOD-like test
images per object (so that one object's recall moves in steps of 1 %) and 200 Occlusion-LINEMOD-like test images; ``tiny`` exercises every code path in seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from sspe.scale.table import lookup


@dataclass(frozen=True)
class SynthPreset:
    """Image counts of one synthetic benchmark.

    Attributes:
        name: preset name (recorded in the output's ``.complete``).
        train_per_object: single-object renders per object (``train``, scene = object id).
        train_composites: multi-object composites (``train``, scene 0).
        test_lm_per_object: LINEMOD-like test images per object (``test_lm``, scene = object id).
        test_lmo: Occlusion-LINEMOD-like test images (``test_lmo``, scene 2).
    """

    name: str
    train_per_object: int
    train_composites: int
    test_lm_per_object: int
    test_lmo: int

    def __post_init__(self):
        for f in dataclasses.fields(self)[1:]:
            value = getattr(self, f.name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{f.name}: expected a non-negative integer, got {value!r}")

    def scaled(self, factor: float) -> "SynthPreset":
        """The preset with every count multiplied by ``factor`` (rounded, at least 1 where non-zero)."""
        if not factor > 0:
            raise ValueError(f"factor: expected a positive number, got {factor!r}")
        counts = {f.name: max(1, round(getattr(self, f.name) * factor)) if getattr(self, f.name) else 0
                  for f in dataclasses.fields(self)[1:]}
        return dataclasses.replace(self, name=f"{self.name}x{factor:g}", **counts)


PRESETS: dict[str, SynthPreset] = {
    "tiny": SynthPreset("tiny", train_per_object=6, train_composites=4, test_lm_per_object=2, test_lmo=4),
    "cpu": SynthPreset("cpu", train_per_object=700, train_composites=600, test_lm_per_object=100, test_lmo=200),
    "paper": SynthPreset("paper", train_per_object=10000, train_composites=10000, test_lm_per_object=1000,
                         test_lmo=1214),
}


def synth_preset(name: str | SynthPreset) -> SynthPreset:
    """The preset called ``name`` (a :class:`SynthPreset` is returned as is)."""
    return lookup(PRESETS, name, "synthetic preset")
