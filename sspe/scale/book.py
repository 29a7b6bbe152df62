"""What the book runs live at each scale: the sizes of its demonstrations (:data:`BOOK_SCALES`).

Each chapter reads its sizes with :func:`sspe.scale.book_scale` (the selected scale) instead of
holding numbers itself; the training presets it trains at are in :mod:`sspe.scale.training`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["DemoSettings", "TsneSettings", "TrainingDemo", "OwnObjectDemo", "BookScale", "BOOK_SCALES"]

@dataclass(frozen=True)
class DemoSettings:
    """Sizes of the live demos of the constraint chapters (small: they run at every book build).

    Attributes:
        image_size: (H, W) of the synthetic scenes in pixels.
        probe_scenes: scenes for fitting the probe, and as many again for testing it.
        probe_vectors: direction vectors per keypoint and scene in the probe (even).
        probe_width_factors: Phi_s widths tried, as multiples of the config's widths.
        triplet_features: features per keypoint (h) in the free-feature triplet demo.
        triplet_dim: their dimension D.
        triplet_steps, triplet_lr: Adam steps and learning rate of the free-feature demo.
        mlp_scenes: scenes of the Phi_s triplet demo; mlp_vectors: vectors per keypoint there (even);
            mlp_steps, mlp_lr: its Adam schedule.
        outlier_points: outlier fractions tried (evenly from 0 to the simulator's largest) in the
            demo of batch-hard mining on features with outlier pairs.
    """

    image_size: tuple = (64, 64)
    probe_scenes: int = 200
    probe_vectors: int = 20
    probe_width_factors: tuple = (0.25, 1.0, 4.0, 8.0)
    triplet_features: int = 16
    triplet_dim: int = 3
    triplet_steps: int = 300
    triplet_lr: float = 0.05
    mlp_scenes: int = 4
    mlp_vectors: int = 40
    mlp_steps: int = 150
    mlp_lr: float = 1e-3
    outlier_points: int = 7



@dataclass(frozen=True)
class TsneSettings:
    """Cost of the book's t-SNE pictures.

    Attributes:
        per_keypoint: features per keypoint embedded (a balanced random subsample of the file's;
            None: all of them).
        perplexity: t-SNE perplexity. max_iter: its iterations. seed: subsample and t-SNE seed.
        threads: BLAS/OpenMP threads of t-SNE (None: the libraries' default). On shared cores one
            thread is many times faster for a few thousand points than several contending ones.
    """

    per_keypoint: int | None
    perplexity: float = 30.0
    max_iter: int = 1000
    seed: int = 0
    threads: int | None = 1



@dataclass(frozen=True)
class TrainingDemo:
    """Sizes of the training chapter's augmentation figures (cheap at every scale): ``panels``
    draws shown per row, ``statistic_draws`` random-erasing draws behind the erased-pixel numbers."""

    panels: int = 5
    statistic_draws: int = 200


@dataclass(frozen=True)
class OwnObjectDemo:
    """Sizes of the "your own object" chapter: the synthetic preset its benchmark is generated at
    (:mod:`sspe.scale.data`), the training preset and the steps of its live run, and the
    test images it evaluates on."""

    benchmark: str = "tiny"
    preset: str = "tiny"
    steps: int = 40
    test_images: int = 2


@dataclass(frozen=True)
class BookScale:
    """What the book runs live at one scale, beside the presets it reads (one vocabulary: the
    scale's name is the training preset's, :mod:`sspe.config`).

    Attributes:
        name: ``"tiny"`` (``SSPE_QUICK=1``) or ``"cpu"``.
        study_scale: the :mod:`sspe.scale.studies` scale whose results the chapters read.
        live_steps: steps of the correspondences chapter's live PVNet run (a small fraction of the
            preset's schedule, so that the page builds in a minute or two on two cores).
        teaching_steps: steps of the training chapter's live run, interrupted and resumed; None
            runs the whole preset (``tiny``: seconds), a number stops after that many steps of the
            preset's own schedule (``cpu``: 80 steps, 1-2 minutes).
        constraints: the constraint chapters' demos (:class:`DemoSettings`).
        tsne: the feature-space chapter's t-SNE (:class:`TsneSettings`).
        augmentation: the training chapter's augmentation figures (:class:`TrainingDemo`).
        own_object: the "your own object" chapter (:class:`OwnObjectDemo`).
    """

    name: str
    study_scale: str
    live_steps: int
    teaching_steps: int | None
    constraints: DemoSettings = field(default_factory=DemoSettings)
    tsne: TsneSettings = field(default_factory=lambda: TsneSettings(per_keypoint=None))
    augmentation: TrainingDemo = field(default_factory=TrainingDemo)
    own_object: OwnObjectDemo = field(default_factory=OwnObjectDemo)


#: The book's scales: ``tiny`` for CI (``SSPE_QUICK=1``), ``cpu`` for the embedded default.
BOOK_SCALES: dict[str, BookScale] = {
    "tiny": BookScale("tiny", study_scale="tiny", live_steps=300, teaching_steps=None,
                      constraints=DemoSettings(probe_scenes=60, probe_width_factors=(0.25, 1.0, 4.0), triplet_steps=150,
                                               mlp_scenes=2, mlp_steps=60, outlier_points=4),
                      tsne=TsneSettings(per_keypoint=40, max_iter=300)),
    "cpu": BookScale("cpu", study_scale="cpu", live_steps=150, teaching_steps=80,
                     own_object=OwnObjectDemo(benchmark="cpu", preset="cpu", steps=150, test_images=20)),
}
