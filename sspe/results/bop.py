"""The BOP challenge's results file (``--bop-csv`` of :mod:`sspe.evaluate`).

Not a section of the paper: the format the BOP toolkit scores (``bop_toolkit_lib.inout.
load_bop_results``, version ``bop19``), one row per pose estimate with the header
``scene_id,im_id,obj_id,score,R,t,time``: ``R`` the 9 numbers of the rotation (model to camera),
row-major, space-separated; ``t`` the 3 numbers of the translation in mm, space-separated;
``time`` the seconds the method spent on the image (the same for every estimate of an image), and
``score`` its confidence. Rows come from one method of an evaluation's per-image records
(``R_est``, ``t_est_mm``, ``score``, :class:`sspe.results.ImageRecord`); an instance without a
valid estimate has no row (the toolkit counts it as missed). The toolkit wants the file named
``METHOD_DATASET-SPLIT.csv`` (no underscore in METHOD); the name is the caller's.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from sspe.atomic import atomic_write_text
from sspe.results.schema import Evaluation

__all__ = ["BOP_COLUMNS", "bop_rows", "write_bop_csv"]

#: The header of a BOP results file.
BOP_COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def bop_rows(evaluation: Evaluation, method: str | None = None) -> list[dict]:
    """The rows of ``method`` (default: the evaluation's first, the variant's own) as dicts of
    :data:`BOP_COLUMNS` (strings as the file holds them).

    Raises:
        ValueError: no such method, or records without the estimate (files written before the
            estimates were recorded; evaluate again).
    """
    name = next(iter(evaluation.methods)) if method is None else method
    if name not in evaluation.methods:
        raise ValueError(f"--bop-method {name!r}: the evaluation has the methods {list(evaluation.methods)}")
    rows = []
    for i, r in enumerate(evaluation.methods[name].per_image):
        if not r.valid:
            continue
        if r.R_est is None or r.t_est_mm is None or len(r.R_est) != 9 or len(r.t_est_mm) != 3:
            raise ValueError(f"method {name!r} record {i} (scene {r.scene_id}, image {r.im_id}) has no estimate "
                             "(R_est, 9 numbers; t_est_mm, 3): evaluate again with this version")
        seconds = sum(v for k, v in r.extra.items() if k.startswith("time_") and isinstance(v, (int, float)))
        rows.append({"scene_id": str(r.scene_id), "im_id": str(r.im_id), "obj_id": str(evaluation.obj_id),
                     "score": repr(float(1.0 if r.score is None else r.score)), "R": _numbers(r.R_est),
                     "t": _numbers(r.t_est_mm), "time": repr(float(seconds) if seconds > 0 else -1.0)})
    return rows


def write_bop_csv(path: str | os.PathLike, evaluation: Evaluation, method: str | None = None) -> Path:
    """Write :func:`bop_rows` as a BOP results file, atomically; returns the path."""
    rows = bop_rows(evaluation, method)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=BOP_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, text.getvalue())
