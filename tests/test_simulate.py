"""Tests of sspe.simulate: the noise model's parameters, measured, and the sparse path against the dense."""

import math

import numpy as np
import pytest

from sspe.data.targets import vector_field_targets
from sspe.simulate import (SimulatorConfig, angular_errors_deg, draw_image_noise, mask_box, simulate_at,
                           simulate_crop, simulate_field)

OFF = dict(noise_deg=0.0, outlier_fraction=0.0, correlated_deg=0.0)


def disc_mask(H=90, W=110, cx=55, cy=45, r=35):
    ys, xs = np.mgrid[0:H, 0:W]
    return (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r


@pytest.fixture
def scene():
    rng = np.random.default_rng(3)
    mask = disc_mask()
    kpts = rng.uniform([10, 5], [100, 85], size=(9, 2))
    kpts[0] = (55.0, 45.0)  # on a pixel centre of the mask: that pixel has no direction
    return mask, kpts


def signed_errors(field, mask, kpts):
    """(n, P) signed angle (radians) from the ground truth to the field, on the mask (loop-free)."""
    ys, xs = np.nonzero(mask)
    dx, dy = kpts[:, 0:1] - xs, kpts[:, 1:2] - ys
    vx, vy = field[:, 0, ys, xs], field[:, 1, ys, xs]
    return np.arctan2(dx * vy - dy * vx, dx * vx + dy * vy)


def test_noise_free_equals_targets(scene):
    mask, kpts = scene
    field = simulate_field(mask, kpts, np.random.default_rng(0), SimulatorConfig(**OFF))
    assert field.shape == (9, 2, *mask.shape) and field.dtype == np.float32
    np.testing.assert_allclose(field, vector_field_targets(mask, kpts), atol=1e-6)
    assert np.all(field[0, :, 45, 55] == 0)


def test_crop_pastes_into_dense(scene):
    mask, kpts = scene
    cfg = SimulatorConfig()
    crop, (x0, y0, x1, y1) = simulate_crop(mask, kpts, np.random.default_rng(5), cfg)
    dense = simulate_field(mask, kpts, np.random.default_rng(5), cfg)
    assert (x0, y0, x1, y1) == mask_box(mask) == (20, 10, 91, 81)
    np.testing.assert_array_equal(dense[:, :, y0:y1, x0:x1], crop)
    outside = np.ones(mask.shape, bool)
    outside[y0:y1, x0:x1] = False
    assert np.all(dense[:, :, outside] == 0) and np.all(dense[:, :, ~mask] == 0)


def test_angular_noise_has_configured_spread(scene):
    mask, kpts = scene
    field = simulate_field(mask, kpts, np.random.default_rng(1), SimulatorConfig(**{**OFF, "noise_deg": 5.0}))
    err = signed_errors(field, mask, kpts)[1:]  # keypoint 0 has a zero vector at its pixel
    assert abs(np.degrees(err.std()) - 5.0) < 0.1  # ~34k samples: std known to ~0.4 %
    assert abs(np.degrees(err.mean())) < 0.1
    np.testing.assert_allclose(np.linalg.norm(field[:, :, mask], axis=1)[1:], 1.0, atol=1e-5)


def test_noise_level_drawn_per_image_within_range(scene):
    mask, kpts = scene
    cfg = SimulatorConfig(**{**OFF, "noise_deg": (2.0, 10.0)})
    rng = np.random.default_rng(2)
    sigmas = [np.degrees(signed_errors(simulate_field(mask, kpts, rng, cfg), mask, kpts)[1:].std())
              for _ in range(12)]
    assert 1.9 < min(sigmas) and max(sigmas) < 10.1
    assert max(sigmas) - min(sigmas) > 2.0  # it does vary between images


def test_outlier_fraction_as_configured(scene):
    mask, kpts = scene
    cfg = SimulatorConfig(**{**OFF, "outlier_fraction": 0.2})
    field = simulate_field(mask, kpts, np.random.default_rng(4), cfg)
    err = np.abs(signed_errors(field, mask, kpts)[1:])  # (n - 1, P)
    bad = err > 1e-4
    per_pixel = bad.any(axis=0)
    assert abs(per_pixel.mean() - 0.2) < 0.02  # P ~ 3.8k pixels: binomial sd ~ 0.0065
    # an outlier pixel is random for every keypoint (up to the few that hit the truth by chance)
    assert bad[:, per_pixel].mean() > 0.99
    np.testing.assert_allclose(np.linalg.norm(field[:, :, mask], axis=1)[1:], 1.0, atol=1e-5)
    # random directions: uniform angles, so the errors are uniform on [0, pi]
    assert abs(err[:, per_pixel].mean() - math.pi / 2) < 0.05


def test_correlated_field_is_smooth_and_deterministic(scene):
    mask, kpts = scene
    cfg = SimulatorConfig(**{**OFF, "correlated_deg": 10.0, "correlated_cells": 3})
    full = np.ones_like(mask)  # the whole box, so that neighbours exist everywhere
    a = simulate_field(full, kpts, np.random.default_rng(7), cfg)
    b = simulate_field(full, kpts, np.random.default_rng(7), cfg)
    c = simulate_field(full, kpts, np.random.default_rng(8), cfg)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    H, W = full.shape
    err = signed_errors(a, full, kpts).reshape(9, H, W)[1:]  # (n - 1, H, W) radians
    spread = err.std()
    assert np.radians(3) < spread < np.radians(15)
    step_x = np.abs(np.diff(err, axis=2))
    step_y = np.abs(np.diff(err, axis=1))
    # bilinear between nodes 36 px apart: a step is at most (node difference) / 36
    assert max(step_x.max(), step_y.max()) < 6 * np.radians(10) / 36
    assert max(step_x.mean(), step_y.mean()) < 0.05 * spread
    grid = draw_image_noise(full, 9, np.random.default_rng(7), cfg).grid  # the nodes sit on the corners
    np.testing.assert_allclose(err[:, 0, 0], grid[1:, 0, 0], atol=1e-5)
    np.testing.assert_allclose(err[:, H - 1, W - 1], grid[1:, 3, 3], atol=1e-5)


def test_sparse_path_matches_dense(scene):
    mask, kpts = scene
    ys, xs = np.nonzero(mask)
    pick = np.random.default_rng(0).integers(0, len(xs), size=(9, 40))
    px, py = xs[pick], ys[pick]
    # the offset field and the outlier flags come from the shared first draws: exactly equal
    cfg = SimulatorConfig(**{**OFF, "correlated_deg": 8.0, "outlier_fraction": 0.0})
    dense = simulate_field(mask, kpts, np.random.default_rng(11), cfg)
    sparse = simulate_at(mask, kpts, px, py, np.random.default_rng(11), cfg)
    k = np.arange(9)[:, None]
    np.testing.assert_allclose(sparse, dense[k, :, py, px], atol=1e-6)
    cfg = SimulatorConfig(**{**OFF, "outlier_fraction": 0.3})
    dense = simulate_field(mask, kpts, np.random.default_rng(12), cfg)
    sparse = simulate_at(mask, kpts, px, py, np.random.default_rng(12), cfg)
    truth = vector_field_targets(mask, kpts)[k, :, py, px]
    np.testing.assert_array_equal(np.abs(sparse - truth).max(-1) > 1e-4,
                                  np.abs(dense[k, :, py, px] - truth).max(-1) > 1e-4)
    # the independent angular noise: same distribution
    cfg = SimulatorConfig(**{**OFF, "noise_deg": 6.0})
    big = np.random.default_rng(1).integers(0, len(xs), size=(9, 3000))
    sparse = simulate_at(mask, kpts, xs[big], ys[big], np.random.default_rng(13), cfg)
    dx, dy = kpts[:, 0:1] - xs[big], kpts[:, 1:2] - ys[big]
    err = np.arctan2(dx * sparse[..., 1] - dy * sparse[..., 0], dx * sparse[..., 0] + dy * sparse[..., 1])
    ok = np.hypot(dx, dy) > 0
    assert abs(np.degrees(err[ok].std()) - 6.0) < 0.15


def test_empty_mask_draws_nothing():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    out = simulate_field(np.zeros((5, 6), bool), np.zeros((3, 2)), rng)
    assert out.shape == (3, 2, 5, 6) and not out.any()
    assert rng.bit_generator.state == state
    assert mask_box(np.zeros((5, 6), bool)) is None
    with pytest.raises(ValueError, match="non-empty mask"):
        simulate_crop(np.zeros((5, 6), bool), np.zeros((3, 2)), rng)


def test_angular_errors_deg_against_loop(scene):
    mask, kpts = scene
    field = simulate_field(mask, kpts, np.random.default_rng(9), SimulatorConfig())
    got = angular_errors_deg(field, mask, kpts)
    ys, xs = np.nonzero(mask)
    for i in (1, 5):
        for j in (0, 17, 400):
            v = field[i, :, ys[j], xs[j]].astype(np.float64)
            d = kpts[i] - (xs[j], ys[j])
            want = math.degrees(math.acos(np.clip(v @ d / np.linalg.norm(v) / np.linalg.norm(d), -1, 1)))
            assert got[i, j] == pytest.approx(want, abs=1e-3)
    assert np.isnan(got[0, np.flatnonzero((xs == 55) & (ys == 45))[0]])


def test_config_roundtrip_and_scalars():
    cfg = SimulatorConfig(noise_deg=4, outlier_fraction=(0.1, 0.2))
    assert cfg.noise_deg == (4.0, 4.0) and cfg.outlier_fraction == (0.1, 0.2)
    assert SimulatorConfig(**cfg.to_dict()) == cfg


@pytest.mark.parametrize("kwargs, match", [
    ({"noise_deg": (5, 2)}, "noise_deg"),
    ({"noise_deg": -1}, "noise_deg"),
    ({"outlier_fraction": 1.5}, "outlier_fraction"),
    ({"correlated_deg": "x"}, "correlated_deg"),
    ({"correlated_cells": 0}, "correlated_cells"),
    ({"correlated_cells": 2.0}, "correlated_cells"),
])
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimulatorConfig(**kwargs)


def test_bad_inputs(scene):
    mask, kpts = scene
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"mask of shape \(H, W\)"):
        simulate_field(mask[None], kpts, rng)
    with pytest.raises(ValueError, match=r"kpts_2d of shape \(n, 2\)"):
        simulate_field(mask, kpts[:, :1], rng)
    with pytest.raises(ValueError, match="finite kpts_2d"):
        simulate_field(mask, np.full((2, 2), np.nan), rng)
    with pytest.raises(ValueError, match="SimulatorConfig"):
        simulate_field(mask, kpts, rng, {"noise_deg": 1})
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        simulate_crop(mask, kpts, np.random.RandomState(0))
    xs = np.zeros((9, 4), np.int64)
    with pytest.raises(ValueError, match="inside the mask"):
        simulate_at(mask, kpts, xs, xs, rng)  # pixel (0, 0) is outside the disc
    with pytest.raises(ValueError, match="integer pixel"):
        simulate_at(mask, kpts, xs + 55.0, xs + 45.0, rng)
    with pytest.raises(ValueError, match=r"shape \(9, m\)"):
        simulate_at(mask, kpts, xs[:3] + 55, xs[:3] + 45, rng)
    with pytest.raises(ValueError, match="expected vectors"):
        angular_errors_deg(np.zeros((9, 2, 3, 3)), mask, kpts)


def test_the_network_simulator_is_the_committed_fit():
    """SIMULATORS['network'] holds the values make results-fields fitted (book/results/field_stats)."""
    import json
    from pathlib import Path

    from sspe.simulate import SIMULATORS

    path = Path(__file__).resolve().parents[1] / "book" / "results" / "field_stats" / "holepuncher_SSPE-ours.json"
    fitted = json.loads(path.read_text())["fitted"]
    assert SIMULATORS["network"].to_dict() == fitted
    assert SIMULATORS["pvnet-like"] == SimulatorConfig()


def test_simulator_levels_run_from_clean_through_pvnet_like_to_network():
    from sspe.simulate import SIMULATORS, simulator_level

    assert [simulator_level(x) for x in (0, 1, 2)] == [SIMULATORS[k] for k in ("clean", "pvnet-like", "network")]
    half = simulator_level(0.5)
    assert half.noise_deg == (0.5, 1.5) and half.outlier_fraction == (0.0, 0.15) and half.correlated_deg == (0.0, 2.5)
    widths = [simulator_level(x).correlated_deg[1] for x in np.linspace(0, 2, 9)]
    assert widths == sorted(widths)  # the errors grow along the path
    for bad in (-0.1, 2.5, "1", True, float("nan")):
        with pytest.raises(ValueError, match="level"):
            simulator_level(bad)
