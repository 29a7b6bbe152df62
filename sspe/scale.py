"""The scale switch of the companion: the one place that reads ``SSPE_QUICK`` and ``SSPE_DATA``,
and the sizes of the book's live demonstrations at each scale (:data:`BOOK_SCALES`).

Not a section of the paper: the paper trains at one scale (Sec. 3.1, 640 x 480, 300 epochs). The
companion runs at three (``tiny``, ``cpu``, ``paper``; see ``sspe.config``). The book and the tests
choose between the first two with one environment variable:

* ``SSPE_QUICK=1`` selects the ``tiny`` scale (CI executes every chapter in minutes);
  unset, empty or ``0`` selects ``cpu``, the book's embedded default. Any other value is an error,
  so a typo never silently builds at the wrong scale (the Makefile tests for exactly ``1`` too).
* ``SSPE_DATA`` is the root of the synthetic benchmark (a BOP folder written by
  ``data_scripts/make_synthetic.py``). Unset, it defaults to ``data/synth/<scale>`` in the
  repository checkout. A relative path is taken relative to the current working directory.

Notebooks call these functions instead of reading the environment or holding numbers themselves:

>>> from sspe import scale
>>> scale.scale_name()  # with SSPE_QUICK=1 in the environment
'tiny'
>>> scale.data_root()  # doctest: +SKIP
PosixPath('/home/me/sspe-ours/data/synth/tiny')
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["QUICK_ENV", "DATA_ENV", "COMPLETE_MARKER", "is_quick", "scale_name", "data_root", "DemoSettings",
           "TsneSettings", "TrainingDemo", "OwnObjectDemo", "BookScale", "BOOK_SCALES", "book_scale"]

#: Environment variable that selects the tiny scale when set to ``1``.
QUICK_ENV = "SSPE_QUICK"
#: Environment variable that overrides the synthetic benchmark's root folder.
DATA_ENV = "SSPE_DATA"
#: File that ``make_synthetic.py`` writes last; its presence marks a complete benchmark.
COMPLETE_MARKER = ".complete"

_QUICK_VALUES = {"1": True, "0": False, "": False}


def is_quick() -> bool:
    """Whether the tiny (CI) scale is selected.

    Returns:
        True when ``SSPE_QUICK`` is ``1``; False when it is unset, empty or ``0``.

    Raises:
        ValueError: ``SSPE_QUICK`` holds any other value.
    """
    value = os.environ.get(QUICK_ENV, "").strip()
    if value not in _QUICK_VALUES:
        raise ValueError(f"expected {QUICK_ENV} to be '1' (tiny scale) or '0'/unset (cpu scale), got {value!r}")
    return _QUICK_VALUES[value]


def scale_name() -> str:
    """The name of the selected scale: ``"tiny"`` under ``SSPE_QUICK=1``, else ``"cpu"``."""
    return "tiny" if is_quick() else "cpu"


def _repository_root() -> Path:
    """The checkout that holds this package (the project installs it editable)."""
    root = Path(__file__).resolve().parents[1]
    if not (root / "pyproject.toml").is_file():
        raise FileNotFoundError(
            f"sspe is not installed from a repository checkout (no pyproject.toml in {root}), so the "
            f"default data folder data/synth/<scale> has no anchor: set {DATA_ENV} to the benchmark root"
        )
    return root


def data_root(check: bool = True) -> Path:
    """Root folder of the synthetic benchmark for the selected scale.

    Args:
        check: when True, require a complete benchmark there (its ``.complete`` marker).

    Returns:
        Absolute path: ``$SSPE_DATA`` when set, else ``<repository>/data/synth/<scale>``.

    Raises:
        FileNotFoundError: ``check`` is True and the folder or its ``.complete`` marker is missing;
            the message gives the command that creates it.
        ValueError: ``SSPE_QUICK`` is invalid (see :func:`is_quick`).
    """
    scale = scale_name()
    override = os.environ.get(DATA_ENV, "").strip()
    if override:
        root = Path(override).expanduser().resolve()
    else:
        root = _repository_root() / "data" / "synth" / scale
    if check and not (root / COMPLETE_MARKER).is_file():
        make = "SSPE_QUICK=1 make data" if scale == "tiny" else "make data"
        state = "is incomplete (no .complete marker)" if root.is_dir() else "does not exist"
        source = f"{DATA_ENV}={override}" if override else f"default for scale {scale!r}"
        raise FileNotFoundError(
            f"synthetic benchmark folder {root} ({source}) {state}; create it with `{make}` or "
            f"`python data_scripts/make_synthetic.py --preset {scale} --out {root}`"
        )
    return root


# --------------------------------------------------------------------------- the book's demonstrations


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
    (:mod:`sspe.data.synthetic.presets`), the training preset and the steps of its live run, and the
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
        study_scale: the :mod:`sspe.experiments.scales` scale whose results the chapters read.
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


def book_scale(name: str | None = None) -> BookScale:
    """The demonstration sizes of scale ``name`` (default: the selected one, :func:`scale_name`)."""
    name = scale_name() if name is None else name
    if name not in BOOK_SCALES:
        raise ValueError(f"expected a book scale in {list(BOOK_SCALES)}, got {name!r}")
    return BOOK_SCALES[name]
