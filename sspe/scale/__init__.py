"""The scales of the companion: the one place where the size of anything is defined, and the one
reader of ``SSPE_QUICK`` and ``SSPE_DATA``.

Not a section of the paper: the paper trains at one scale (Sec. 3.1, 640 x 480, 300 epochs). The
companion has one vocabulary of scales, ``tiny`` (CI: every code path in seconds), ``cpu`` (the
book's embedded default on 2 cores) and ``paper`` (the paper's sizes, for GPUs), plus ``cpu-e2e``
(the end-to-end recipe that learns on 2 cores) where training needs it. One module per concern
holds a small table keyed by those names:

=====================  =====================================================  ==========================
module                 what it sizes                                          scales
=====================  =====================================================  ==========================
:mod:`.training`       a training run: section overrides of the defaults       tiny, cpu, cpu-e2e, paper
:mod:`.data`           the synthetic benchmark (:class:`SynthPreset`)          tiny, cpu, paper
:mod:`.studies`        the studies' grids and budgets (:class:`StudyScale`)    tiny, cpu, cpu-long,
                                                                               cpu-e2e, gpu
:mod:`.book`           the book's live demonstrations (:class:`BookScale`)     tiny, cpu
=====================  =====================================================  ==========================

The book and the tests choose between ``tiny`` and ``cpu`` with one environment variable:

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
>>> scale.book_scale().live_steps  # doctest: +SKIP
300
"""

from __future__ import annotations

import os
from pathlib import Path

from sspe.scale.book import BOOK_SCALES, BookScale, DemoSettings, OwnObjectDemo, TrainingDemo, TsneSettings
from sspe.scale.table import lookup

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
    root = Path(__file__).resolve().parents[2]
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


def book_scale(name: str | None = None) -> BookScale:
    """The demonstration sizes of scale ``name`` (default: the selected one, :func:`scale_name`)."""
    return lookup(BOOK_SCALES, scale_name() if name is None else name, "book scale")
