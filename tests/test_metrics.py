"""Tests of sspe.metrics: hand-computed cases, plain loops and brute-force nearest neighbours."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sspe.data.linemod import LINEMOD_K, SYMMETRIC_OBJECT_IDS
from sspe.metrics import (
    add,
    add_s,
    is_correct_add,
    is_correct_proj2d,
    proj_2d,
    recall_summary,
    rotation_error_deg,
    translation_error,
)

T_GT = np.array([10.0, -20.0, 700.0])


def _rot_z(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def _cylinder_points(radius=30.0, height=80.0, n_angle=36, n_height=5) -> np.ndarray:
    """Points on a cylinder about the z axis, evenly spaced in angle (10 degrees apart)."""
    angles = np.arange(n_angle) * 2 * np.pi / n_angle
    zs = np.linspace(-height / 2, height / 2, n_height)
    return np.array([[radius * np.cos(a), radius * np.sin(a), z] for z in zs for a in angles])


@pytest.fixture
def points():
    return np.random.default_rng(0).normal(size=(50, 3)) * [30.0, 20.0, 40.0]


@pytest.fixture
def pose_pair():
    rng = np.random.default_rng(1)
    R_gt = Rotation.random(random_state=2).as_matrix()
    R_est = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix() @ R_gt
    t_est = T_GT + rng.normal(size=3) * 5
    return R_est, t_est, R_gt, T_GT


# --------------------------------------------------------------------------- ADD / ADD-S


class TestAdd:
    def test_matches_plain_loop(self, points, pose_pair):
        R_e, t_e, R_g, t_g = pose_pair
        expected = np.mean([np.linalg.norm((R_e @ p + t_e) - (R_g @ p + t_g)) for p in points])
        assert add(points, R_e, t_e, R_g, t_g) == pytest.approx(expected, rel=1e-12)

    def test_translation_only_error_equals_shift(self, points):
        R = Rotation.random(random_state=3).as_matrix()
        shift = np.array([3.0, -4.0, 12.0])  # |shift| = 13
        assert add(points, R, T_GT + shift, R, T_GT) == pytest.approx(13.0, rel=1e-12)
        assert add_s(points, R, T_GT + shift, R, T_GT) <= 13.0 + 1e-9

    def test_known_rotation(self):
        # A ring of radius r turned by theta about its axis: every point moves 2 r sin(theta / 2).
        ring = _cylinder_points(radius=25.0, n_height=1)
        error = add(ring, _rot_z(60.0), T_GT, np.eye(3), T_GT)
        assert error == pytest.approx(2 * 25.0 * math.sin(math.radians(30.0)), rel=1e-12)

    def test_perfect_pose_is_zero(self, points, pose_pair):
        _, _, R_g, t_g = pose_pair
        assert add(points, R_g, t_g, R_g, t_g) == pytest.approx(0.0, abs=1e-12)
        assert add_s(points, R_g, t_g, R_g, t_g) == pytest.approx(0.0, abs=1e-12)

    def test_column_translations_accepted(self, points, pose_pair):
        R_e, t_e, R_g, t_g = pose_pair
        assert add(points, R_e, t_e[:, None], R_g, t_g[:, None]) == add(points, R_e, t_e, R_g, t_g)

    def test_non_finite_estimate_is_a_failure(self, points, pose_pair):
        _, _, R_g, t_g = pose_pair
        nan_t = np.full(3, np.nan)
        assert add(points, R_g, nan_t, R_g, t_g) == math.inf
        assert add_s(points, np.full((3, 3), np.nan), t_g, R_g, t_g) == math.inf


class TestAddS:
    def test_matches_brute_force_nearest_neighbour(self, points, pose_pair):
        R_e, t_e, R_g, t_g = pose_pair
        est = points @ R_e.T + t_e
        gt = points @ R_g.T + t_g
        expected = np.mean([min(np.linalg.norm(g - e) for e in est) for g in gt])
        assert add_s(points, R_e, t_e, R_g, t_g) == pytest.approx(expected, rel=1e-12)
        assert add_s(points, R_e, t_e, R_g, t_g) <= add(points, R_e, t_e, R_g, t_g)

    def test_direction_is_gt_to_nearest_estimate(self, pose_pair):
        # On a clustered point set the two directions differ; the metric is gt -> nearest estimate.
        rng = np.random.default_rng(8)
        points = np.concatenate([rng.normal(size=(30, 3)), rng.normal(size=(3, 3)) + 60.0])
        R_e, t_e, R_g, t_g = pose_pair
        est = points @ R_e.T + t_e
        gt = points @ R_g.T + t_g
        d = np.linalg.norm(gt[:, None, :] - est[None, :, :], axis=-1)  # (gt, est)
        gt_to_est, est_to_gt = d.min(axis=1).mean(), d.min(axis=0).mean()
        assert abs(gt_to_est - est_to_gt) > 1e-3
        assert add_s(points, R_e, t_e, R_g, t_g) == pytest.approx(gt_to_est, rel=1e-12)

    def test_symmetric_object_turned_about_its_axis(self):
        # A cylinder turned 180 degrees about its axis looks the same: ADD is large, ADD-S ~0.
        cylinder = _cylinder_points(radius=30.0)
        R_gt = Rotation.random(random_state=4).as_matrix()
        R_est = R_gt @ _rot_z(180.0)
        assert add(cylinder, R_est, T_GT, R_gt, T_GT) == pytest.approx(60.0, rel=1e-9)  # 2 r
        assert add_s(cylinder, R_est, T_GT, R_gt, T_GT) == pytest.approx(0.0, abs=1e-9)

    def test_box_turned_180_degrees(self):
        corners = np.array([[x, y, z] for x in (-20, 20) for y in (-30, 30) for z in (-50, 50)], float)
        R_est = _rot_z(180.0)
        assert add(corners, R_est, T_GT, np.eye(3), T_GT) == pytest.approx(2 * math.hypot(20, 30))
        assert add_s(corners, R_est, T_GT, np.eye(3), T_GT) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------- projection, R, t errors


class TestProj2d:
    def test_hand_case(self):
        K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
        points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
        # A shift of 2 mm in x at 100 mm depth moves every pixel by 500 * 2 / 100 = 10 px.
        error = proj_2d(points, K, np.eye(3), [2.0, 0.0, 100.0], np.eye(3), [0.0, 0.0, 100.0])
        assert error == pytest.approx(10.0, rel=1e-12)

    def test_matches_plain_loop(self, points, pose_pair):
        R_e, t_e, R_g, t_g = pose_pair

        def pix(p, R, t):
            h = LINEMOD_K @ (R @ p + t)
            return h[:2] / h[2]

        expected = np.mean([np.linalg.norm(pix(p, R_e, t_e) - pix(p, R_g, t_g)) for p in points])
        assert proj_2d(points, LINEMOD_K, R_e, t_e, R_g, t_g) == pytest.approx(expected, rel=1e-12)

    def test_estimate_behind_camera_is_a_failure(self, points):
        assert proj_2d(points, LINEMOD_K, np.eye(3), [0.0, 0.0, -700.0], np.eye(3), T_GT) == math.inf

    def test_ground_truth_behind_camera_rejected(self, points):
        with pytest.raises(ValueError, match="in front of the camera"):
            proj_2d(points, LINEMOD_K, np.eye(3), T_GT, np.eye(3), [0.0, 0.0, -700.0])

    def test_bad_K_rejected(self, points):
        with pytest.raises(ValueError, match=r"K of shape \(3, 3\), got \(3, 4\)"):
            proj_2d(points, np.zeros((3, 4)), np.eye(3), T_GT, np.eye(3), T_GT)


class TestRotationTranslationErrors:
    @pytest.mark.parametrize("deg", [0.0, 1e-6, 30.0, 90.0, 179.0, 180.0])
    def test_known_rotation(self, deg):
        R_gt = Rotation.random(random_state=5).as_matrix()
        axis = np.array([1.0, 2.0, -2.0]) / 3.0
        R_est = Rotation.from_rotvec(axis * math.radians(deg)).as_matrix() @ R_gt
        assert rotation_error_deg(R_est, R_gt) == pytest.approx(deg, abs=1e-5)

    def test_clips_rounding(self):
        R = Rotation.random(random_state=6).as_matrix()
        assert rotation_error_deg(R * (1 + 1e-12), R) == pytest.approx(0.0, abs=1e-4)
        assert math.isfinite(rotation_error_deg(R * (1 + 1e-12), R))

    def test_matches_scipy_magnitude(self):
        R_a, R_b = Rotation.random(2, random_state=7).as_matrix()
        expected = np.degrees((Rotation.from_matrix(R_a).inv() * Rotation.from_matrix(R_b)).magnitude())
        assert rotation_error_deg(R_a, R_b) == pytest.approx(expected, abs=1e-8)

    def test_translation_error(self):
        assert translation_error([1.0, 2.0, 3.0], np.array([[4.0], [6.0], [3.0]])) == pytest.approx(5.0)
        assert translation_error([np.nan, 0, 0], [0.0, 0, 0]) == math.inf


# --------------------------------------------------------------------------- correctness thresholds


class TestCorrectness:
    def test_add_threshold_is_strict(self):
        assert is_correct_add(9.99, 100.0) is True
        assert is_correct_add(10.0, 100.0) is False
        assert is_correct_add(math.inf, 100.0) is False
        assert is_correct_add(19.0, 100.0, threshold=0.2) is True
        np.testing.assert_array_equal(is_correct_add([1.0, 20.0, math.inf], [100.0, 100.0, 100.0]),
                                      [True, False, False])

    def test_proj2d_threshold(self):
        assert is_correct_proj2d(4.9) is True
        assert is_correct_proj2d(5.0) is False
        np.testing.assert_array_equal(is_correct_proj2d([1.0, 6.0], threshold=10.0), [True, True])

    def test_bad_values_rejected(self):
        with pytest.raises(ValueError, match="diameter"):
            is_correct_add(1.0, 0.0)
        with pytest.raises(ValueError, match="NaN"):
            is_correct_add(math.nan, 10.0)
        with pytest.raises(ValueError, match="non-negative"):
            is_correct_proj2d(-1.0)


# --------------------------------------------------------------------------- recall summary


def _records():
    inf = math.inf
    return [
        # ape (1), asymmetric, diameter 100: 2 of 4 correct, one invalid (empty mask)
        {"obj_id": 1, "diameter": 100.0, "add": 5.0, "add_s": 1.0, "proj2d_error": 1.0},
        {"obj_id": 1, "diameter": 100.0, "add": 9.0, "add_s": 2.0, "proj2d_error": 7.0},
        {"obj_id": 1, "diameter": 100.0, "add": 15.0, "add_s": 3.0, "proj2d_error": 2.0},
        {"obj_id": 1, "diameter": 100.0, "add": inf, "add_s": inf, "proj2d_error": inf},
        # eggbox (10), symmetric: ADD-S decides; 1 of 2 correct although ADD fails both
        {"obj_id": 10, "diameter": 150.0, "add": 90.0, "add_s": 3.0},
        {"obj_id": 10, "diameter": 150.0, "add": 90.0, "add_s": 16.0},
    ]


class TestRecallSummary:
    def test_hand_built_records(self):
        s = recall_summary(_records())
        assert s["metric"] == {1: "ADD", 10: "ADD-S"}
        ape, eggbox = s["per_object"][1], s["per_object"][10]
        assert (ape["n"], ape["n_correct"], ape["n_invalid"], ape["recall"]) == (4, 2, 1, 50.0)
        assert ape["proj2d_recall"] == pytest.approx(50.0)
        assert (eggbox["n"], eggbox["n_correct"], eggbox["recall"]) == (2, 1, 50.0)
        assert eggbox["proj2d_recall"] is None
        assert s["mean_recall"] == pytest.approx(50.0)
        assert s["mean_proj2d_recall"] == pytest.approx(50.0)
        assert s["n_records"] == 6
        assert s["symmetric_ids"] == sorted(SYMMETRIC_OBJECT_IDS)

    def test_mean_weighs_objects_equally(self):
        records = [{"obj_id": 5, "diameter": 100.0, "add": 1.0}] * 3 + [
            {"obj_id": 6, "diameter": 100.0, "add": 50.0}
        ]
        s = recall_summary(records)
        assert s["per_object"][5]["recall"] == 100.0 and s["per_object"][6]["recall"] == 0.0
        assert s["mean_recall"] == pytest.approx(50.0)

    def test_symmetric_ids_override(self):
        s = recall_summary(_records(), symmetric_ids={1})
        assert s["metric"] == {1: "ADD-S", 10: "ADD"}
        assert s["per_object"][1]["recall"] == 75.0  # add_s 1, 2, 3 pass, inf fails
        assert s["per_object"][10]["recall"] == 0.0

    def test_thresholds(self):
        s = recall_summary(_records(), add_threshold=0.2, proj2d_threshold=10.0)
        assert s["per_object"][1]["recall"] == 75.0
        assert s["per_object"][1]["proj2d_recall"] == 75.0

    def test_empty(self):
        s = recall_summary([])
        assert s["per_object"] == {} and s["mean_recall"] is None and s["n_records"] == 0

    def test_missing_metric_key_rejected(self):
        with pytest.raises(ValueError, match=r"record 0 .*has no 'add_s'"):
            recall_summary([{"obj_id": 10, "diameter": 150.0, "add": 1.0}])

    def test_partial_proj2d_rejected(self):
        records = _records()
        del records[2]["proj2d_error"]
        with pytest.raises(ValueError, match=r"records \[2\] lack 'proj2d_error'"):
            recall_summary(records)

    def test_bad_records_rejected(self):
        with pytest.raises(ValueError, match="'obj_id' and 'diameter'"):
            recall_summary([{"obj_id": 1, "add": 1.0}])
        with pytest.raises(ValueError, match="NaN"):
            recall_summary([{"obj_id": 1, "diameter": 10.0, "add": math.nan}])
        with pytest.raises(ValueError, match="diameters"):
            recall_summary([{"obj_id": 1, "diameter": -1.0, "add": 1.0}])


# --------------------------------------------------------------------------- shapes


class TestShapes:
    @pytest.mark.parametrize(
        "args, pattern",
        [
            ((np.zeros((5, 2)), np.eye(3), T_GT, np.eye(3), T_GT), r"points of shape \(N, 3\).*got \(5, 2\)"),
            ((np.zeros((0, 3)), np.eye(3), T_GT, np.eye(3), T_GT), r"N >= 1, got \(0, 3\)"),
            ((np.zeros((5, 3)), np.eye(4), T_GT, np.eye(3), T_GT), r"R_est of shape \(3, 3\), got \(4, 4\)"),
            ((np.zeros((5, 3)), np.eye(3), np.zeros(4), np.eye(3), T_GT), r"t_est of shape .*got \(4,\)"),
            ((np.zeros((5, 3)), np.eye(3), T_GT, np.eye(3)[:2], T_GT), r"R_gt of shape \(3, 3\), got \(2, 3\)"),
            ((np.zeros((5, 3)), np.eye(3), T_GT, np.eye(3), np.zeros((3, 2))), r"t_gt of shape .*got \(3, 2\)"),
            ((np.zeros((5, 3)), np.eye(3), T_GT, np.eye(3), [np.nan, 0, 1]), r"finite ground-truth pose"),
            ((np.full((5, 3), np.inf), np.eye(3), T_GT, np.eye(3), T_GT), r"finite points"),
        ],
    )
    @pytest.mark.parametrize("metric", [add, add_s])
    def test_bad_inputs_rejected(self, metric, args, pattern):
        with pytest.raises(ValueError, match=pattern):
            metric(*args)

    def test_rotation_and_translation_error_shapes(self):
        with pytest.raises(ValueError, match=r"R_gt of shape \(3, 3\), got \(9,\)"):
            rotation_error_deg(np.eye(3), np.ones(9))
        with pytest.raises(ValueError, match=r"t_est of shape \(3,\) or \(3, 1\), got \(2,\)"):
            translation_error(np.zeros(2), np.zeros(3))


def test_pose_record_and_method_summary_against_a_loop():
    from sspe.metrics import method_summary, pose_record

    rng = np.random.default_rng(4)
    points = rng.normal(scale=40.0, size=(50, 3))
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1.0]])
    R_gt, t_gt = np.eye(3), np.array([10.0, -5.0, 700.0])
    diameter = float(np.max(np.linalg.norm(points[:, None] - points[None], axis=-1)))
    shifts = [0.0, 3.0, 0.05 * diameter, 0.2 * diameter]
    records = [pose_record(points, K, R_gt, t_gt + [dx, 0, 0], R_gt, t_gt, symmetric=False) for dx in shifts]
    records.append(pose_record(points, K, None, None, R_gt, t_gt, symmetric=False))  # no estimate
    records.append(pose_record(points, K, R_gt, t_gt, R_gt, t_gt, symmetric=False, valid=False))  # marked invalid
    for dx, r in zip(shifts, records):
        assert r["valid"] and r["add_error_mm"] == pytest.approx(dx) and r["trans_err_mm"] == pytest.approx(dx)
    assert [r["valid"] for r in records[4:]] == [False, False] and records[4]["add_error_mm"] is None
    s = method_summary(records, 7, diameter, symmetric=False)
    correct = sum(1 for dx in shifts if dx < 0.1 * diameter)  # the loop: ADD < 0.1 d, invalid ones fail
    assert s["add_recall"] == pytest.approx(100.0 * correct / len(records))
    assert (s["n_images"], s["n_invalid"], s["metric"]) == (6, 2, "ADD")
    assert s["mean_trans_err_mm"] == pytest.approx(np.mean(shifts))
    assert method_summary([], 7, diameter, symmetric=True)["add_recall"] == 0.0


def test_translation_error_parts_split_the_error_along_and_across_the_ray():
    from sspe.metrics import pose_record, translation_error, translation_error_parts

    t_gt = np.array([100.0, 0.0, 0.0]) + np.array([0.0, 0.0, 800.0])
    ray = t_gt / np.linalg.norm(t_gt)
    across = np.cross(ray, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    t_est = t_gt + 30.0 * ray + 40.0 * across  # 30 mm deeper, 40 mm to the side
    depth, lateral = translation_error_parts(t_est, t_gt)
    assert depth == pytest.approx(30.0) and lateral == pytest.approx(40.0)
    assert np.hypot(depth, lateral) == pytest.approx(translation_error(t_est, t_gt))
    assert translation_error_parts([np.inf, 0, 1], t_gt) == (np.inf, np.inf)
    with pytest.raises(ValueError, match="non-zero t_gt"):
        translation_error_parts([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    points = np.random.default_rng(0).normal(scale=30.0, size=(20, 3))
    r = pose_record(points, np.eye(3), np.eye(3), t_est, np.eye(3), t_gt, symmetric=False)
    assert r["depth_err_mm"] == pytest.approx(30.0) and r["lateral_err_mm"] == pytest.approx(40.0)
    invalid = pose_record(points, np.eye(3), None, None, np.eye(3), t_gt, symmetric=False)
    assert "depth_err_mm" not in invalid and not invalid["valid"]
