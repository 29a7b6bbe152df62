"""The BOP challenge's pose errors, MSSD and MSPD, and their average recalls (AR).

Not a section of the paper (which reports ADD(-S), :mod:`sspe.metrics`): the measures of the BOP
challenge (Hodan et al., "BOP Challenge 2020 on 6D Object Localization", ECCV workshops 2020), as
the BOP toolkit defines them (``bop_toolkit_lib.pose_error.mssd`` / ``mspd``,
``misc.get_symmetry_transformations``, ``scripts/eval_bop19_pose.py``), so that a model trained here
can be compared with the BOP leaderboard:

* The symmetry set S of an object (:func:`symmetry_transformations`) holds the identity, the 4 x 4
  ``symmetries_discrete`` of ``models_info.json`` (row-major, t in mm) and, for each
  ``symmetries_continuous`` entry (``axis``, ``offset`` in mm), rotations about that axis through
  ``offset`` by multiples of 2 pi / ceil(pi / 0.01) (no vertex travels more than 1 % of the
  diameter between two steps), each combined with every discrete one: ``R = R_c R_d``,
  ``t = R_c t_d + t_c``.
* MSSD (Maximum Symmetry-Aware Surface Distance, mm):
  ``min_{S in S} max_{x in M} || (R_e x + t_e) - (R_g (R_S x + t_S) + t_g) ||``.
* MSPD (Maximum Symmetry-Aware Projection Distance, px): the same with both point sets projected
  by K.
* AR: the recall at each threshold, averaged over the thresholds: MSSD below 0.05, 0.10, ..., 0.50
  of the diameter (:data:`MSSD_THRESHOLDS`), MSPD below 5r, 10r, ..., 50r px with r = image width
  / 640 (:data:`MSPD_THRESHOLDS_PX`); an estimate is correct when its error is below the threshold
  (strictly); a missing estimate is a failure at every threshold. The challenge's AR also averages
  AR_VSD, which needs depth rendering and is not computed here (the evaluation reports AR_MSSD,
  AR_MSPD and their mean, named as such).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from sspe.geometry import project_points

__all__ = ["MAX_SYM_DISC_STEP", "MSSD_THRESHOLDS", "MSPD_THRESHOLDS_PX", "symmetry_transformations", "mssd", "mspd",
           "average_recall", "bop_errors", "bop_summary"]

#: The toolkit's default: a vertex travels at most this fraction of the diameter between two
#: discretised steps of a continuous symmetry.
MAX_SYM_DISC_STEP = 0.01
#: MSSD thresholds as fractions of the object's diameter (the challenge's 0.05:0.05:0.5).
MSSD_THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: MSPD thresholds in pixels at an image width of 640 (the challenge's 5:5:50).
MSPD_THRESHOLDS_PX = tuple(float(5 * k) for k in range(1, 11))
_CHUNK = 64  # symmetries per vectorised block (bounds the (S, N, 3) arrays)


def _axis_rotation(angle: float, axis: np.ndarray) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about ``axis`` (Rodrigues' formula; the axis is normalised)."""
    a = axis / np.linalg.norm(axis)
    cross = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return math.cos(angle) * np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * np.outer(a, a)


def symmetry_transformations(info: Mapping, max_sym_disc_step: float = MAX_SYM_DISC_STEP) -> tuple[np.ndarray, np.ndarray]:
    """The symmetry set of an object's ``models_info.json`` entry (module docstring).

    Returns:
        ``(R, t)``: (S, 3, 3) rotations and (S, 3) translations in mm, the identity first.

    Raises:
        ValueError: a malformed ``symmetries_discrete`` (16 numbers each, a rotation block) or
            ``symmetries_continuous`` entry (``axis`` 3 numbers not all zero, ``offset`` 3 numbers).
    """
    if not 0 < max_sym_disc_step <= 1:
        raise ValueError(f"expected max_sym_disc_step in (0, 1], got {max_sym_disc_step}")
    disc = [(np.eye(3), np.zeros(3))]
    for k, sym in enumerate(info.get("symmetries_discrete") or []):
        m = np.asarray(sym, dtype=np.float64)
        if m.size != 16 or not np.isfinite(m).all():
            raise ValueError(f"symmetries_discrete[{k}]: expected 16 finite numbers (a 4 x 4 row-major transform)")
        m = m.reshape(4, 4)
        if not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError(f"symmetries_discrete[{k}]: its 3 x 3 block is not a rotation")
        disc.append((m[:3, :3], m[:3, 3]))
    cont = []
    for k, sym in enumerate(info.get("symmetries_continuous") or []):
        axis = np.asarray(sym.get("axis", ()), np.float64) if isinstance(sym, Mapping) else np.zeros(0)
        offset = np.asarray(sym.get("offset", ()), np.float64) if isinstance(sym, Mapping) else np.zeros(0)
        if axis.shape != (3,) or offset.shape != (3,) or not np.linalg.norm(axis) > 0:
            raise ValueError(f"symmetries_continuous[{k}]: expected 'axis' (3 numbers, not all zero) and 'offset' "
                             f"(3 numbers), got {sym!r}")
        steps = int(math.ceil(math.pi / max_sym_disc_step))
        for i in range(steps):  # i = 0 is the identity, as in the toolkit
            R = _axis_rotation(i * 2.0 * math.pi / steps, axis)
            cont.append((R, offset - R @ offset))
    pairs = [(Rc @ Rd, Rc @ td + tc) for Rd, td in disc for Rc, tc in cont] if cont else disc
    return np.stack([R for R, _ in pairs]), np.stack([t for _, t in pairs])


def _inputs(points, R_est, t_est, R_gt, t_gt, syms):
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"expected points of shape (N, 3) with N >= 1, got {p.shape}")
    poses = []
    for name, R, t in (("est", R_est, t_est), ("gt", R_gt, t_gt)):
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"expected R_{name} (3, 3) and t_{name} (3,), got {R.shape} and {t.shape}")
        poses.append((R, t))
    sym_R, sym_t = (np.asarray(a, np.float64) for a in syms)
    if sym_R.ndim != 3 or sym_R.shape[1:] != (3, 3) or sym_t.shape != (len(sym_R), 3) or not len(sym_R):
        raise ValueError(f"expected syms as (R (S, 3, 3), t (S, 3)) with S >= 1, got {sym_R.shape} and {sym_t.shape}")
    return p, poses[0], poses[1], sym_R, sym_t


def _symmetric_gt(R_gt, t_gt, sym_R, sym_t):
    """(S, 3, 3), (S, 3): the ground-truth pose composed with each symmetry, ``R_g R_S``, ``R_g t_S + t_g``."""
    return R_gt @ sym_R, sym_t @ R_gt.T + t_gt


def mssd(points: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, syms) -> float:
    """MSSD in the units of ``points`` (mm): module docstring.

    Args:
        points: (N, 3) model points; R_*: (3, 3); t_*: (3,) (model to camera).
        syms: ``(R (S, 3, 3), t (S, 3))`` of :func:`symmetry_transformations`.
    """
    p, (R_e, t_e), (R_g, t_g), sym_R, sym_t = _inputs(points, R_est, t_est, R_gt, t_gt, syms)
    est = p @ R_e.T + t_e  # (N, 3)
    best = math.inf
    for s in range(0, len(sym_R), _CHUNK):
        R, t = _symmetric_gt(R_g, t_g, sym_R[s:s + _CHUNK], sym_t[s:s + _CHUNK])
        gt = np.einsum("sij,nj->sni", R, p) + t[:, None]  # (s, N, 3)
        best = min(best, float(np.linalg.norm(est - gt, axis=-1).max(axis=1).min()))
    return best


def mspd(points: Any, K: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, syms) -> float:
    """MSPD in pixels (module docstring); a point behind the camera makes a symmetry's distance
    infinite. Arguments as :func:`mssd`, and K (3, 3)."""
    p, (R_e, t_e), (R_g, t_g), sym_R, sym_t = _inputs(points, R_est, t_est, R_gt, t_gt, syms)
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), got {K.shape}")
    est = project_points(p, K, R_e, t_e)  # (N, 2)
    best = math.inf
    for s in range(0, len(sym_R), _CHUNK):
        R, t = _symmetric_gt(R_g, t_g, sym_R[s:s + _CHUNK], sym_t[s:s + _CHUNK])
        gt = project_points(p, K, R, t)  # (s, N, 2)
        d = np.linalg.norm(est - gt, axis=-1)  # (s, N)
        d = np.where(np.isnan(d), np.inf, d)
        best = min(best, float(d.max(axis=1).min()))
    return best


def average_recall(errors: Iterable[float | None], thresholds: Iterable[float]) -> float | None:
    """Percent: the fraction of ``errors`` strictly below each threshold, averaged over the
    thresholds; None (a missing estimate) and inf count as failures. None without errors."""
    e = np.array([math.inf if x is None else float(x) for x in errors], dtype=np.float64)
    th = np.asarray(list(thresholds), dtype=np.float64)
    if np.isnan(e).any():
        raise ValueError("expected errors as numbers, inf or None, got NaN")
    if not len(th) or not (np.isfinite(th).all() and (th > 0).all()):
        raise ValueError(f"expected positive finite thresholds, got {th.tolist()}")
    if not len(e):
        return None
    return 100.0 * float(np.mean(e[None, :] < th[:, None]))


def bop_errors(points: Any, K: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, syms) -> dict[str, float | None]:
    """``{"mssd_mm", "mspd_px"}`` of one estimate (None where not finite), the per-image fields of
    :mod:`sspe.results`."""
    values = {"mssd_mm": mssd(points, R_est, t_est, R_gt, t_gt, syms),
              "mspd_px": mspd(points, K, R_est, t_est, R_gt, t_gt, syms)}
    return {k: v if math.isfinite(v) else None for k, v in values.items()}


def bop_summary(records: Iterable[Mapping[str, Any]], diameter: float, image_width: int) -> dict[str, float | None]:
    """``ar_mssd``, ``ar_mspd`` (percent) and their mean ``ar_mssd_mspd`` over per-image records
    with ``mssd_mm``, ``mspd_px`` (None or a missing key, e.g. an invalid estimate: a failure).

    Args:
        diameter: the object's diameter (mm), the scale of :data:`MSSD_THRESHOLDS`.
        image_width: pixels, the scale r = width / 640 of :data:`MSPD_THRESHOLDS_PX`.
    """
    if not (math.isfinite(diameter) and diameter > 0) or not image_width > 0:
        raise ValueError(f"expected a positive diameter and image width, got {diameter} and {image_width}")
    records = list(records)
    r = image_width / 640.0
    ar_mssd = average_recall([x.get("mssd_mm") for x in records], [f * diameter for f in MSSD_THRESHOLDS])
    ar_mspd = average_recall([x.get("mspd_px") for x in records], [th * r for th in MSPD_THRESHOLDS_PX])
    mean = None if ar_mssd is None else (ar_mssd + ar_mspd) / 2.0
    return {"ar_mssd": ar_mssd, "ar_mspd": ar_mspd, "ar_mssd_mspd": mean}
