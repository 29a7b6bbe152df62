"""A training run's ``log.jsonl``: one JSON record per optimiser step, its writer and its readers.

Each record holds ``step``, ``epoch``, ``lr``, the unweighted loss terms of Eq. (7) that the
variant computes (:data:`TERMS`; a two-phase run, ``train.pose_after_steps``, logs ``pose`` and
``triplet`` only from its second phase on), ``images_per_s``, ``time_s`` (wall seconds since the
run's start) and ``cpu_s`` (process CPU seconds). :mod:`sspe.train` writes it (:class:`LogWriter`),
cuts it back to a checkpoint's step on ``--resume`` (:func:`truncate_log`), and the studies and the
book read it (:func:`read_log`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sspe.atomic import atomic_write_text

__all__ = ["LOG_FILE", "TERMS", "LogWriter", "read_log", "truncate_log"]

LOG_FILE = "log.jsonl"
#: The loss terms a record may hold: the total and the four terms of Eq. (7).
TERMS = ("total", "seg", "vector", "pose", "triplet")


class LogWriter:
    """Appends one record per step to ``path`` (flushed, so that a killed run keeps its steps)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file = open(self.path, "a", encoding="utf-8")

    def write(self, record: dict) -> None:
        if "step" not in record:
            raise ValueError(f"a {LOG_FILE} record needs a 'step', got keys {sorted(record)}")
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def truncate_log(path: str | os.PathLike, keep_until: int) -> None:
    """Drop the records of ``path`` past step ``keep_until`` (written after the checkpoint a run
    resumes from); nothing to do when the file does not exist.

    A torn last line (the process was killed while writing it, so after the last checkpoint) is
    dropped too. Also used for ``curve.jsonl`` (:mod:`sspe.learning_curve`), whose records have a
    ``step`` as well.

    Raises:
        ValueError: another line is not a JSON record with a ``step``, naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        return
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start}); expected the run's JSON lines") from None
    kept = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            step = json.loads(line)["step"]
        except (json.JSONDecodeError, TypeError, KeyError):
            if i == len(lines) - 1:
                break  # torn by a kill mid-write
            raise ValueError(f"{path}: line {i + 1} is not a JSON record with a 'step' ({line[:60]!r}); "
                             "expected one record per optimiser step") from None
        if step <= keep_until:
            kept.append(line)
    atomic_write_text(path, "".join(ln + "\n" for ln in kept))


def read_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a run's ``log.jsonl``.

    Returns:
        {key: (S,) float64 array} for every numeric key of any record (``step``, ``lr``, the loss
        terms, ``time_s``, ``cpu_s``, ...), in step order; NaN at the steps whose record lacks the
        key (the first phase of a two-phase run has no ``pose`` or ``triplet``).

    Raises:
        FileNotFoundError: no such file. ValueError: empty, not JSON lines, or steps not increasing.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training log {path} does not exist")
    records = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: line {i + 1} is not JSON ({err})") from None
        if not isinstance(record, dict) or "step" not in record:
            raise ValueError(f"{path}: line {i + 1}: expected a JSON object with a 'step', got {line[:80]!r}")
        records.append(record)
    if not records:
        raise ValueError(f"{path}: expected at least one record, got an empty log")
    keys = list(dict.fromkeys(k for r in records for k, v in r.items()
                              if isinstance(v, (int, float)) and not isinstance(v, bool)))
    out = {k: np.array([float(r[k]) if k in r else np.nan for r in records]) for k in keys}
    if np.any(np.diff(out["step"]) <= 0):
        raise ValueError(f"{path}: expected increasing steps, got {out['step'].astype(int).tolist()[:20]}")
    return out
