"""How long each chapter of the book takes to execute: the record ``scripts/build_book.py`` writes.

    python scripts/build_book.py --record-times book/results/bench/chapters_default.json
    python scripts/build_book.py --quick --record-times book/results/bench/chapters_quick.json

A successful build times each chapter from the start to the end of its execution (myst-nb runs
them one after another, each in a fresh kernel); :func:`chapter_times_record` turns those times
into the result file that the install page reads (:func:`read_chapter_times`), with the scale, the
whole build's wall time and provenance (command, commit, hardware). Not a benchmark to run on its
own: the build is the measurement.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["KIND", "chapter_times_record", "read_chapter_times"]

#: The ``kind`` of a chapter-times record.
KIND = "chapter-times"


def chapter_times_record(executed: Mapping[str, float], scale: str, total_s: float,
                         command: Sequence[str]) -> dict:
    """The record of one build: ``{"kind", "scale", "chapters": {docname: seconds}, "total_s", "provenance"}``.

    Args:
        executed: docname -> seconds of each executed chapter (``BuildResult.executed``), > 0.
        scale: the scale the chapters ran at (``"cpu"`` for ``make book``, ``"tiny"`` with ``--quick``).
        total_s: wall time of the whole build, seconds (execution and the HTML).
        command: the build's command line (recorded in the provenance).
    """
    from sspe.provenance import provenance

    if not executed:
        raise ValueError("expected the executed chapters' times, got none (did the build execute any chapter?)")
    bad = {k: v for k, v in executed.items() if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0)}
    if bad:
        raise ValueError(f"expected chapter times in seconds >= 0, got {bad}")
    if not (math.isfinite(total_s) and total_s > 0):
        raise ValueError(f"expected total_s > 0 seconds, got {total_s!r}")
    if not scale:
        raise ValueError("expected the scale's name, got an empty string")
    return {"kind": KIND, "scale": str(scale), "chapters": {k: round(float(v), 1) for k, v in executed.items()},
            "total_s": round(float(total_s), 1), "provenance": provenance(list(command))}


def read_chapter_times(path: str | Path) -> dict | None:
    """A chapter-times record, or None where the file does not exist (that build was not timed)."""
    from sspe.provenance import read_json

    path = Path(path)
    if not path.exists():
        return None
    record = read_json(path, f"{path} does not exist")
    if record.get("kind") != KIND or not isinstance(record.get("chapters"), dict):
        raise ValueError(f"{path}: expected a {KIND!r} record (sspe.bench.book), got kind {record.get('kind')!r}")
    return record
