"""Tests of sspe.geometry against hand-made cases, scipy's Rotation and plain loops."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from sspe.data.linemod import LINEMOD_K
from sspe.geometry import (
    BOX_EDGES,
    box_corners,
    farthest_point_sampling,
    project_points,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
    select_keypoints,
    transform_points,
)


def _random_quaternions(shape, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, 4, generator=g, dtype=dtype)


def _scipy_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices from scipy, which orders quaternions scalar last (x, y, z, w)."""
    flat = q_wxyz.reshape(-1, 4)
    return Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix().reshape(*q_wxyz.shape[:-1], 3, 3)


# --------------------------------------------------------------------------- quaternions


class TestQuaternionToRotationMatrix:
    def test_90_degrees_about_z(self):
        c = math.sqrt(0.5)
        R = quaternion_to_rotation_matrix(torch.tensor([c, 0.0, 0.0, c], dtype=torch.float64))
        expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        torch.testing.assert_close(R, expected, atol=1e-15, rtol=0)

    def test_180_degrees_about_x(self):
        R = quaternion_to_rotation_matrix(torch.tensor([0.0, 1.0, 0.0, 0.0]))
        torch.testing.assert_close(R, torch.diag(torch.tensor([1.0, -1.0, -1.0])))

    def test_matches_scipy_batched(self):
        q = _random_quaternions((4, 5, 3))
        R = quaternion_to_rotation_matrix(q)
        assert R.shape == (4, 5, 3, 3, 3)
        np.testing.assert_allclose(R.numpy(), _scipy_matrix(q.numpy()), atol=1e-13)

    def test_orthonormal_with_det_one(self):
        R = quaternion_to_rotation_matrix(_random_quaternions((200,), seed=1))
        eye = torch.eye(3, dtype=torch.float64).expand(200, 3, 3)
        torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=1e-13, rtol=0)
        torch.testing.assert_close(torch.linalg.det(R), torch.ones(200, dtype=torch.float64))

    def test_scaled_quaternion_gives_same_rotation(self):
        q = _random_quaternions((10,), seed=2)
        scales = torch.tensor([1e-3, 0.5, 7.0, -3.0, 1e4] * 2, dtype=torch.float64)[:, None]
        torch.testing.assert_close(quaternion_to_rotation_matrix(q * scales),
                                   quaternion_to_rotation_matrix(q), atol=1e-13, rtol=0)

    def test_keeps_dtype_and_device(self):
        q = _random_quaternions((3,), dtype=torch.float32)
        R = quaternion_to_rotation_matrix(q)
        assert R.dtype == torch.float32 and R.device == q.device

    def test_gradcheck(self):
        q = _random_quaternions((3, 2), seed=3).requires_grad_(True)
        assert torch.autograd.gradcheck(quaternion_to_rotation_matrix, (q,))

    @pytest.mark.parametrize("value", [0.0, float("nan"), float("inf")])
    def test_degenerate_quaternion_rejected(self, value):
        q = _random_quaternions((3,), seed=4)
        q[1] = value
        with pytest.raises(ValueError, match=r"quaternion q\[1\]"):
            quaternion_to_rotation_matrix(q)

    def test_single_zero_quaternion_rejected(self):
        with pytest.raises(ValueError, match="zero or non-finite norm"):
            quaternion_to_rotation_matrix(torch.zeros(4))

    @pytest.mark.parametrize("bad", [torch.zeros(3, 3), torch.zeros(4, dtype=torch.int64), np.ones(4)])
    def test_bad_inputs_rejected(self, bad):
        with pytest.raises(ValueError, match=r"q"):
            quaternion_to_rotation_matrix(bad)

    def test_wrong_shape_message_names_shapes(self):
        with pytest.raises(ValueError, match=r"\(\.\.\., 4\), got \(2, 3\)"):
            quaternion_to_rotation_matrix(torch.ones(2, 3))


class TestRotationMatrixToQuaternion:
    def test_round_trip_batched(self):
        q = _random_quaternions((6, 7), seed=5)
        q = q / q.norm(dim=-1, keepdim=True)
        q = torch.where(q[..., :1] < 0, -q, q)
        q_back = rotation_matrix_to_quaternion(quaternion_to_rotation_matrix(q))
        assert q_back.shape == (6, 7, 4)
        torch.testing.assert_close(q_back, q, atol=1e-13, rtol=0)
        assert bool((q_back[..., 0] >= 0).all())

    def test_matches_scipy(self):
        R = Rotation.random(300, random_state=6).as_matrix()
        q = rotation_matrix_to_quaternion(torch.from_numpy(R)).numpy()
        q_ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]  # to (w, x, y, z)
        q_ref = np.where(q_ref[:, :1] < 0, -q_ref, q_ref)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)

    @pytest.mark.parametrize("axis", [0, 1, 2])
    def test_near_180_degrees_is_robust(self, axis):
        # Every pivot but one is tiny here: a trace-only formula would divide by ~0.
        for angle in [math.pi, math.pi - 1e-9, math.pi - 1e-4]:
            rotvec = np.zeros(3)
            rotvec[axis] = angle
            rotvec += np.array([1e-7, -2e-7, 3e-7])
            R = torch.from_numpy(Rotation.from_rotvec(rotvec).as_matrix())
            q = rotation_matrix_to_quaternion(R)
            assert q[0] >= 0
            torch.testing.assert_close(torch.linalg.vector_norm(q), torch.tensor(1.0, dtype=torch.float64))
            torch.testing.assert_close(quaternion_to_rotation_matrix(q), R, atol=1e-12, rtol=0)

    def test_identity(self):
        q = rotation_matrix_to_quaternion(torch.eye(3))
        torch.testing.assert_close(q, torch.tensor([1.0, 0.0, 0.0, 0.0]))

    def test_bad_inputs_rejected(self):
        with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\), got \(2, 3, 4\)"):
            rotation_matrix_to_quaternion(torch.zeros(2, 3, 4))
        with pytest.raises(ValueError, match="finite"):
            rotation_matrix_to_quaternion(torch.full((3, 3), float("nan")))


# --------------------------------------------------------------------------- transforms


def _random_pose(rng):
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-50, 50, 3) + np.array([0.0, 0.0, 600.0])
    return R, t


def _loop_transform(points, R, t):
    return np.array([R @ p + t for p in points])


def _loop_project(points, K, R, t):
    out = []
    for p in points:
        h = K @ (R @ p + t)
        out.append([h[0] / h[2], h[1] / h[2]])
    return np.array(out)


class TestTransformAndProject:
    def test_transform_matches_loop(self):
        rng = np.random.default_rng(0)
        points = rng.normal(size=(20, 3)) * 40
        R, t = _random_pose(rng)
        np.testing.assert_allclose(transform_points(points, R, t), _loop_transform(points, R, t), atol=1e-10)

    def test_project_matches_loop(self):
        rng = np.random.default_rng(1)
        points = rng.normal(size=(20, 3)) * 40
        R, t = _random_pose(rng)
        uv = project_points(points, LINEMOD_K, R, t)
        assert isinstance(uv, np.ndarray) and uv.shape == (20, 2) and uv.dtype == np.float64
        np.testing.assert_allclose(uv, _loop_project(points, LINEMOD_K, R, t), atol=1e-9)

    def test_project_hand_case(self):
        K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
        uv = project_points([[10.0, -20.0, 0.0]], K, np.eye(3), [0.0, 0.0, 100.0])
        np.testing.assert_allclose(uv, [[320.0 + 500.0 * 0.1, 240.0 - 400.0 * 0.2]])

    def test_batched_broadcasting_matches_loop(self):
        rng = np.random.default_rng(2)
        points = rng.normal(size=(11, 3)) * 30  # shared by all poses
        poses = [_random_pose(rng) for _ in range(4)]
        R = np.stack([p[0] for p in poses])  # (4, 3, 3)
        t = np.stack([p[1] for p in poses])  # (4, 3)
        uv = project_points(points, LINEMOD_K, R, t)
        assert uv.shape == (4, 11, 2)
        for b in range(4):
            np.testing.assert_allclose(uv[b], _loop_project(points, LINEMOD_K, R[b], t[b]), atol=1e-9)
        xyz = transform_points(points[None].repeat(4, 0), R, t[:, :, None])  # (3, 1) columns accepted
        for b in range(4):
            np.testing.assert_allclose(xyz[b], _loop_transform(points, R[b], t[b]), atol=1e-10)

    def test_numpy_and_torch_agree(self):
        rng = np.random.default_rng(3)
        points = rng.normal(size=(2, 8, 3)) * 30
        R = Rotation.random(2, random_state=4).as_matrix()
        t = rng.uniform(-20, 20, (2, 3)) + [0.0, 0.0, 500.0]
        uv_np = project_points(points, LINEMOD_K, R, t)
        uv_t = project_points(torch.from_numpy(points), torch.from_numpy(LINEMOD_K),
                              torch.from_numpy(R), torch.from_numpy(t))
        assert isinstance(uv_t, torch.Tensor) and uv_t.dtype == torch.float64
        np.testing.assert_allclose(uv_t.numpy(), uv_np, atol=1e-12)
        xyz_t = transform_points(torch.from_numpy(points), torch.from_numpy(R), torch.from_numpy(t))
        np.testing.assert_allclose(xyz_t.numpy(), transform_points(points, R, t), atol=1e-12)

    def test_mixed_numpy_and_torch_follow_the_tensor(self):
        points = torch.ones(5, 3, dtype=torch.float32)
        uv = project_points(points, LINEMOD_K, np.eye(3), np.array([0.0, 0.0, 100.0]))
        assert isinstance(uv, torch.Tensor) and uv.dtype == torch.float32
        expected = project_points(np.ones((5, 3)), LINEMOD_K, np.eye(3), [0.0, 0.0, 100.0])
        np.testing.assert_allclose(uv.numpy(), expected, rtol=1e-6)

    def test_points_behind_camera_are_nan(self):
        points = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -100.0], [5.0, 5.0, -200.0]])
        uv = project_points(points, LINEMOD_K, np.eye(3), [0.0, 0.0, 100.0])  # depths 110, 0, -100
        assert np.isfinite(uv[0]).all()
        assert np.isnan(uv[1:]).all()

    def test_behind_camera_gives_zero_gradient_not_nan(self):
        points = torch.tensor([[0.0, 0.0, 10.0], [0.0, 0.0, -200.0]], dtype=torch.float64)
        t = torch.tensor([1.0, 2.0, 100.0], dtype=torch.float64, requires_grad=True)
        uv = project_points(points, torch.from_numpy(LINEMOD_K), torch.eye(3, dtype=torch.float64), t)
        assert torch.isnan(uv[1]).all()
        uv[0].sum().backward()
        assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0

    def test_gradcheck(self):
        rng = np.random.default_rng(5)
        points = torch.from_numpy(rng.normal(size=(6, 3)) * 30).requires_grad_(True)
        R = torch.from_numpy(Rotation.random(random_state=6).as_matrix()).requires_grad_(True)
        t = torch.tensor([3.0, -4.0, 500.0], dtype=torch.float64, requires_grad=True)
        K = torch.from_numpy(LINEMOD_K.copy()).requires_grad_(True)
        assert torch.autograd.gradcheck(project_points, (points, K, R, t))
        assert torch.autograd.gradcheck(transform_points, (points, R, t))

    @pytest.mark.parametrize(
        "points, R, t, pattern",
        [
            (np.zeros((5, 2)), np.eye(3), np.zeros(3), r"points of shape \(\.\.\., N, 3\), got \(5, 2\)"),
            (np.zeros(3), np.eye(3), np.zeros(3), r"points of shape \(\.\.\., N, 3\), got \(3,\)"),
            (np.zeros((5, 3)), np.eye(4), np.zeros(3), r"R of shape \(\.\.\., 3, 3\), got \(4, 4\)"),
            (np.zeros((5, 3)), np.eye(3), np.zeros(4), r"t of shape .*, got \(4,\)"),
            (np.zeros((2, 5, 3)), np.zeros((3, 3, 3)), np.zeros(3), r"do not broadcast"),
        ],
    )
    def test_bad_shapes_rejected(self, points, R, t, pattern):
        with pytest.raises(ValueError, match=pattern):
            transform_points(points, R, t)
        with pytest.raises(ValueError, match=pattern):
            project_points(points, LINEMOD_K, R, t)

    def test_bad_K_rejected(self):
        with pytest.raises(ValueError, match=r"K of shape \(\.\.\., 3, 3\), got \(3, 4\)"):
            project_points(np.zeros((5, 3)), np.zeros((3, 4)), np.eye(3), np.zeros(3))


# --------------------------------------------------------------------------- keypoints


def _naive_fps(points, n, start):
    """O(N n^2) reference: recompute each candidate's distance to every chosen point."""
    chosen, seeds = [], []
    if isinstance(start, int):
        chosen.append(start)
    else:
        seeds.append(np.asarray(start, dtype=np.float64))
    while len(chosen) < n:
        best, best_d = None, -1.0
        for i, p in enumerate(points):
            d = min(float(np.sum((p - q) ** 2)) for q in seeds + [points[j] for j in chosen])
            if d > best_d:
                best, best_d = i, d
        chosen.append(best)
    return np.array(chosen)


class TestFarthestPointSampling:
    def test_matches_naive_loop_from_index(self):
        points = np.random.default_rng(7).normal(size=(60, 3))
        pts, idx = farthest_point_sampling(points, 10, start=4, return_indices=True)
        np.testing.assert_array_equal(idx, _naive_fps(points, 10, 4))
        np.testing.assert_array_equal(pts, points[idx])
        assert idx[0] == 4 and pts.dtype == np.float64 and pts.shape == (10, 3)

    def test_matches_naive_loop_from_seed_point(self):
        points = np.random.default_rng(8).uniform(-1, 1, size=(50, 3))
        seed = np.array([0.1, -0.2, 0.3])
        pts, idx = farthest_point_sampling(points, 8, start=seed, return_indices=True)
        np.testing.assert_array_equal(idx, _naive_fps(points, 8, seed))
        assert not np.any(np.all(pts == seed, axis=1))  # the seed is not returned

    def test_first_pick_is_farthest_from_seed(self):
        points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, -2.0]])
        pts = farthest_point_sampling(points, 2, start=np.zeros(3))
        np.testing.assert_array_equal(pts, [[0.0, 3.0, 0.0], [0.0, 0.0, -2.0]])

    def test_accepts_torch_points(self):
        points = np.random.default_rng(9).normal(size=(30, 3))
        np.testing.assert_array_equal(farthest_point_sampling(torch.from_numpy(points), 5, 0),
                                      farthest_point_sampling(points, 5, 0))

    @pytest.mark.parametrize(
        "points, n, start, pattern",
        [
            (np.zeros((5, 2)), 2, 0, r"points of shape \(N, 3\) with N >= 1, got \(5, 2\)"),
            (np.zeros((5, 3)), 6, 0, r"n an int in \[1, 5\]"),
            (np.zeros((5, 3)), 0, 0, r"n an int in \[1, 5\]"),
            (np.zeros((5, 3)), 2, 5, r"start index in \[0, 5\)"),
            (np.zeros((5, 3)), 2, np.zeros(2), r"\(3,\) point, got shape \(2,\)"),
            (np.full((5, 3), np.nan), 2, 0, r"finite points"),
        ],
    )
    def test_bad_inputs_rejected(self, points, n, start, pattern):
        with pytest.raises(ValueError, match=pattern):
            farthest_point_sampling(points, n, start)


class TestSelectKeypoints:
    def test_box_mesh_gives_centre_and_corners(self):
        centre = np.array([10.0, -5.0, 2.0])
        mesh = trimesh.creation.box(extents=(40.0, 60.0, 80.0),
                                    transform=trimesh.transformations.translation_matrix(centre))
        kpts = select_keypoints(mesh)
        assert kpts.shape == (9, 3) and kpts.dtype == np.float64
        np.testing.assert_allclose(kpts[0], centre)
        corners = centre + np.array([[sx, sy, sz] for sx in (-20, 20) for sy in (-30, 30) for sz in (-40, 40)])
        assert {tuple(c) for c in np.round(kpts[1:], 9)} == {tuple(c) for c in np.round(corners, 9)}

    def test_points_equal_mesh_and_follow_fps(self):
        points = np.random.default_rng(10).normal(size=(80, 3)) * [10.0, 20.0, 30.0]
        kpts = select_keypoints(points, n=5)
        centre = 0.5 * (points.min(0) + points.max(0))
        np.testing.assert_allclose(kpts[0], centre)
        np.testing.assert_array_equal(kpts[1:], points[_naive_fps(points, 4, centre)])

    def test_n_one_is_the_centre(self):
        np.testing.assert_allclose(select_keypoints(np.array([[0.0, 0, 0], [2.0, 4, 6]]), n=1), [[1.0, 2, 3]])

    def test_bad_inputs_rejected(self):
        with pytest.raises(ValueError, match=r"points_or_mesh of shape \(N, 3\)"):
            select_keypoints(np.zeros((4, 2)))
        with pytest.raises(ValueError, match=r"n an int in \[1, 5\]"):
            select_keypoints(np.zeros((4, 3)), n=6)


def test_as_hw_takes_a_pair_of_whole_pixels():
    import numpy as np
    import pytest

    from sspe.geometry import as_hw

    assert as_hw((480, 640), "size") == (480, 640) and as_hw(np.array([64, 32]), "size") == (64, 32)
    assert isinstance(as_hw((np.int64(8), 8.0), "size", minimum=8)[0], int)
    with pytest.raises(ValueError, match=r"expected size as \(H, W\), got 64"):
        as_hw(64, "size")
    with pytest.raises(ValueError, match=r"expected size as \(H, W\)"):
        as_hw((1, 2, 3), "size")
    with pytest.raises(ValueError, match="whole pixels"):
        as_hw((64.5, 64), "size")
    with pytest.raises(ValueError, match=r"out_hw of at least \(8, 8\), got \(4, 64\)"):
        as_hw((4, 64), "out_hw", minimum=8)
    with pytest.raises(ValueError, match=r"at least \(1, 1\)"):
        as_hw((0, 64), "size")


def test_box_corners_and_edges():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3)) * [10.0, 20.0, 5.0]
    corners = box_corners(points)
    lo, hi = points.min(0), points.max(0)
    expected = {tuple(c) for c in itertools.product(*zip(lo, hi))}
    assert {tuple(c) for c in corners} == expected
    assert len(set(BOX_EDGES)) == 12
    for a, b in BOX_EDGES:  # each edge changes exactly one coordinate
        assert np.sum(corners[a] != corners[b]) == 1
    with pytest.raises(ValueError, match="points"):
        box_corners(np.zeros((0, 3)))
