"""Tests of sspe.learning_curve: the metrics of a point against hand-made predictions, the file."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import sspe.learning_curve
from sspe.geometry import project_points
from sspe.learning_curve import ORACLE_KEYS, CurveProbe, mask_iou


def test_mask_iou_by_hand():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True  # 8 pixels
    b[1:3] = True  # 8 pixels, 4 shared
    assert mask_iou(a, b) == pytest.approx(4 / 12)
    assert mask_iou(a, a) == 1.0 and mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0
    with pytest.raises(ValueError, match="two \\(H, W\\) masks"):
        mask_iou(a, b[:3])


def _rotated_field(mask, kpts_2d, angle_deg):
    """(n, 2, H, W) unit vectors at ``angle_deg`` from the true directions to the keypoints."""
    H, W = mask.shape
    ys, xs = np.mgrid[0:H, 0:W]
    d = kpts_2d[:, :, None, None] - np.stack([xs, ys])[None]  # (n, 2, H, W)
    with np.errstate(invalid="ignore"):
        d = d / np.linalg.norm(d, axis=1, keepdims=True)  # NaN on a keypoint's own pixel
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1).astype(np.float32)


def test_a_point_from_hand_made_predictions(tiny_bop_root, monkeypatch):
    probe = CurveProbe(tiny_bop_root, "test", 1, np.array([[0.0, 0, 0], [30, 20, 15], [-30, 20, -15]]), 5, seed=0)
    assert len(probe.samples) == 5 and probe.samples[4]["visib_fract"] == 0  # the hidden instance
    probe.samples = probe.samples[:3]  # three visible ones
    nan_pose = (np.full((3, 3), np.nan), np.full(3, np.nan), False)
    calls = []

    def fake_predict(model, cfg, image, K, kpts_3d, device, head_gen, vote_gen, oracle_mask=None, keep_field=False,
                     window="pred"):
        i = sum(w == window for _, w in calls)
        s = probe.samples[i]
        calls.append((i, window))
        assert keep_field and oracle_mask is s["mask"] and np.array_equal(image, s["image"])
        if window == "gt":  # the oracle window: every image as good as the first
            kpts = project_points(kpts_3d, K, s["R"], s["t"])
            field = {"K": K, "mask_gt": s["mask"], "mask_pred": s["mask"],
                     "vectors": _rotated_field(s["mask"], kpts, 10.0), "kpts_2d_voted": kpts + np.array((3.0, 4.0))}
            return {"methods": {"voting": (s["R"], s["t"], True), "head": nan_pose}, "times": {}, "field": field}
        if i == 1:  # the first pass found nothing
            return {"methods": {"voting": nan_pose, "head": nan_pose}, "times": {}}
        kpts = project_points(kpts_3d, K, s["R"], s["t"])
        angle, offset = (10.0, (3.0, 4.0)) if i == 0 else (20.0, (6.0, 8.0))
        pred_mask = s["mask"].copy()
        if i == 2:  # half of the true mask's rows predicted
            rows = np.flatnonzero(pred_mask.any(1))
            pred_mask[rows[len(rows) // 2:]] = False
        field = {"K": K, "mask_gt": s["mask"], "mask_pred": pred_mask, "vectors": _rotated_field(s["mask"], kpts, angle),
                 "kpts_2d_voted": kpts + np.array(offset)}
        t = s["t"] if i == 0 else s["t"] + np.array([0.2 * probe.diameter, 0, 0])  # 0.2 d off: wrong
        return {"methods": {"voting": (s["R"], t, True), "head": nan_pose}, "times": {}, "field": field}

    monkeypatch.setattr(sspe.learning_curve, "predict", fake_predict)
    model = torch.nn.Linear(1, 1).train()
    torch.manual_seed(5)
    before = torch.get_rng_state()
    cfg = SimpleNamespace(train=SimpleNamespace(crop="object"))
    point = probe.measure(model, cfg, torch.device("cpu"))
    assert model.training and torch.equal(torch.get_rng_state(), before)  # mode and random state kept
    assert calls == [(0, "pred"), (1, "pred"), (2, "pred"), (0, "gt"), (1, "gt"), (2, "gt")]
    assert point["n_images"] == 3 and point["n_no_view"] == 1
    assert point["angle_deg"] == pytest.approx(20.0, abs=1e-3)  # median of 10, inf (no view), 20
    assert point["angle_deg_per_keypoint"] == pytest.approx([20.0] * 3, abs=1e-3)
    half = probe.samples[2]["mask"]
    rows = np.flatnonzero(half.any(1))
    iou_2 = half[rows[: len(rows) // 2]].sum() / half.sum()
    assert point["mask_iou"] == pytest.approx((1.0 + 0.0 + iou_2) / 3)
    assert point["kpt_err_px"] == pytest.approx(10.0) and point["kpt_err_px_per_keypoint"] == pytest.approx([10.0] * 3)
    assert point["add_recall"] == pytest.approx(100 / 3) and point["rot_err_deg"] == pytest.approx(0.0, abs=1e-6)
    assert point["head_add_recall"] == 0.0 and point["head_rot_err_deg"] is None
    assert point["metric"] == "ADD" and point["split"] == "test"
    oracle = point["oracle_window"]
    assert set(oracle) == set(ORACLE_KEYS)
    assert oracle["angle_deg"] == pytest.approx(10.0, abs=1e-3) and oracle["mask_iou"] == 1.0
    assert oracle["kpt_err_px"] == pytest.approx(5.0) and oracle["add_recall"] == 100.0
    assert oracle["head_add_recall"] == 0.0
    calls.clear()
    full = probe.measure(model, SimpleNamespace(train=SimpleNamespace(crop="full")), torch.device("cpu"))
    assert "oracle_window" not in full and [w for _, w in calls] == ["pred"] * 3  # no window to replace


def test_a_split_without_the_object_is_refused(tiny_bop_root):
    with pytest.raises(ValueError, match="object 9 is not annotated"):
        CurveProbe(tiny_bop_root, "test", 9, np.zeros((3, 3)), 2, seed=0)
    with pytest.raises(FileNotFoundError, match="split .test_lm. not found"):
        CurveProbe(tiny_bop_root, "test_lm", 1, np.zeros((3, 3)), 2, seed=0)
