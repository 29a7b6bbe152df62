"""The field statistics and the simulator's inverse (sspe.experiments.field_stats), against the
simulator's own draws and hand-built fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sspe.experiments import field_stats as F
from sspe.simulate import (SimulatorConfig, angular_errors_deg, draw_image_noise, mask_box, offset_basis,
                           signed_angular_errors_deg, simulate_crop, simulate_field)


def _disc(size=90, radius=40):
    ys, xs = np.mgrid[:size, :size]
    return (xs - size / 2) ** 2 + (ys - size / 2) ** 2 < radius ** 2


def _kpts(n=9, seed=1, size=90):
    return np.random.default_rng(seed).uniform(-20, size + 20, (n, 2))


def test_signed_errors_have_the_simulators_sign_and_angular_errors_are_their_size():
    mask = np.zeros((5, 6), bool)
    mask[2, 1] = mask[3, 4] = True
    kpts = np.array([[5.0, 0.0]])
    ys, xs = np.nonzero(mask)
    field = np.zeros((1, 2, 5, 6))
    for x, y, deg in zip(xs, ys, (10.0, -25.0)):  # rotate the true direction by deg, as the simulator's step 2
        d = np.array([5.0 - x, 0.0 - y]) / math.hypot(5.0 - x, 0.0 - y)
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        field[0, :, y, x] = [c * d[0] - s * d[1], s * d[0] + c * d[1]]
    signed = signed_angular_errors_deg(field, mask, kpts)
    np.testing.assert_allclose(signed, [[10.0, -25.0]], atol=1e-9)
    np.testing.assert_allclose(angular_errors_deg(field, mask, kpts), [[10.0, 25.0]], atol=1e-9)


def test_offset_basis_is_the_simulators_interpolation():
    """A field with only the correlated term: its signed errors are B @ grid, the grid drawn by the simulator."""
    mask, kpts = _disc(), _kpts()
    cfg = SimulatorConfig(noise_deg=0, outlier_fraction=0, correlated_deg=7.0)
    noise = draw_image_noise(mask, len(kpts), np.random.default_rng(3), cfg)
    crop, box = simulate_crop(mask, kpts, np.random.default_rng(3), cfg)
    field = np.zeros((len(kpts), 2, *mask.shape))
    x0, y0, x1, y1 = box
    field[:, :, y0:y1, x0:x1] = crop
    ys, xs = np.nonzero(mask)
    B = offset_basis(box, xs, ys, cfg.correlated_cells)
    expected = np.degrees(noise.grid.reshape(len(kpts), -1) @ B.T)
    np.testing.assert_allclose(signed_angular_errors_deg(field, mask, kpts), expected, atol=1e-3)
    np.testing.assert_allclose(B.sum(1), 1.0)  # bilinear weights
    with pytest.raises(ValueError, match="cells"):
        offset_basis(box, xs, ys, 0)
    with pytest.raises(ValueError, match="one length"):
        offset_basis(box, xs, ys[:-1], 3)


@pytest.mark.parametrize("noise, rho, corr", [(2.0, 0.05, 3.0), (8.0, 0.25, 10.0), (8.0, 0.05, 20.0), (4.0, 0.1, 15.0),
                                              (15.0, 0.0, 0.0)])
def test_fit_recovers_the_parameters_of_a_simulated_field(noise, rho, corr):
    mask, kpts = _disc(120, 55), _kpts(size=120)
    cfg = SimulatorConfig(noise_deg=noise, outlier_fraction=rho, correlated_deg=corr)
    fits = []
    for seed in range(3):
        field = simulate_field(mask, kpts, np.random.default_rng(seed), cfg)
        ys, xs = np.nonzero(mask)
        fits.append(F.fit_image(signed_angular_errors_deg(field, mask, kpts), xs, ys, mask_box(mask)))
    fit = {k: float(np.mean([f[k] for f in fits])) for k in fits[0]}
    assert fit["noise_deg"] == pytest.approx(noise, rel=0.08)
    assert fit["outlier_fraction"] == pytest.approx(rho, abs=0.02)
    assert fit["correlated_deg"] == pytest.approx(corr, rel=0.1, abs=0.1 * noise)  # sigma_c << sigma_n: unresolved


def test_many_outliers_near_broad_noise_read_as_a_correlated_error():
    """The documented limit: outliers that fall within the broad inlier peak count in its scale."""
    mask, kpts = _disc(120, 55), _kpts(size=120)
    field = simulate_field(mask, kpts, np.random.default_rng(0), SimulatorConfig(noise_deg=15, outlier_fraction=0.4,
                                                                                correlated_deg=0))
    ys, xs = np.nonzero(mask)
    fit = F.fit_image(signed_angular_errors_deg(field, mask, kpts), xs, ys, mask_box(mask))
    assert fit["noise_deg"] == pytest.approx(15, rel=0.05) and fit["outlier_fraction"] == pytest.approx(0.4, abs=0.02)
    assert 3 < fit["correlated_deg"] < 10


def test_fit_rejects_bad_input():
    mask = _disc(20, 8)
    ys, xs = np.nonzero(mask)
    with pytest.raises(ValueError, match="at least one measured error"):
        F.fit_image(np.full((2, len(xs)), np.nan), xs, ys, mask_box(mask))
    with pytest.raises(ValueError, match="signed_deg"):
        F.fit_image(np.zeros((2, 3)), xs, ys, mask_box(mask))
    with pytest.raises(ValueError, match="per-image fit"):
        F.fit_config([])


def test_correlation_of_smooth_and_of_independent_errors():
    mask, kpts = _disc(), _kpts()
    smooth = simulate_field(mask, kpts, np.random.default_rng(0),
                            SimulatorConfig(noise_deg=0, outlier_fraction=0, correlated_deg=10.0))
    iid = simulate_field(mask, kpts, np.random.default_rng(0),
                         SimulatorConfig(noise_deg=10.0, outlier_fraction=0, correlated_deg=0))
    s = F.error_statistics(smooth, mask, kpts)["correlation"]
    i = F.error_statistics(iid, mask, kpts)["correlation"]
    assert s[0] > 0.9 and s[1] > 0.7 and s[0] > s[-1]  # neighbours err together, far pixels less
    assert max(abs(v) for v in i) < 0.1


def test_error_statistics_count_like_a_loop():
    mask, kpts = _disc(40, 15), _kpts(3, size=40)
    field = simulate_field(mask, kpts, np.random.default_rng(5), SimulatorConfig(noise_deg=20, outlier_fraction=0.3))
    stats = F.error_statistics(field, mask, kpts)
    angles = []
    for k in range(3):
        for y, x in zip(*np.nonzero(mask)):
            t = kpts[k] - [x, y]
            v = field[k, :, y, x]
            angles.append(math.degrees(math.acos(np.clip(t @ v / np.linalg.norm(t) / np.linalg.norm(v), -1, 1))))
    angles = np.array(angles)
    assert stats["angle_median_deg"] == pytest.approx(np.median(angles), abs=1e-4)
    assert stats["over30"] == pytest.approx(np.mean(angles > 30))
    assert stats["over90"] == pytest.approx(np.mean(angles > 90))
    assert F.error_statistics(field, np.zeros_like(mask), kpts) is None


def test_mask_statistics_by_hand():
    true = np.zeros((4, 4), bool)
    true[:2] = True  # 8 pixels
    pred = np.zeros((4, 4), bool)
    pred[1:3] = True  # 8 pixels, 4 shared
    m = F.mask_statistics(pred, true)
    assert m == {"mask_iou": 4 / 12, "false_positive": 0.5, "false_negative": 0.5}


def test_fit_config_has_the_fits_quartiles():
    fits = [{"noise_deg": v, "outlier_fraction": v / 200, "correlated_deg": v / 2} for v in range(1, 102)]
    cfg = F.fit_config(fits)  # quartiles of 1..101: 26 and 76, IQR 50: the uniform on [1, 101]
    assert (cfg.noise_deg, cfg.outlier_fraction, cfg.correlated_deg) == ((1.0, 101.0), (0.01, 0.51), (0.5, 50.5))
    draws = np.random.default_rng(0).uniform(*cfg.noise_deg, 100_000)
    np.testing.assert_allclose(np.percentile(draws, (25, 75)), (26, 76), atol=0.5)
    skewed = F.fit_config([{"noise_deg": v, "outlier_fraction": 0.9, "correlated_deg": 0.0} for v in (1, 1, 2, 2, 170)])
    assert skewed.noise_deg == (0.5, 2.5) and skewed.outlier_fraction == (0.9, 0.9)  # clipped at 0, not the mean
