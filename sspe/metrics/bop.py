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
  (strictly); a missing estimate is a failure at every threshold.
* VSD (Visible Surface Discrepancy, :func:`vsd`; ``bop_toolkit_lib.pose_error.vsd`` with
  ``visibility.py``'s ``bop19`` mode and the step cost) compares depth maps only; rendering them is
  the caller's (:func:`sspe.data.depth.render_depth`). With K the depth maps are first turned into
  distance images (distance to the camera centre, ``misc.depth_im_to_dist_im_fast``), as the
  toolkit does; without K they are compared as depth (the 2016 paper). Visibility, with tolerance
  delta (:data:`VSD_DELTA`, 15 mm): ``V_gt = D_gt > 0 and (D_gt - D_I <= delta or D_I == 0)``;
  ``V_est`` likewise from D_est, plus the pixels of ``V_gt`` where ``D_est > 0`` (an estimate behind
  the visible ground truth is compared there, not dropped). For each misalignment tolerance tau,
  ``e = 1 - #{p in V_gt & V_est : |D_est(p) - D_gt(p)| < tau} / #(V_gt | V_est)``, and 1 when the
  union is empty. VSD needs no symmetry set: it only sees the visible surface. AR_VSD
  (:func:`vsd_average_recall`) is the recall at each (tau, theta) averaged over
  tau in :data:`VSD_TAUS` x diameter and theta in :data:`VSD_THRESHOLDS` (BOP 2019-2020,
  ``vsd_normalized_by_diameter``). The challenge's AR is the mean of AR_VSD, AR_MSSD and AR_MSPD
  (``ar_bop``); without depth images only AR_MSSD, AR_MSPD and their mean are reported.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from sspe.geometry import project_points

__all__ = ["MAX_SYM_DISC_STEP", "MSSD_THRESHOLDS", "MSPD_THRESHOLDS_PX", "VSD_TAUS", "VSD_THRESHOLDS", "VSD_DELTA",
           "symmetry_transformations", "mssd", "mspd", "vsd", "average_recall", "vsd_average_recall", "bop_errors",
           "bop_summary"]

#: The toolkit's default: a vertex travels at most this fraction of the diameter between two
#: discretised steps of a continuous symmetry.
MAX_SYM_DISC_STEP = 0.01
#: MSSD thresholds as fractions of the object's diameter (the challenge's 0.05:0.05:0.5).
MSSD_THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: MSPD thresholds in pixels at an image width of 640 (the challenge's 5:5:50).
MSPD_THRESHOLDS_PX = tuple(float(5 * k) for k in range(1, 11))
#: VSD's misalignment tolerances tau as fractions of the diameter (the challenge's 0.05:0.05:0.5).
VSD_TAUS = MSSD_THRESHOLDS
#: VSD's thresholds theta on the error itself (the challenge's 0.05:0.05:0.5).
VSD_THRESHOLDS = MSSD_THRESHOLDS
#: VSD's visibility tolerance delta in mm (the challenge's value for LINEMOD and Occlusion LINEMOD).
VSD_DELTA = 15.0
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


def _depth_map(name: str, value: Any, shape: tuple | None = None) -> np.ndarray:
    d = np.asarray(value, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"expected {name} a 2-D (H, W) depth map, got shape {d.shape}")
    if shape is not None and d.shape != shape:
        raise ValueError(f"expected {name} of the shape of depth_test {shape}, got {d.shape}")
    if not (np.isfinite(d).all() and (d >= 0).all()):
        raise ValueError(f"expected {name} finite and >= 0 (0: no depth), got values in [{d.min()}, {d.max()}]")
    return d


def _distance_scale(K: Any, shape: tuple) -> np.ndarray:
    """(H, W) distance / depth of each pixel centre's ray, ``sqrt(x'^2 + y'^2 + 1)``."""
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"expected K a (3, 3) camera matrix with positive focal lengths, got {K.tolist()}")
    x = (np.arange(shape[1]) - K[0, 2]) / K[0, 0]
    y = (np.arange(shape[0]) - K[1, 2]) / K[1, 1]
    return np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


def vsd(depth_test: Any, depth_est: Any, depth_gt: Any, taus: Iterable[float], delta: float = VSD_DELTA,
        K: Any = None) -> np.ndarray:
    """The VSD error at each misalignment tolerance (module docstring), a (len(taus),) float64 array in [0, 1].

    Args:
        depth_test: (H, W) the test image's depth D_I (mm; 0 where missing).
        depth_est, depth_gt: (H, W) the model's rendered depth at the estimated and the
            ground-truth pose (mm; 0 off the object).
        taus: misalignment tolerances, positive, in the depth's units (mm: for the challenge's
            diameter-normalised tau, pass ``f * diameter``).
        delta: the visibility tolerance (mm, >= 0).
        K: (3, 3) camera matrix: compare distances to the camera centre, as the BOP toolkit does;
            None compares depth (Hodan et al. 2016).
    """
    d_i = _depth_map("depth_test", depth_test)
    d_e = _depth_map("depth_est", depth_est, d_i.shape)
    d_g = _depth_map("depth_gt", depth_gt, d_i.shape)
    tau = np.asarray(list(taus) if not isinstance(taus, np.ndarray) else taus, np.float64).reshape(-1)
    if not len(tau) or not (np.isfinite(tau).all() and (tau > 0).all()):
        raise ValueError(f"expected taus positive finite numbers, got {tau.tolist()}")
    if not (math.isfinite(delta) and delta >= 0):
        raise ValueError(f"expected delta a finite number >= 0, got {delta}")
    if K is not None:
        scale = _distance_scale(K, d_i.shape)
        d_i, d_e, d_g = d_i * scale, d_e * scale, d_g * scale
    seen = d_i == 0  # missing test depth: visible
    visib_gt = (d_g > 0) & ((d_g - d_i <= delta) | seen)
    visib_est = ((d_e > 0) & ((d_e - d_i <= delta) | seen)) | (visib_gt & (d_e > 0))
    union = int(np.count_nonzero(visib_gt | visib_est))
    if union == 0:
        return np.ones(len(tau))
    inter = visib_gt & visib_est
    dist = np.abs(d_e[inter] - d_g[inter])  # (n,)
    matched = (dist[None, :] < tau[:, None]).sum(axis=1)  # (T,)
    return 1.0 - matched / union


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


def vsd_average_recall(errors: Iterable[Any], thresholds: Iterable[float] = VSD_THRESHOLDS) -> float | None:
    """AR_VSD in percent: :func:`average_recall` of each tau's errors, averaged over the taus.

    Args:
        errors: per instance, its VSD errors (one per tau, the same taus for all), or None (a
            missing estimate: a failure at every tau and threshold).
        thresholds: the thresholds theta on the error (:data:`VSD_THRESHOLDS`).

    Returns:
        None without instances.
    """
    rows = [None if e is None else np.asarray(e, np.float64).reshape(-1) for e in errors]
    sizes = {len(r) for r in rows if r is not None}
    if len(sizes) > 1 or 0 in sizes:
        raise ValueError(f"expected errors with one value per tau, the same number for every instance, got {sorted(sizes)}")
    if not rows:
        return None
    n_tau = sizes.pop() if sizes else 1
    table = np.array([np.full(n_tau, math.inf) if r is None else r for r in rows])  # (N, T)
    thresholds = list(thresholds)
    return float(np.mean([average_recall(table[:, k], thresholds) for k in range(n_tau)]))


def bop_errors(points: Any, K: Any, R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, syms) -> dict[str, float | None]:
    """``{"mssd_mm", "mspd_px"}`` of one estimate (None where not finite), the per-image fields of
    :mod:`sspe.results`."""
    values = {"mssd_mm": mssd(points, R_est, t_est, R_gt, t_gt, syms),
              "mspd_px": mspd(points, K, R_est, t_est, R_gt, t_gt, syms)}
    return {k: v if math.isfinite(v) else None for k, v in values.items()}


def bop_summary(records: Iterable[Mapping[str, Any]], diameter: float, image_width: int,
                with_vsd: bool = False) -> dict[str, float | None]:
    """``ar_mssd``, ``ar_mspd`` (percent) and their mean ``ar_mssd_mspd`` over per-image records
    with ``mssd_mm``, ``mspd_px`` (None or a missing key, e.g. an invalid estimate: a failure);
    with ``with_vsd`` also ``ar_vsd`` from the records' ``vsd`` (one error per tau of
    :data:`VSD_TAUS`; None or missing: a failure) and the challenge's AR ``ar_bop``, the mean of the
    three (both None without ``with_vsd``: the dataset has no depth images).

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
    ar_vsd = vsd_average_recall([x.get("vsd") for x in records]) if with_vsd else None
    ar_bop = None if ar_vsd is None else (ar_vsd + ar_mssd + ar_mspd) / 3.0
    return {"ar_mssd": ar_mssd, "ar_mspd": ar_mspd, "ar_mssd_mspd": mean, "ar_vsd": ar_vsd, "ar_bop": ar_bop}
