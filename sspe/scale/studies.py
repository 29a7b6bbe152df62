"""Sizes of the studies (:mod:`sspe.experiments`): ``tiny`` (CI, on the tiny benchmark), ``cpu``
(the book), ``cpu-long`` (the heads study's long subset), ``cpu-e2e`` (the end-to-end study with the
recipe that learns on 2 cores) and ``gpu`` (the end-to-end study on one GPU).

``cpu``: the heads study's full grid (5 variants x 8 objects x 3 seeds, plus the reference rows),
heads trained for 2000 steps of batch 32 (64k samples each) at m = 16 vectors per keypoint (the
paper uses m = 200; Phi_s runs on n x m vectors and the batch-hard triplet term on (n m / 2)^2
pairs, so m sets the cost per sample). ``cpu-long`` trains 4x longer at m = 64 on two objects.
Each result file records its training time (``experiment.training.seconds``; the end-to-end
study's ``train_wall_s``), so the cost of a scale is read from its results, not from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from sspe.config import HEADS, ModelConfig, flat_config
from sspe.config.variants import ABLATION_VARIANTS
from sspe.results.paper import OBJECTS_TABLE1 as OBJECTS
from sspe.scale.table import lookup

if TYPE_CHECKING:
    from sspe.simulate import SimulatorConfig

__all__ = ["StudyScale", "SCALES", "SWEEP_LEVELS", "SWEEP_OBJECTS", "study_scale", "ABLATION_VARIANTS", "OBJECTS"]


def _default_simulator() -> SimulatorConfig:
    # Imported here: the scales are foundations, the simulator belongs to the model layer.
    from sspe.simulate import SimulatorConfig

    return SimulatorConfig()


@dataclass(frozen=True)
class StudyScale:
    """One size of Studies A, C and D.

    Attributes:
        name: scale name (part of the output paths).
        preset: the :mod:`sspe.config` preset recorded in the result files (labels the tables).
        objects, seeds, variants: Study A's grid.
        steps, batch_size: head training.
        m_vectors: m, vectors sampled per keypoint (training and test).
        head: the pose head of the studies' variants, a key of :data:`sspe.config.HEADS`
            (``"keypoints"``: the head-design study's winner).
        vote_vectors: M, vectors per keypoint the head's voting layer reads (``model.vote_vectors``,
            at least m; ignored by a head without one): the head-design study's winner votes from 64
            while Phi_s reads m = 16.
        max_test_images: evaluate at most this many instances per split (None: all).
        eval_batch: test instances per head forward.
        simulator: the correspondence simulator's parameters.
        feature_object, feature_split, feature_images, feature_per_keypoint, knn_k: Study C.
        d_objects, d_seeds: Study D's grid. design_objects, design_seeds: the head-design study's.
        b_objects, b_variants, b_seeds: Study B's grid (end to end, trained at ``preset``);
        b_max_test_images: its evaluation's ``max_images``; b_threads: torch threads per training;
        b_overrides: :func:`sspe.config.make_config` overrides of its trainings (on top of ``preset``);
        b_windows: the second-pass windows it is evaluated with (:data:`sspe.evaluate.WINDOWS`): "pred",
            the test pipeline, and "gt", the window cut around the true mask (a detector's box).
        references: also write Study A's reference rows (:mod:`sspe.experiments.references`).
        label: recorded as ``experiment.label`` in Study A's files when set, so that the tables keep
            results of this size apart from the default's (:func:`sspe.results.preset_label`).
        field_level: when set, ``simulator`` is :func:`sspe.simulate.simulator_level` of it (0 clean,
            1 pvnet-like, 2 fitted to a network's fields): the field-quality sweep's scales.
    """

    name: str
    preset: str
    objects: tuple = OBJECTS
    seeds: tuple = (0, 1, 2)
    variants: tuple = ABLATION_VARIANTS
    steps: int = 2000
    batch_size: int = 32
    m_vectors: int = 16
    head: str = "keypoints"
    vote_vectors: int = 64
    max_test_images: int | None = None
    eval_batch: int = 32
    simulator: SimulatorConfig = field(default_factory=_default_simulator)
    feature_object: str = "holepuncher"
    feature_split: str = "test_lm"
    feature_images: int = 25
    feature_per_keypoint: int = 200
    knn_k: int = 10
    d_objects: tuple = ("holepuncher", "glue")
    d_seeds: tuple = (0, 1, 2)
    design_objects: tuple = ("holepuncher", "glue")
    design_seeds: tuple = (0, 1, 2)
    b_objects: tuple = ("holepuncher", "eggbox")
    b_variants: tuple = ("SSPE-r", "SSPE-lc", "SSPE-ours")
    b_seeds: tuple = (0,)
    b_max_test_images: int | None = None
    b_threads: int = 1
    b_overrides: dict = field(default_factory=dict)
    b_windows: tuple = ("pred",)
    references: bool = True
    label: str | None = None
    field_level: float | None = None

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"unknown head {self.head!r} of study scale {self.name!r}; expected one of {list(HEADS)}")
        if not (isinstance(self.vote_vectors, int) and self.vote_vectors >= 0):
            raise ValueError(f"expected vote_vectors an int >= 0 in study scale {self.name!r}, got {self.vote_vectors!r}")
        if self.field_level is not None:
            from sspe.simulate import simulator_level  # the model layer, as _default_simulator

            object.__setattr__(self, "simulator", simulator_level(self.field_level))

    def config_overrides(self, seed: int) -> dict:
        """:func:`sspe.config.make_config` overrides that record this scale in each config."""
        head = flat_config(HEADS[self.head])
        votes = ModelConfig(**HEADS[self.head]["model"]).votes
        return {**head, "model.m_vectors": self.m_vectors,
                "model.vote_vectors": max(self.vote_vectors, self.m_vectors) if votes else 0,
                "train.batch_size": self.batch_size, "train.max_steps": self.steps, "train.seed": int(seed)}

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["simulator"] = self.simulator.to_dict()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


SCALES: dict[str, StudyScale] = {
    "tiny": StudyScale("tiny", "tiny", objects=("holepuncher",), seeds=(0,), steps=6, batch_size=4,
                        m_vectors=16, max_test_images=4, eval_batch=4, feature_images=2,
                        feature_per_keypoint=8, knn_k=3, d_objects=("holepuncher",), d_seeds=(0,),
                        design_objects=("holepuncher",), design_seeds=(0,),
                        b_objects=("holepuncher",), b_variants=("SSPE-r", "SSPE-ours"), b_max_test_images=2,
                        b_windows=("pred", "gt")),
    "cpu": StudyScale("cpu", "cpu"),
    # The long subset: m = 64 vectors per keypoint and 8000 steps (256k samples per head) on 2 objects
    # x 3 seeds: how far do the heads go with more information and more training?
    "cpu-long": StudyScale("cpu-long", "cpu", objects=("holepuncher", "glue"), seeds=(0, 1, 2), steps=8000,
                           m_vectors=64, label="m = 64, 8000 steps"),
    # The end-to-end study with the recipe that learns on 2 cores (the cpu-e2e preset, the shipped
    # model's recipe), scored through the test pipeline and, to compare the heads without the first
    # pass, in the window cut around the true mask. Run explicitly, not by make results-b.
    "cpu-e2e": StudyScale("cpu-e2e", "cpu-e2e", b_seeds=(0, 1), b_threads=2, b_windows=("pred", "gt")),
    # The end-to-end study on one GPU: the cpu-e2e grid, three workers sharing the GPU
    # (scripts/gpu_study_b.sh runs it).
    "gpu": StudyScale("gpu", "cpu-e2e", b_seeds=(0, 1), b_threads=4, b_windows=("pred", "gt"),
                      b_overrides={"train.num_workers": 4}),
}

#: The field-quality sweep (issue 32): Study A's heads and voting at the ``cpu`` budget on four objects
#: (two of them symmetric) x 3 seeds, trained and tested on fields from the clean ones (level 0)
#: through the pvnet-like simulator (level 1: Study A's own ``cpu`` files) to the one fitted to the
#: shipped network's fields (level 2). {level: scale name}.
SWEEP_OBJECTS = ("ape", "eggbox", "glue", "holepuncher")
SWEEP_LEVELS = {0.0: "fields-0", 0.5: "fields-0.5", 1.0: "cpu", 1.5: "fields-1.5", 2.0: "fields-2"}
for _level, _name in SWEEP_LEVELS.items():
    if _name not in SCALES:
        SCALES[_name] = StudyScale(_name, "cpu", objects=SWEEP_OBJECTS, field_level=_level,
                                   label=f"fields at level {_level:g}")
del _level, _name


def study_scale(name: str | StudyScale) -> StudyScale:
    """The scale called ``name`` (a :class:`StudyScale` is returned as is)."""
    return lookup(SCALES, name, "study scale")
