"""Tests of sspe.voting: RANSAC voting against synthetic vector fields, PnP against known poses."""

import math

import cv2
import numpy as np
import pytest
import torch

from sspe import geometry, voting
from sspe.data.targets import vector_field_targets
from sspe.geometry import PnPFailure, solve_pnp
from sspe.voting import (count_inliers, least_squares_intersection, line_intersections, ransac_voting,
                         voting_pnp)

H, W = 60, 80


def exact_field(kpts, height=H, width=W, dtype=torch.float64):
    """(n, 2) keypoints (x, y) -> (n, 2, H, W) unit vectors from pixel (u, v) at (x, y) = (u, v)."""
    ys, xs = torch.meshgrid(torch.arange(height, dtype=dtype), torch.arange(width, dtype=dtype),
                            indexing="ij")
    kpts = torch.as_tensor(kpts, dtype=dtype)
    v = torch.stack([kpts[:, 0, None, None] - xs, kpts[:, 1, None, None] - ys], 1)  # (n, 2, H, W)
    norm = v.norm(dim=1, keepdim=True)
    return torch.where(norm > 0, v / norm.clamp_min(1e-30), torch.zeros_like(v))


def disc_mask(cx, cy, r, height=H, width=W):
    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    return (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r


def polygon_mask(vertices, height=H, width=W):
    img = np.zeros((height, width), np.uint8)
    cv2.fillPoly(img, [np.asarray(vertices, np.int32)], 1)
    return torch.from_numpy(img.astype(bool))


def add_outliers(field, fraction, seed):
    """Replace a random `fraction` of pixels of every keypoint with random unit vectors."""
    g = torch.Generator().manual_seed(seed)
    n, _, height, width = field.shape
    outlier = torch.rand(n, height, width, generator=g) < fraction
    angle = torch.rand(n, height, width, generator=g, dtype=field.dtype) * 2 * math.pi
    noise = torch.stack([angle.cos(), angle.sin()], 1)
    return torch.where(outlier[:, None], noise, field)


# Inside the masks; outside them; outside them and the image (y > 59). Keypoints many mask radii
# away are located less precisely (nearly parallel lines): a few pixels at 8 radii, 30 % outliers.
KPTS = torch.tensor([[40.3, 30.6], [12.2, 8.9], [40.7, 63.4]])


@pytest.mark.parametrize("shape", ["disc", "polygon"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_recovers_keypoints_with_outliers(shape, dtype):
    mask = disc_mask(40, 30, 18) if shape == "disc" else polygon_mask(
        [[25, 12], [60, 18], [55, 50], [30, 45]])
    field = add_outliers(exact_field(KPTS, dtype=dtype), 0.3, seed=1)
    kpts, counts = ransac_voting(mask[None], field[None], return_inliers=True,
                                 generator=torch.Generator().manual_seed(0))
    assert kpts.shape == (1, 3, 2) and kpts.dtype == dtype
    assert counts.shape == (1, 3) and counts.dtype == torch.int64
    err = (kpts[0].double() - KPTS.double()).norm(dim=-1)
    assert (err < 1.0).all(), err
    # About the 70 % exact pixels (and a few outliers) vote for the best hypothesis.
    assert (counts[0] > 0.6 * mask.sum()).all() and (counts[0] <= mask.sum()).all()


def test_exact_field_is_recovered_exactly():
    field = exact_field(KPTS)
    kpts = ransac_voting(disc_mask(40, 30, 18)[None], field[None],
                         generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(kpts[0], KPTS.double(), atol=1e-6, rtol=0)


def test_targets_convention_round_trip():
    """Voting inverts sspe.data.targets.vector_field_targets (pixel centres at integers)."""
    masks = torch.stack([disc_mask(40, 30, 18), polygon_mask([[10, 10], [70, 15], [40, 55]])])
    kpts = torch.stack([KPTS, KPTS.flip(0) + 0.25]).double()  # (2, 3, 2)
    field = vector_field_targets(masks, kpts)  # (2, 3, 2, H, W), zero outside the masks
    voted = ransac_voting(masks, field, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(voted, kpts, atol=1e-6, rtol=0)


def test_batched_equals_consecutive_per_image_calls():
    masks = torch.stack([disc_mask(40, 30, 15), polygon_mask([[10, 10], [70, 15], [40, 55]])])
    fields = torch.stack([add_outliers(exact_field(KPTS), 0.3, seed=2),
                          add_outliers(exact_field(KPTS.flip(0)), 0.3, seed=3)])  # (2, 3, 2, H, W)
    g = torch.Generator().manual_seed(7)
    batched, batched_counts = ransac_voting(masks, fields, generator=g, return_inliers=True)
    g = torch.Generator().manual_seed(7)
    single = [ransac_voting(masks[b:b + 1], fields[b:b + 1], generator=g, return_inliers=True)
              for b in range(2)]
    assert torch.equal(batched, torch.cat([s[0] for s in single]))
    assert torch.equal(batched_counts, torch.cat([s[1] for s in single]))
    assert ((batched[1] - KPTS.flip(0).double()).norm(dim=-1) < 1.0).all()


def test_deterministic_with_fixed_generator_and_seed_changes_draws():
    mask = disc_mask(40, 30, 18)[None]
    field = add_outliers(exact_field(KPTS), 0.5, seed=4)[None]
    runs = [ransac_voting(mask, field, max_pixels=300, generator=torch.Generator().manual_seed(s),
                          return_inliers=True) for s in (3, 3, 4)]
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    assert not torch.equal(runs[0][0], runs[2][0])


@pytest.mark.parametrize("chunked", [False, True])
def test_count_inliers_matches_plain_loop(chunked, monkeypatch):
    if chunked:  # one pixel per chunk
        monkeypatch.setitem(voting._CHUNK_ELEMENTS, "cpu", 1)
    g = torch.Generator().manual_seed(0)
    n, n_hyp, m = 2, 5, 7
    hyps = torch.rand(n, n_hyp, 2, generator=g, dtype=torch.float64) * 10
    pixels = torch.rand(m, 2, generator=g, dtype=torch.float64) * 10
    pixels[3] = hyps[0, 2]  # a pixel on a hypothesis: not an inlier
    # Directions: some exactly towards hypotheses, the rest random.
    angle = torch.rand(n, m, generator=g, dtype=torch.float64) * 2 * math.pi
    dirs = torch.stack([angle.cos(), angle.sin()], -1)
    for k in range(n):
        for i in range(0, m, 2):
            e = hyps[k, i % n_hyp] - pixels[i]
            if e.norm() > 0:
                dirs[k, i] = e / e.norm()
    valid = torch.rand(n, m, generator=g) < 0.8
    for cos in (0.99, 0.5):
        expected = torch.zeros(n, n_hyp, dtype=torch.int64)
        for k in range(n):
            for h in range(n_hyp):
                for i in range(m):
                    e = hyps[k, h] - pixels[i]
                    norm = float(e.norm())
                    if valid[k, i] and norm > 0 and float(e @ dirs[k, i]) / norm > cos:
                        expected[k, h] += 1
        assert expected.sum() > 0
        assert torch.equal(count_inliers(hyps, pixels, dirs, cos, valid), expected)


def test_returned_counts_are_inliers_of_returned_hypothesis():
    mask = disc_mask(40, 30, 18)
    field = add_outliers(exact_field(KPTS), 0.3, seed=5)
    kpts, counts = ransac_voting(mask[None], field[None], refine=False, return_inliers=True,
                                 generator=torch.Generator().manual_seed(0))
    ys, xs = torch.nonzero(mask, as_tuple=True)
    pixels = torch.stack([xs, ys], -1).double()
    dirs = field[:, :, ys, xs].transpose(1, 2)  # (n, m, 2)
    assert torch.equal(count_inliers(kpts[0][:, None], pixels, dirs)[:, 0], counts[0])


def test_least_squares_equals_numpy_lstsq():
    rng = np.random.default_rng(0)
    n, m = 3, 40
    pixels = rng.uniform(0, 50, (m, 2))
    angle = rng.uniform(0, 2 * np.pi, (n, m))
    dirs = np.stack([np.cos(angle), np.sin(angle)], -1)
    inliers = rng.random((n, m)) < 0.6
    points, ok = least_squares_intersection(torch.from_numpy(pixels), torch.from_numpy(dirs),
                                            torch.from_numpy(inliers))
    assert ok.all()
    for k in range(n):
        normals = np.stack([-dirs[k, :, 1], dirs[k, :, 0]], -1)[inliers[k]]  # rows n_i
        rhs = (normals * pixels[inliers[k]]).sum(-1)  # n_i . p_i
        expected = np.linalg.lstsq(normals, rhs, rcond=None)[0]
        np.testing.assert_allclose(points[k].numpy(), expected, rtol=0, atol=1e-9)


def test_least_squares_ill_posed_and_intersections_of_parallel_lines():
    pixels = torch.tensor([[0.0, 0.0], [0.0, 1.0], [3.0, 3.0]], dtype=torch.float64)
    dirs = torch.tensor([[[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]], dtype=torch.float64)
    points, ok = least_squares_intersection(pixels, dirs, torch.tensor([[True, True, False]]))
    assert not ok[0] and torch.isnan(points[0]).all()  # only parallel inlier lines
    p, ok = line_intersections(pixels[[0, 0]], dirs[0, [0, 0]], pixels[[1, 2]], dirs[0, [1, 2]])
    assert ok.tolist() == [False, True] and torch.isnan(p[0]).all()
    torch.testing.assert_close(p[1], torch.tensor([3.0, 0.0], dtype=torch.float64))


def test_parallel_lines_degenerate_case():
    mask = torch.zeros(H, W, dtype=torch.bool)
    mask[20, 10:50] = True  # one row of pixels
    kpts = torch.tensor([[30.0, 20.0], [70.0, 20.0], [30.0, 45.0]])  # on the row, on it, off it
    kpts_hat, counts = ransac_voting(mask[None], exact_field(kpts)[None], return_inliers=True,
                                     max_rounds=3, generator=torch.Generator().manual_seed(0))
    # All lines coincide with the row for the first two keypoints: every pair is parallel.
    assert torch.isnan(kpts_hat[0, :2]).all() and counts[0, :2].tolist() == [0, 0]
    torch.testing.assert_close(kpts_hat[0, 2], kpts[2].double(), atol=1e-6, rtol=0)


@pytest.mark.parametrize("n_pixels", [0, 1])
def test_tiny_masks_give_nan(n_pixels):
    masks = torch.zeros(2, H, W, dtype=torch.bool)
    masks[0, 5, 5:5 + n_pixels] = True
    masks[1] = disc_mask(40, 30, 10)
    kpts, counts = ransac_voting(masks, exact_field(KPTS)[None].expand(2, -1, -1, -1, -1),
                                 return_inliers=True, generator=torch.Generator().manual_seed(0))
    assert torch.isnan(kpts[0]).all() and (counts[0] == 0).all()
    assert torch.isfinite(kpts[1]).all()


def test_non_unit_vectors_are_normalised_and_zero_vectors_ignored():
    mask = disc_mask(40, 30, 18)[None]
    field = add_outliers(exact_field(KPTS), 0.3, seed=6)
    scale = torch.rand(1, 3, 1, H, W, generator=torch.Generator().manual_seed(1), dtype=field.dtype)
    a = ransac_voting(mask, field[None], generator=torch.Generator().manual_seed(0))
    b = ransac_voting(mask, field[None] * (0.1 + 5 * scale),
                      generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b, atol=1e-9, rtol=0)
    zeroed = field.clone()
    zeroed[0, :, :, :50] = 0.0  # most pixels carry no vector for keypoint 0
    zeroed[2] = 0.0  # no pixel votes for keypoint 2
    kpts = ransac_voting(mask, zeroed[None], generator=torch.Generator().manual_seed(0))
    assert (kpts[0, 0] - KPTS[0]).norm() < 1.0 and torch.isnan(kpts[0, 2]).all()


def test_max_pixels_subsamples():
    mask = disc_mask(40, 30, 18)[None]
    field = add_outliers(exact_field(KPTS), 0.3, seed=7)[None]
    kpts, counts = ransac_voting(mask, field, max_pixels=200, return_inliers=True,
                                 generator=torch.Generator().manual_seed(0))
    assert (counts <= 200).all() and (counts > 100).all()
    assert ((kpts[0] - KPTS.double()).norm(dim=-1) < 1.0).all()


def test_stopping_rule():
    """A clean field stops after one round; a noisy one goes on (seen in the generator's state)."""
    mask = disc_mask(40, 30, 18)[None]
    for outliers, stops_early in ((0.0, True), (0.95, False)):
        field = add_outliers(exact_field(KPTS), outliers, seed=8)[None]
        states = []
        for rounds in (1, 20):
            g = torch.Generator().manual_seed(0)
            ransac_voting(mask, field, max_rounds=rounds, generator=g)
            states.append(torch.rand(1, generator=g))
        assert torch.equal(states[0], states[1]) == stops_early


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu_with_cpu_generator():
    mask = disc_mask(40, 30, 18)[None]
    field = add_outliers(exact_field(KPTS, dtype=torch.float32), 0.3, seed=9)[None]
    cpu = ransac_voting(mask, field, generator=torch.Generator().manual_seed(0))
    gpu = ransac_voting(mask.cuda(), field.cuda(), generator=torch.Generator().manual_seed(0))
    assert gpu.device.type == "cuda"
    torch.testing.assert_close(gpu.cpu(), cpu, atol=1e-3, rtol=0)


def test_voting_rejects_bad_inputs():
    mask = disc_mask(40, 30, 18)[None]
    field = exact_field(KPTS)[None]
    with pytest.raises(ValueError, match=r"mask of shape \(B, H, W\).*\(60, 80\)"):
        ransac_voting(mask[0], field)
    with pytest.raises(ValueError, match="bool"):
        ransac_voting(mask.float(), field)
    with pytest.raises(ValueError, match=r"vectors of shape \(B, n, 2, H, W\).*\(1, 6, 60, 80\)"):
        ransac_voting(mask, field.reshape(1, 6, H, W))
    with pytest.raises(ValueError, match=r"\(1, 3, 2, 60, 79\)"):
        ransac_voting(mask, field[..., :-1])
    with pytest.raises(ValueError, match=r"got \(2, 3, 2, 60, 80\)"):
        ransac_voting(mask, field.expand(2, -1, -1, -1, -1))
    with pytest.raises(ValueError, match="floating-point"):
        ransac_voting(mask, field.long())
    with pytest.raises(ValueError, match="torch tensors"):
        ransac_voting(mask.numpy(), field)
    for kwargs, word in (({"inlier_cos": 1.0}, "inlier_cos"), ({"confidence": 0.0}, "confidence"),
                         ({"n_hypotheses": 0}, "n_hypotheses"), ({"max_rounds": 0}, "max_rounds"),
                         ({"max_pixels": 1}, "max_pixels"), ({"generator": 0}, "generator")):
        with pytest.raises(ValueError, match=word):
            ransac_voting(mask, field, **kwargs)


# --- PnP -------------------------------------------------------------------------------------

K_LM = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
KPTS_3D = np.array([[0, 0, 0], [50, 10, -20], [-40, 35, 15], [20, -45, 30], [-30, -20, -40],
                    [45, 40, 35], [-50, 5, 40], [10, 50, -35], [35, -30, -45]], dtype=np.float64)


def rotation(axis, angle_deg):
    rvec = np.asarray(axis, np.float64) / np.linalg.norm(axis) * np.radians(angle_deg)
    return cv2.Rodrigues(rvec)[0]


def project(points, K, R, t):
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def rotation_error_deg(R1, R2):
    return np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1.0, 1.0)))


R_GT = rotation([0.3, -0.8, 0.5], 140.0)
T_GT = np.array([30.0, -20.0, 700.0])


@pytest.mark.parametrize("method", ["epnp+iterative", "epnp", "iterative"])
def test_pnp_recovers_exact_pose(method):
    R, t = solve_pnp(KPTS_3D, project(KPTS_3D, K_LM, R_GT, T_GT), K_LM, method)
    assert R.shape == (3, 3) and t.shape == (3,) and R.dtype == t.dtype == np.float64
    assert rotation_error_deg(R, R_GT) < 0.01
    assert np.linalg.norm(t - T_GT) < 1e-3  # mm at 700 mm


def test_pnp_degrades_gracefully_with_noise():
    rng = np.random.default_rng(0)
    errors = []
    for sigma in (0.5, 2.0):
        kpts_2d = project(KPTS_3D, K_LM, R_GT, T_GT) + rng.normal(0, sigma, (9, 2))
        R, t = solve_pnp(KPTS_3D, kpts_2d, K_LM)
        errors.append((rotation_error_deg(R, R_GT), np.linalg.norm(t - T_GT)))
    assert errors[0][0] < 2.0 and errors[0][1] < 20.0  # half a pixel: ~1 deg, ~1-2 % of depth
    assert errors[1][0] < 8.0 and errors[1][1] < 80.0


def test_pnp_rejects_bad_inputs():
    kpts_2d = project(KPTS_3D, K_LM, R_GT, T_GT)
    with pytest.raises(ValueError, match=r"kpts_3d of shape \(n, 3\), got \(9, 2\)"):
        solve_pnp(KPTS_3D[:, :2], kpts_2d, K_LM)
    with pytest.raises(ValueError, match=r"kpts_2d of shape \(9, 2\).*got \(8, 2\)"):
        solve_pnp(KPTS_3D, kpts_2d[:8], K_LM)
    with pytest.raises(ValueError, match="at least 4 correspondences, got 3"):
        solve_pnp(KPTS_3D[:3], kpts_2d[:3], K_LM)
    with pytest.raises(ValueError, match=r"K of shape \(3, 3\), got \(3, 4\)"):
        solve_pnp(KPTS_3D, kpts_2d, np.zeros((3, 4)))
    bad = kpts_2d.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite kpts_2d"):
        solve_pnp(KPTS_3D, bad, K_LM)
    with pytest.raises(ValueError, match="method"):
        solve_pnp(KPTS_3D, kpts_2d, K_LM, method="p3p")


def test_pnp_failure_signal(monkeypatch):
    with pytest.raises(PnPFailure):  # all 3D points identical: OpenCV finds no pose
        solve_pnp(np.zeros((9, 3)), project(KPTS_3D, K_LM, R_GT, T_GT), K_LM)
    kpts_2d = project(KPTS_3D, K_LM, R_GT, T_GT)
    monkeypatch.setattr(geometry.cv2, "solvePnP", lambda *a, **k: (False, None, None))
    with pytest.raises(PnPFailure, match="no finite pose"):
        solve_pnp(KPTS_3D, kpts_2d, K_LM)

    def raising(*args, **kwargs):
        raise cv2.error("synthetic failure")
    monkeypatch.setattr(geometry.cv2, "solvePnP", raising)
    with pytest.raises(PnPFailure, match="raised"):
        solve_pnp(KPTS_3D, kpts_2d, K_LM)


def test_voting_pnp_end_to_end():
    height, width = 120, 160
    K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])
    t_gt = np.array([5.0, -3.0, 600.0])
    kpts_2d = project(KPTS_3D, K, R_GT, t_gt)
    field = add_outliers(exact_field(kpts_2d, height, width), 0.2, seed=10)
    masks = torch.zeros(3, height, width, dtype=torch.bool)
    masks[0] = disc_mask(*project(KPTS_3D[:1], K, R_GT, t_gt)[0], 15, height, width)
    masks[1] = masks[0]
    vectors = torch.stack([field, field, field])
    vectors[1, 1:7] = 0.0  # only 3 keypoints can be voted: too few for PnP
    R, t, valid, kpts_hat = voting_pnp(masks, vectors, KPTS_3D, torch.from_numpy(K),
                                       return_keypoints=True,
                                       generator=torch.Generator().manual_seed(0))
    assert valid.tolist() == [True, False, False]
    assert R.shape == (3, 3, 3) and t.shape == (3, 3) and kpts_hat.shape == (3, 9, 2)
    assert rotation_error_deg(R[0], R_GT) < 1.0 and np.linalg.norm(t[0] - t_gt) < 10.0
    assert np.isnan(R[1:]).all() and np.isnan(t[1:]).all()
    assert np.isnan(kpts_hat[2]).all()
    with pytest.raises(ValueError, match=r"kpts_3d of shape \(9, 3\) or \(3, 9, 3\), got \(8, 3\)"):
        voting_pnp(masks, vectors, KPTS_3D[:8], K)
    with pytest.raises(ValueError, match=r"K of shape \(3, 3\) or \(3, 3, 3\), got \(2, 3, 3\)"):
        voting_pnp(masks, vectors, KPTS_3D, np.stack([K, K]))
