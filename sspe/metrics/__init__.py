"""Pose-accuracy metrics of the paper's evaluation (Sec. 3.2): ADD(-S) at 10 % of the diameter.

ADD (Hinterstoisser et al.) is the mean distance between the model points transformed by the estimated
and by the ground-truth pose; ADD-S (Xiang et al., PoseCNN), used for the symmetric objects (eggbox and
glue, marked * in the paper's tables), replaces the point-to-same-point distance by the distance to the
nearest estimated point. A pose is correct when the error is below 10 % of the object diameter; the
paper reports the percentage of correct poses (recall). The 2D projection metric (mean reprojection
distance below 5 px) and rotation / translation errors are reported as diagnostics.

All functions work in numpy float64 and in the units of their inputs (mm for BOP data, pixels for
projections). Poses map model to camera coordinates, ``X_c = R X_m + t``.

The BOP challenge's measures (MSSD, MSPD with the symmetries of ``models_info.json``, VSD on depth
maps, and their average recalls) are in :mod:`sspe.metrics.bop`, importable from here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from sspe.data.linemod import SYMMETRIC_OBJECT_IDS
from sspe.metrics.bop import (MSPD_THRESHOLDS_PX, MSSD_THRESHOLDS, VSD_DELTA, VSD_TAUS, VSD_THRESHOLDS, average_recall,
                              bop_errors, bop_summary, mspd, mssd, symmetry_transformations, vsd, vsd_average_recall)

__all__ = [
    "add",
    "add_s",
    "proj_2d",
    "rotation_error_deg",
    "translation_error",
    "translation_error_parts",
    "pose_record",
    "method_summary",
    "ADD_THRESHOLD",
    "PROJ2D_THRESHOLD_PX",
    "is_correct_add",
    "is_correct_proj2d",
    "recall_summary",
    "mssd",
    "mspd",
    "symmetry_transformations",
    "average_recall",
    "bop_errors",
    "bop_summary",
    "MSSD_THRESHOLDS",
    "MSPD_THRESHOLDS_PX", "vsd", "vsd_average_recall", "VSD_TAUS", "VSD_THRESHOLDS", "VSD_DELTA",
]


# --------------------------------------------------------------------------- input checks


#: The paper's success criterion (Section 3.3): ADD(-S) below 10 % of the object's diameter.
ADD_THRESHOLD = 0.1
#: The 2D projection criterion reported beside it: mean reprojection error below 5 px.
PROJ2D_THRESHOLD_PX = 5.0


def _array(x: Any, name: str) -> np.ndarray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"expected {name} as a numeric array, got {type(x).__name__}") from err


def _points(points: Any) -> np.ndarray:
    p = _array(points, "points")
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ValueError(f"expected points of shape (N, 3) with N >= 1, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("expected finite points, got non-finite coordinates")
    return p


def _rotation(R: Any, name: str) -> np.ndarray:
    r = _array(R, name)
    if r.shape != (3, 3):
        raise ValueError(f"expected {name} of shape (3, 3), got {r.shape}")
    return r


def _estimate_and_truth(est: Any, gt: Any, parse, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(parse(est), parse(gt))``, or None when the estimate is not finite (an infinite error).

    Raises:
        ValueError: a wrong shape (from ``parse``) or a non-finite ground truth ``<name>_gt``.
    """
    e, g = parse(est, f"{name}_est"), parse(gt, f"{name}_gt")
    if not np.isfinite(g).all():
        raise ValueError(f"expected a finite {name}_gt, got non-finite entries")
    return (e, g) if np.isfinite(e).all() else None


def _translation(t: Any, name: str) -> np.ndarray:
    v = _array(t, name)
    if v.shape not in ((3,), (3, 1), (1, 3)):
        raise ValueError(f"expected {name} of shape (3,) or (3, 1), got {v.shape}")
    return v.reshape(3)


def _pose(R: Any, t: Any, which: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """Checked pose; the bool says whether it is finite."""
    R = _rotation(R, f"R_{which}")
    t = _translation(t, f"t_{which}")
    finite = bool(np.isfinite(R).all() and np.isfinite(t).all())
    if which == "gt" and not finite:
        raise ValueError("expected a finite ground-truth pose (R_gt, t_gt), got non-finite entries")
    return R, t, finite


def _transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ R.T + t  # (N, 3)


# --------------------------------------------------------------------------- errors


def add(points: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any) -> float:
    """ADD: mean distance between corresponding model points under the two poses.

    ``ADD = 1/N sum_j || (R_est p_j + t_est) - (R_gt p_j + t_gt) ||``.

    Args:
        points: (N, 3) model points, e.g. mm.
        R_est: (3, 3) estimated rotation. t_est: (3,) or (3, 1) estimated translation, units of points.
        R_gt: (3, 3) ground-truth rotation. t_gt: (3,) or (3, 1) ground-truth translation.

    Returns:
        The mean distance in the units of ``points``; ``inf`` if the estimated pose is non-finite (a
        failed prediction).

    Raises:
        ValueError: on wrong shapes or non-finite points / ground truth.
    """
    p = _points(points)
    R_e, t_e, ok = _pose(R_est, t_est, "est")
    R_g, t_g, _ = _pose(R_gt, t_gt, "gt")
    if not ok:
        return float("inf")
    return float(np.linalg.norm(_transform(p, R_e, t_e) - _transform(p, R_g, t_g), axis=1).mean())


def add_s(points: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any) -> float:
    """ADD-S: mean distance from each ground-truth-posed point to the nearest estimated-posed point.

    ``ADD-S = 1/N sum_j min_k || (R_gt p_j + t_gt) - (R_est p_k + t_est) ||`` (exact nearest
    neighbours with a k-d tree). Insensitive to the object's symmetries; always ``<= add``.

    Args:
        points: (N, 3) model points, e.g. mm.
        R_est, t_est, R_gt, t_gt: as in :func:`add`.

    Returns:
        The mean nearest-neighbour distance in the units of ``points``; ``inf`` for a non-finite
        estimated pose.

    Raises:
        ValueError: on wrong shapes or non-finite points / ground truth.
    """
    p = _points(points)
    R_e, t_e, ok = _pose(R_est, t_est, "est")
    R_g, t_g, _ = _pose(R_gt, t_gt, "gt")
    if not ok:
        return float("inf")
    distances, _ = cKDTree(_transform(p, R_e, t_e)).query(_transform(p, R_g, t_g), k=1)
    return float(np.mean(distances))


def proj_2d(points: Any, K: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any) -> float:
    """2D projection error: mean pixel distance between the model points projected with both poses.

    Args:
        points: (N, 3) model points, e.g. mm.
        K: (3, 3) camera matrix (pixels).
        R_est, t_est, R_gt, t_gt: as in :func:`add`.

    Returns:
        The mean reprojection distance in pixels; ``inf`` if the estimated pose is non-finite or puts
        a model point at or behind the camera plane (depth <= 0).

    Raises:
        ValueError: on wrong shapes, non-finite inputs other than the estimate, or a ground-truth
            pose that puts model points at or behind the camera plane.
    """
    p = _points(points)
    K = _rotation(K, "K")
    if not np.isfinite(K).all():
        raise ValueError("expected a finite camera matrix K, got non-finite entries")
    R_e, t_e, ok = _pose(R_est, t_est, "est")
    R_g, t_g, _ = _pose(R_gt, t_gt, "gt")
    x_gt = _transform(p, R_g, t_g)  # (N, 3) camera coordinates
    if not (x_gt[:, 2] > 0).all():
        raise ValueError("expected the ground-truth pose to put all points in front of the camera "
                         f"(depth > 0), got a minimum depth of {x_gt[:, 2].min():.6g}")
    if not ok:
        return float("inf")
    x_est = _transform(p, R_e, t_e)
    if not (x_est[:, 2] > 0).all():
        return float("inf")
    h_gt, h_est = x_gt @ K.T, x_est @ K.T  # (N, 3) homogeneous pixels
    uv_gt = h_gt[:, :2] / h_gt[:, 2:]
    uv_est = h_est[:, :2] / h_est[:, 2:]
    return float(np.linalg.norm(uv_est - uv_gt, axis=1).mean())


def rotation_error_deg(R_est: Any, R_gt: Any) -> float:
    """Geodesic angle between two rotations, degrees: ``arccos((tr(R_est^T R_gt) - 1) / 2)``.

    The arccos argument is clipped to [-1, 1] against rounding. Returns ``inf`` for a non-finite
    estimate.

    Args:
        R_est: (3, 3) estimated rotation. R_gt: (3, 3) ground-truth rotation.

    Raises:
        ValueError: on wrong shapes or a non-finite ``R_gt``.
    """
    pair = _estimate_and_truth(R_est, R_gt, _rotation, "R")
    if pair is None:
        return float("inf")
    R_e, R_g = pair
    cos = np.clip((np.trace(R_e.T @ R_g) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def translation_error(t_est: Any, t_gt: Any) -> float:
    """Euclidean distance between two translations, in their units (mm for BOP); ``inf`` for a
    non-finite estimate.

    Args:
        t_est: (3,) or (3, 1) estimated translation. t_gt: (3,) or (3, 1) ground-truth translation.

    Raises:
        ValueError: on wrong shapes or a non-finite ``t_gt``.
    """
    pair = _estimate_and_truth(t_est, t_gt, _translation, "t")
    if pair is None:
        return float("inf")
    return float(np.linalg.norm(pair[0] - pair[1]))


# --------------------------------------------------------------------------- correctness and recall


def translation_error_parts(t_est: Any, t_gt: Any) -> tuple[float, float]:
    """The translation error split along the true viewing ray (depth) and across it (lateral, the
    image-plane part), in the translations' units: ``(|dot(e, r)|, |e - dot(e, r) r|)``,
    ``e = t_est - t_gt``, ``r = t_gt / |t_gt|``. ``(inf, inf)`` for a non-finite estimate.

    Args:
        t_est: (3,) or (3, 1) estimated translation. t_gt: (3,) or (3, 1) ground-truth translation
            (not zero: it defines the ray).
    """
    pair = _estimate_and_truth(t_est, t_gt, _translation, "t")
    if pair is None:
        return float("inf"), float("inf")
    e, t = pair[0] - pair[1], pair[1]
    norm = float(np.linalg.norm(t))
    if not norm > 0:
        raise ValueError("expected a non-zero t_gt (it defines the viewing ray)")
    r = t / norm
    along = float(e @ r)
    return abs(along), float(np.linalg.norm(e - along * r))


def _errors(error: Any, name: str) -> np.ndarray:
    e = _array(error, name)
    if np.isnan(e).any():
        raise ValueError(f"expected {name} as numbers or inf (failed predictions), got NaN")
    if (e < 0).any():
        raise ValueError(f"expected non-negative {name}, got {e.min()}")
    return e


def is_correct_add(error: Any, diameter: Any, threshold: float = ADD_THRESHOLD) -> bool | np.ndarray:
    """Whether ADD(-S) errors are below ``threshold`` times the diameter (ADD0.1d: 10 %).

    Args:
        error: scalar or array of ADD(-S) errors, units of ``diameter``; ``inf`` marks a failure.
        diameter: object diameter (scalar or broadcastable array), same units, > 0.
        threshold: fraction of the diameter.

    Returns:
        A bool for scalar inputs, else a bool array (strict ``error < threshold * diameter``).
    """
    e = _errors(error, "error")
    d = _array(diameter, "diameter")
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise ValueError(f"expected a positive finite diameter, got {diameter!r}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"expected a positive threshold, got {threshold!r}")
    correct = e < threshold * d
    return bool(correct) if correct.ndim == 0 else correct


def is_correct_proj2d(error_px: Any, threshold: float = PROJ2D_THRESHOLD_PX) -> bool | np.ndarray:
    """Whether 2D projection errors are below ``threshold`` pixels (strict), scalar or array."""
    e = _errors(error_px, "error_px")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"expected a positive threshold in pixels, got {threshold!r}")
    correct = e < threshold
    return bool(correct) if correct.ndim == 0 else correct


def _record_value(record: Mapping[str, Any], key: str, index: int) -> float:
    if key not in record:
        raise ValueError(f"record {index} (obj_id {record.get('obj_id')!r}) has no {key!r}; "
                         f"keys present: {sorted(record)}")
    return float(_errors(record[key], f"record {index} {key!r}"))


def recall_summary(
    records: Iterable[Mapping[str, Any]],
    symmetric_ids: Iterable[int] | None = None,
    add_threshold: float = ADD_THRESHOLD,
    proj2d_threshold: float = PROJ2D_THRESHOLD_PX,
) -> dict[str, Any]:
    """Summarise per-image errors into per-object and mean recall percentages (the paper's tables).

    Each record is one evaluated object instance, a mapping with:

    * ``obj_id``: int object id.
    * ``diameter``: object diameter, units of the errors (mm), > 0.
    * ``add``: ADD error, needed for asymmetric objects; ``add_s``: ADD-S error, needed for
      symmetric ones (a record may carry both; only the one the object's metric uses is read).
    * ``proj2d_error`` (optional): 2D projection error in pixels. If one record of an object has it,
      all that object's records must.

    An invalid prediction (empty mask, failed PnP, ...) stays in the list with its errors set to
    ``inf``: it counts as a failure and as ``n_invalid``. NaN errors are rejected.

    Args:
        records: the per-image records.
        symmetric_ids: ids scored with ADD-S; default ``sspe.data.linemod.SYMMETRIC_OBJECT_IDS``.
        add_threshold: ADD(-S) threshold as a fraction of the diameter (0.1 = ADD0.1d).
        proj2d_threshold: 2D projection threshold in pixels.

    Returns:
        A dict with
        ``per_object``: ``{obj_id: {"metric": "ADD" | "ADD-S", "n": int, "n_correct": int,
        "n_invalid": int, "recall": percent, "proj2d_recall": percent or None}}``, sorted by id;
        ``mean_recall``: mean of the per-object recalls (each object weighs the same, as the paper's
        average column), None without records; ``mean_proj2d_recall``: the same over the objects that
        have 2D errors, or None; ``metric``: ``{obj_id: "ADD" | "ADD-S"}``; ``n_records``; and
        ``add_threshold``, ``proj2d_threshold``, ``symmetric_ids`` (sorted list) as used.

    >>> s = recall_summary([{"obj_id": 1, "diameter": 100.0, "add": 5.0},
    ...                     {"obj_id": 1, "diameter": 100.0, "add": float("inf")}])
    >>> s["per_object"][1]["recall"], s["per_object"][1]["n_invalid"]
    (50.0, 1)
    """
    symmetric = frozenset(int(i) for i in (SYMMETRIC_OBJECT_IDS if symmetric_ids is None else symmetric_ids))
    groups: dict[int, list[tuple[int, Mapping[str, Any]]]] = {}
    for index, record in enumerate(records):
        if not isinstance(record, Mapping) or "obj_id" not in record or "diameter" not in record:
            raise ValueError(f"expected record {index} as a mapping with 'obj_id' and 'diameter', "
                             f"got {record!r}")
        groups.setdefault(int(record["obj_id"]), []).append((index, record))

    per_object: dict[int, dict[str, Any]] = {}
    for obj_id in sorted(groups):
        metric = "ADD-S" if obj_id in symmetric else "ADD"
        key = "add_s" if metric == "ADD-S" else "add"
        items = groups[obj_id]
        errors = np.array([_record_value(r, key, i) for i, r in items])
        diameters = np.array([float(r["diameter"]) for _, r in items])
        if not (np.isfinite(diameters).all() and (diameters > 0).all()):
            raise ValueError(f"expected positive finite diameters for obj_id {obj_id}, got {diameters}")
        correct = is_correct_add(errors, diameters, add_threshold)
        with_2d = [("proj2d_error" in r) for _, r in items]
        proj2d_recall = None
        if any(with_2d):
            if not all(with_2d):
                missing = [i for (i, _), has in zip(items, with_2d) if not has]
                raise ValueError(f"obj_id {obj_id}: records {missing} lack 'proj2d_error' that others "
                                 f"have; give it to all records of an object or to none")
            e2d = np.array([_record_value(r, "proj2d_error", i) for i, r in items])
            proj2d_recall = 100.0 * float(np.mean(is_correct_proj2d(e2d, proj2d_threshold)))
        per_object[obj_id] = {
            "metric": metric,
            "n": len(items),
            "n_correct": int(np.sum(correct)),
            "n_invalid": int(np.sum(np.isinf(errors))),
            "recall": 100.0 * float(np.mean(correct)),
            "proj2d_recall": proj2d_recall,
        }

    recalls = [o["recall"] for o in per_object.values()]
    recalls_2d = [o["proj2d_recall"] for o in per_object.values() if o["proj2d_recall"] is not None]
    return {
        "per_object": per_object,
        "mean_recall": float(np.mean(recalls)) if recalls else None,
        "mean_proj2d_recall": float(np.mean(recalls_2d)) if recalls_2d else None,
        "metric": {obj_id: o["metric"] for obj_id, o in per_object.items()},
        "n_records": sum(o["n"] for o in per_object.values()),
        "add_threshold": float(add_threshold),
        "proj2d_threshold": float(proj2d_threshold),
        "symmetric_ids": sorted(symmetric),
    }


# --------------------------------------------------------------------------- result files
def pose_record(points: Any, K: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, symmetric: bool,
                valid: bool = True) -> dict[str, Any]:
    """The error fields of one per-image record of :mod:`sspe.results`: ``add_error_mm`` (ADD-S
    when ``symmetric``, else ADD), ``proj2d_px``, ``rot_err_deg``, ``trans_err_mm`` and its parts
    ``depth_err_mm`` and ``lateral_err_mm`` (:func:`translation_error_parts`; valid records only;
    None where not finite) and ``valid``. An estimate that is marked invalid, missing (``R_est`` None) or not finite
    is invalid, with every error None."""
    record = {"add_error_mm": None, "proj2d_px": None, "rot_err_deg": None, "trans_err_mm": None, "valid": False}
    if not valid or R_est is None or not (np.isfinite(R_est).all() and np.isfinite(t_est).all()):
        return record
    errors = {"add_error_mm": (add_s if symmetric else add)(points, R_est, t_est, R_gt, t_gt),
              "proj2d_px": proj_2d(points, K, R_est, t_est, R_gt, t_gt),
              "rot_err_deg": rotation_error_deg(R_est, R_gt), "trans_err_mm": translation_error(t_est, t_gt)}
    errors["depth_err_mm"], errors["lateral_err_mm"] = translation_error_parts(t_est, t_gt)
    record.update({k: float(v) if math.isfinite(v) else None for k, v in errors.items()}, valid=True)
    return record


def method_summary(records: Iterable[Mapping[str, Any]], obj_id: int, diameter: float, symmetric: bool,
                   diameter_source: str = "models_info") -> dict[str, Any]:
    """The ``summary`` of one method in a results file from its per-image records (:func:`pose_record`
    fields): recalls at :data:`ADD_THRESHOLD` and :data:`PROJ2D_THRESHOLD_PX` with invalid images as
    failures (:func:`recall_summary`), the mean rotation and translation errors over the valid ones,
    and the thresholds and diameter used. Timing fields are the caller's."""
    records = list(records)
    valid = [r for r in records if r["valid"]]
    summary = {"add_recall": 0.0, "proj2d_recall": None, "metric": "ADD-S" if symmetric else "ADD",
               "n_images": len(records), "n_invalid": len(records) - len(valid),
               "mean_rot_err_deg": float(np.mean([r["rot_err_deg"] for r in valid])) if valid else None,
               "mean_trans_err_mm": float(np.mean([r["trans_err_mm"] for r in valid])) if valid else None,
               "diameter_mm": float(diameter), "diameter_source": diameter_source,
               "add_threshold": ADD_THRESHOLD, "proj2d_threshold_px": PROJ2D_THRESHOLD_PX}
    if records:
        rows = [{"obj_id": obj_id, "diameter": diameter,
                 ("add_s" if symmetric else "add"): r["add_error_mm"] if r["valid"] and r["add_error_mm"] is not None
                 else math.inf,
                 "proj2d_error": r["proj2d_px"] if r["valid"] and r["proj2d_px"] is not None else math.inf}
                for r in records]
        per = recall_summary(rows, symmetric_ids=[obj_id] if symmetric else [])["per_object"][obj_id]
        summary.update(add_recall=per["recall"], proj2d_recall=per["proj2d_recall"], n_invalid=per["n_invalid"])
    return summary
