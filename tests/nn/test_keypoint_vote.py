"""Tests of sspe.nn.keypoint_vote: the differentiable voting layer of the keypoint anchor."""

import itertools

import numpy as np
import pytest
import torch

from sspe.nn.keypoint_vote import (pairwise_intersections, translation_from_keypoints, vote_keypoints,
                                   weighted_line_point)


def vectors_towards(kpts, pixels, noise_deg=0.0, outliers=0.0, seed=0, dtype=torch.float64):
    """(1, n, P, 4) direction vectors at ``pixels`` (P, 2) towards each of ``kpts`` (n, 2)."""
    g = torch.Generator().manual_seed(seed)
    kpts, pixels = torch.as_tensor(kpts, dtype=dtype), torch.as_tensor(pixels, dtype=dtype)
    d = kpts[:, None] - pixels[None]  # (n, P, 2)
    angle = torch.atan2(d[..., 1], d[..., 0]) + torch.deg2rad(torch.tensor(noise_deg, dtype=dtype)) * torch.randn(
        d.shape[:2], generator=g, dtype=dtype)
    wild = torch.rand(d.shape[:2], generator=g, dtype=dtype) < outliers
    angle = torch.where(wild, torch.rand(d.shape[:2], generator=g, dtype=dtype) * 2 * torch.pi, angle)
    d = torch.stack([torch.cos(angle), torch.sin(angle)], -1)
    return torch.cat([pixels[None].expand(len(kpts), -1, -1), d], -1)[None]


def loop_vote(u, sigma=0.1, iterations=3, ridge=1e-4, limit=10.0):
    """The layer's two steps written with plain loops over keypoints, pairs and vectors (numpy)."""
    u = np.asarray(u, np.float64)
    B, n, m, _ = u.shape
    out = np.zeros((B, n, 2))
    for b, i in itertools.product(range(B), range(n)):
        p, d = u[b, i, :, :2], u[b, i, :, 2:]
        points = []
        for k, l in itertools.combinations(range(m), 2):
            den = d[k, 0] * d[l, 1] - d[k, 1] * d[l, 0]
            den = np.sign(den if den != 0 else 1.0) * max(abs(den), 1e-9)
            q = p[l] - p[k]
            a = (q[0] * d[l, 1] - q[1] * d[l, 0]) / den
            points.append(np.clip(p[k] + a * d[k], -limit, limit))
        X = np.median(np.array(points), axis=0)
        prior = p.mean(0)
        for _ in range(iterations):
            A, rhs, total = np.zeros((2, 2)), np.zeros(2), 0.0
            for k in range(m):
                nk = np.array([-d[k, 1], d[k, 0]]) / np.linalg.norm(d[k])
                w = 1.0 / (1.0 + (nk @ (X - p[k]) / sigma) ** 2)
                A += w * np.outer(nk, nk)
                rhs += w * np.outer(nk, nk) @ p[k]
                total += w
            lam = ridge * (total + 1.0)
            X = np.linalg.solve(A + lam * np.eye(2), rhs + lam * prior)
        out[b, i] = np.clip(X, -limit, limit)
    return out


def test_vote_keypoints_against_a_loop():
    g = torch.Generator().manual_seed(1)
    u = torch.randn(2, 3, 7, 4, generator=g, dtype=torch.float64)
    u[..., 2:] = torch.nn.functional.normalize(u[..., 2:], dim=-1)
    for iterations in (0, 1, 3):
        np.testing.assert_allclose(vote_keypoints(u, iterations=iterations).numpy(),
                                   loop_vote(u.numpy(), iterations=iterations), rtol=1e-9, atol=1e-9)


def test_exact_vectors_give_the_keypoint_and_outliers_do_not_move_it_far():
    rng = np.random.default_rng(0)
    kpts = np.array([[0.3, -0.2], [1.5, 0.4], [-0.8, -1.1]])
    pixels = rng.uniform(-1, 1, size=(16, 2))
    exact = vote_keypoints(vectors_towards(kpts, pixels), ridge=1e-9)[0]
    np.testing.assert_allclose(exact.numpy(), kpts, atol=1e-6)
    errors_robust, errors_mean = [], []
    for seed in range(20):  # PVNet-like fields: 2 deg noise, 30 % outliers, m = 16
        u = vectors_towards(kpts, pixels, noise_deg=2.0, outliers=0.3, seed=seed)
        errors_robust.append(np.linalg.norm(vote_keypoints(u)[0].numpy() - kpts, axis=1))
        plain = weighted_line_point(u, torch.ones(u.shape[:3], dtype=u.dtype), u[..., :2].mean(2), 1e-4)
        errors_mean.append(np.linalg.norm(plain[0].numpy() - kpts, axis=1))
    # the robust estimate is several times closer than plain least squares on the same lines
    assert np.median(errors_robust) < 0.1 and np.median(errors_robust) < 0.3 * np.median(errors_mean)


def test_pairwise_intersections_against_solved_systems():
    g = torch.Generator().manual_seed(2)
    u = torch.randn(1, 2, 4, 4, generator=g, dtype=torch.float64)
    X = pairwise_intersections(u, limit=1e6)
    for i in range(2):
        for j, (k, l) in enumerate(itertools.combinations(range(4), 2)):
            p_k, d_k, p_l, d_l = u[0, i, k, :2], u[0, i, k, 2:], u[0, i, l, :2], u[0, i, l, 2:]
            a, _ = torch.linalg.solve(torch.stack([d_k, -d_l], 1), p_l - p_k)
            torch.testing.assert_close(X[0, i, j], p_k + a * d_k)


def test_zero_vectors_have_no_line_and_parallel_lines_fall_back_to_the_prior():
    kpts = np.array([[0.5, 0.5]])
    pixels = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    u = vectors_towards(kpts, pixels)
    padded = torch.cat([u, torch.zeros(1, 1, 3, 4, dtype=u.dtype)], dim=2)  # three vectors of padding
    torch.testing.assert_close(weighted_line_point(padded, torch.ones(1, 1, 7, dtype=u.dtype),
                                                   torch.zeros(1, 1, 2, dtype=u.dtype), 1e-9)[0, 0],
                               torch.tensor([0.5, 0.5], dtype=u.dtype))
    parallel = torch.tensor([[[[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 1.0, 0.0]]]], dtype=torch.float64)
    X = vote_keypoints(parallel)
    assert torch.isfinite(X).all()
    empty = torch.zeros(1, 1, 4, 4)
    assert torch.isfinite(vote_keypoints(empty)).all()


def test_vote_keypoints_gradcheck():
    rng = np.random.default_rng(3)
    u = vectors_towards(np.array([[0.4, 0.1], [-0.3, 0.6]]), rng.uniform(-1, 1, size=(5, 2)), noise_deg=3.0,
                        seed=3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: vote_keypoints(x, iterations=2), (u,))


def test_vote_keypoints_bad_input():
    with pytest.raises(ValueError, match=r"\(B, n, m >= 2, 4\)"):
        vote_keypoints(torch.zeros(2, 3, 4))
    with pytest.raises(ValueError, match=r"\(B, n, m >= 2, 4\)"):
        vote_keypoints(torch.zeros(1, 3, 1, 4))
    for kw in (dict(sigma=0.0), dict(ridge=-1.0), dict(limit=0.0), dict(iterations=-1), dict(iterations=1.5)):
        with pytest.raises(ValueError, match="sigma, ridge, limit"):
            vote_keypoints(torch.zeros(1, 1, 4, 4), **kw)


def _posed_keypoints(B=3, n=9, seed=0):
    """Random poses, 3D keypoints (mm) and their exact projections (normalised coordinates)."""
    from sspe.geometry import quaternion_to_rotation_matrix

    g = torch.Generator().manual_seed(seed)
    R = quaternion_to_rotation_matrix(torch.randn(B, 4, generator=g, dtype=torch.float64))
    P = 60.0 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    t = torch.cat([100 * torch.randn(B, 2, generator=g, dtype=torch.float64),
                   700 + 300 * torch.rand(B, 1, generator=g, dtype=torch.float64)], dim=1)
    cam = torch.einsum("bij,nj->bni", R, P) + t[:, None]
    return R, P, t, cam[..., :2] / cam[..., 2:]


def test_translation_from_keypoints_recovers_the_true_translation():
    R, P, t, X = _posed_keypoints()
    for iterations in (0, 3):
        torch.testing.assert_close(translation_from_keypoints(R, X, P, iterations=iterations), t)
    torch.testing.assert_close(translation_from_keypoints(R, X, P.expand(3, -1, -1)), t)  # per-sample keypoints


def test_translation_from_keypoints_against_a_loop_of_reprojection_fits():
    """With noise, one reweighted solve per sample in numpy (lstsq on the weighted rows) agrees."""
    R, P, t, X = _posed_keypoints(seed=1)
    noisy = X + 0.002 * torch.randn(X.shape, generator=torch.Generator().manual_seed(5), dtype=X.dtype)
    noisy[0, 4] += 0.05  # one keypoint voted far off
    got = translation_from_keypoints(R, noisy, P, iterations=2, sigma=0.1)
    for b in range(3):
        x, q = noisy[b].numpy(), (R[b].numpy() @ P.numpy().T).T
        M = np.concatenate([np.stack([np.ones(9), np.zeros(9), -x[:, 0]], 1),
                            np.stack([np.zeros(9), np.ones(9), -x[:, 1]], 1)])  # rows: all x, then all y
        rhs = np.concatenate([x[:, 0] * q[:, 2] - q[:, 0], x[:, 1] * q[:, 2] - q[:, 1]])
        w = np.ones(9)
        spread = np.sqrt(((x - x.mean(0)) ** 2).sum(1).mean())
        for it in range(3):
            sw = np.sqrt(np.concatenate([w, w]))
            tb = np.linalg.lstsq(M * sw[:, None], rhs * sw, rcond=None)[0]
            if it == 2:
                break
            z = q[:, 2] + tb[2]
            proj = (q[:, :2] + tb[:2]) / z[:, None]
            err = np.linalg.norm(proj - x, axis=1)
            w = 1 / (1 + (err / (0.1 * spread)) ** 2) / z ** 2
        np.testing.assert_allclose(got[b].numpy(), tb, rtol=1e-7, atol=1e-6)  # mm
    # the reweighting resists the outlier: closer to the truth than the plain solve
    plain = translation_from_keypoints(R, noisy, P, iterations=0)
    assert float((got[0] - t[0]).norm()) < 0.5 * float((plain[0] - t[0]).norm())


def test_translation_from_keypoints_gradcheck():
    R, P, _, X = _posed_keypoints(B=2, n=5, seed=2)
    X = (X + 0.001).requires_grad_(True)
    R = R.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r, x: translation_from_keypoints(r, x, P, iterations=2), (R, X))


def test_translation_from_keypoints_bad_input():
    R, P, _, X = _posed_keypoints()
    for args, message in (((R[0], X, P), r"R of shape \(B, 3, 3\)"), ((R, X[:2], P), r"X of shape \(3, n >= 2, 2\)"),
                          ((R, X[:, :1], P[:1]), "n >= 2"), ((R, X, P[:4]), r"kpts_3d of shape \(9, 3\)")):
        with pytest.raises(ValueError, match=message):
            translation_from_keypoints(*args)
    for kw in (dict(iterations=-1), dict(iterations=1.0), dict(sigma=0.0)):
        with pytest.raises(ValueError, match="iterations an int"):
            translation_from_keypoints(R, X, P, **kw)
