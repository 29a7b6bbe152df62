"""Tests of sspe.metrics.bop (MSSD, MSPD, the symmetry set, AR) against loops over points and symmetries."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sspe import metrics as M

K = np.array([[572.0, 0.0, 325.0], [0.0, 573.0, 242.0], [0.0, 0.0, 1.0]])
HALF_TURN_Z = [-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


def _points(n=40, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)) * [30.0, 20.0, 10.0]


def _pose(seed):
    rng = np.random.default_rng(seed)
    return Rotation.random(random_state=seed).as_matrix(), np.array([0.0, 0.0, 600.0]) + rng.normal(size=3) * 20


def _brute(points, R_e, t_e, R_g, t_g, syms, project=False):
    """min over symmetries of max over points, one point at a time."""
    best = math.inf
    for R_s, t_s in zip(*syms):
        worst = 0.0
        for x in points:
            a = R_e @ x + t_e
            b = R_g @ (R_s @ x + t_s) + t_g
            if project:
                a, b = (K @ a)[:2] / (K @ a)[2], (K @ b)[:2] / (K @ b)[2]
            worst = max(worst, float(np.sqrt(np.sum((a - b) ** 2))))
        best = min(best, worst)
    return best


def test_the_symmetry_set_of_each_declaration():
    R, t = M.symmetry_transformations({})
    assert np.array_equal(R, np.eye(3)[None]) and np.array_equal(t, np.zeros((1, 3)))
    R, t = M.symmetry_transformations({"symmetries_discrete": [HALF_TURN_Z]})
    assert len(R) == 2 and np.allclose(R[1], np.diag([-1.0, -1.0, 1.0]))
    offset = np.array([5.0, -3.0, 2.0])
    R, t = M.symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 2.0], "offset": offset.tolist()}]})
    steps = math.ceil(math.pi / 0.01)
    assert len(R) == steps == 315
    angles = np.sort(np.mod(np.arctan2(R[:, 1, 0], R[:, 0, 0]), 2 * np.pi))
    assert np.allclose(angles, np.arange(steps) * 2 * np.pi / steps)  # the identity and every step once
    assert np.allclose(R[:, 2], [0, 0, 1]) and np.allclose(np.einsum("sij,j->si", R, offset) + t, offset)  # the offset is fixed
    both = M.symmetry_transformations({"symmetries_discrete": [HALF_TURN_Z],
                                       "symmetries_continuous": [{"axis": [1, 0, 0], "offset": [0, 0, 0]}]})
    assert len(both[0]) == 2 * steps
    for R_s in both[0]:
        assert np.allclose(R_s @ R_s.T, np.eye(3)) and np.isclose(np.linalg.det(R_s), 1.0)


def test_symmetry_set_rejects_malformed_entries():
    with pytest.raises(ValueError, match="symmetries_discrete"):
        M.symmetry_transformations({"symmetries_discrete": [[1.0] * 15]})
    with pytest.raises(ValueError, match="not a rotation"):
        M.symmetry_transformations({"symmetries_discrete": [[2.0] + [0.0] * 15]})
    with pytest.raises(ValueError, match="symmetries_continuous"):
        M.symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]})


@pytest.mark.parametrize("info", [{}, {"symmetries_discrete": [HALF_TURN_Z]},
                                  {"symmetries_continuous": [{"axis": [0, 1, 0], "offset": [3, 0, 0]}]}])
def test_mssd_and_mspd_equal_the_brute_force(info):
    points = _points()
    syms = M.symmetry_transformations(info, max_sym_disc_step=0.2)  # 16 steps keep the loops short
    (R_e, t_e), (R_g, t_g) = _pose(1), _pose(2)
    assert M.mssd(points, R_e, t_e, R_g, t_g, syms) == pytest.approx(_brute(points, R_e, t_e, R_g, t_g, syms))
    assert M.mspd(points, K, R_e, t_e, R_g, t_g, syms) == pytest.approx(
        _brute(points, R_e, t_e, R_g, t_g, syms, project=True))


def test_a_symmetric_pose_has_no_error():
    points = _points()
    R_g, t_g = _pose(3)
    syms = M.symmetry_transformations({"symmetries_discrete": [HALF_TURN_Z]})
    R_e = R_g @ np.diag([-1.0, -1.0, 1.0])  # the other face of the half turn
    assert M.mssd(points, R_e, t_g, R_g, t_g, syms) == pytest.approx(0.0, abs=1e-9)
    assert M.mspd(points, K, R_e, t_g, R_g, t_g, syms) == pytest.approx(0.0, abs=1e-9)
    plain = M.symmetry_transformations({})
    assert M.mssd(points, R_e, t_g, R_g, t_g, plain) > 10.0  # without the symmetry it is an error
    t_e = t_g + [3.0, 4.0, 0.0]  # a pure shift: every point moves 5 mm
    assert M.mssd(points, R_g, t_e, R_g, t_g, plain) == pytest.approx(5.0)


def test_a_point_behind_the_camera_makes_mspd_infinite():
    points = _points()
    syms = M.symmetry_transformations({})
    assert M.mspd(points, K, np.eye(3), [0, 0, -100.0], np.eye(3), [0, 0, 500.0], syms) == math.inf
    e = M.bop_errors(points, K, np.eye(3), [0, 0, -100.0], np.eye(3), [0, 0, 500.0], syms)
    assert e["mspd_px"] is None and e["mssd_mm"] == pytest.approx(600.0)


def test_average_recall_counts_each_threshold():
    errors = [1.0, 4.0, 9.0, None, math.inf]
    thresholds = [2.0, 5.0, 10.0]
    manual = np.mean([[e is not None and e < th for e in errors] for th in thresholds])
    assert M.average_recall(errors, thresholds) == pytest.approx(100 * manual)
    assert M.average_recall([5.0], [5.0]) == 0.0  # strictly below
    assert M.average_recall([], thresholds) is None
    with pytest.raises(ValueError, match="NaN"):
        M.average_recall([math.nan], thresholds)
    with pytest.raises(ValueError, match="thresholds"):
        M.average_recall([1.0], [0.0])


def test_bop_summary_scales_the_thresholds():
    d, width = 100.0, 1280  # MSSD thresholds 5..50 mm, MSPD 10..100 px
    records = [{"mssd_mm": 12.0, "mspd_px": 30.0}, {"mssd_mm": None, "mspd_px": None}, {"valid": False}]
    s = M.bop_summary(records, d, width)
    assert s["ar_mssd"] == pytest.approx(100 * sum(12.0 < 5 * k for k in range(1, 11)) / 10 / 3)
    assert s["ar_mspd"] == pytest.approx(100 * sum(30.0 < 10 * k for k in range(1, 11)) / 10 / 3)
    assert s["ar_mssd_mspd"] == pytest.approx((s["ar_mssd"] + s["ar_mspd"]) / 2)
    assert M.MSSD_THRESHOLDS == (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    assert M.MSPD_THRESHOLDS_PX == tuple(range(5, 51, 5))
    with pytest.raises(ValueError, match="diameter"):
        M.bop_summary(records, 0.0, width)


def test_bad_inputs_name_what_was_expected():
    syms = M.symmetry_transformations({})
    with pytest.raises(ValueError, match="points"):
        M.mssd(np.zeros((0, 3)), np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), syms)
    with pytest.raises(ValueError, match="R_est"):
        M.mssd(_points(), np.eye(2), np.zeros(3), np.eye(3), np.zeros(3), syms)
    with pytest.raises(ValueError, match="syms"):
        M.mspd(_points(), K, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), (np.zeros((0, 3, 3)), np.zeros((0, 3))))
