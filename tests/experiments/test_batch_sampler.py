"""Tests of sspe.experiments.batch_sampler: exact geometry without noise, the augmentation against
warp_sample, the pixel draw, agreement with the numpy TrainingSampler in distribution, determinism."""

import cv2
import numpy as np
import pytest
import torch
from scipy import stats

from sspe.bench.sampler import synthetic_instances
from sspe.config import make_config
from sspe.data.linemod import LINEMOD_K
from sspe.experiments import head_training
from sspe.experiments.batch_sampler import CHUNK, BatchedSampler, make_sampler
from sspe.experiments.head_training import HeadOptions, TrainingSampler, sampler_key
from sspe.experiments.instances import Instances, ObjectModel
from sspe.geometry import project_points
from sspe.simulate import SimulatorConfig, mask_box

ZERO = SimulatorConfig(noise_deg=0, outlier_fraction=0, correlated_deg=0)


def config(m=16, **overrides):
    return make_config("SSPE-ours", preset="tiny", **{"model.m_vectors": m, **overrides})


def instances_of(obj, masks, Rs, ts, K=LINEMOD_K):
    """Instances from full-image masks (cropped to their boxes; an empty one keeps a (0, 0) crop)."""
    boxes = [mask_box(mk) or (0, 0, 0, 0) for mk in masks]
    crops = tuple(mk[y0:y1, x0:x1] for mk, (x0, y0, x1, y1) in zip(masks, boxes))
    n = len(masks)
    return Instances("train", obj.obj_id, np.array([(1, i, 0) for i in range(n)]), np.ones(n),
                     np.repeat(K[None], n, 0), np.array(Rs, float), np.array(ts, float), np.array(boxes), crops,
                     masks[0].shape)


@pytest.fixture(scope="module")
def small():
    """Ellipses 3-30 px across (some below m = 16 pixels), 48 instances."""
    return synthetic_instances(48, seed=3, size_px=(3.0, 30.0))


def warped(sampler, row, theta, s):
    """(crop, full-image box, R', t') of the batched sampler's augmentation of usable instance ``row``."""
    R, t, w, _, box = sampler.augment(np.array([row]), np.array([theta]), np.array([s]))
    (W, Ht), sel = w["size"][0], slice(w["first"][0], w["first"][0] + w["per"][0])
    full = np.zeros((Ht, W + CHUNK), bool)  # the row segments pasted into the target box
    full[w["j"][sel, None], w["a0"][sel, None] + np.arange(CHUNK)] = w["M"].view(-1, CHUNK).numpy()[sel]
    (x0, y0, x1, y1), (ox, oy) = box[0], w["origin"][0]
    return full[y0:y1, x0:x1], (x0 + ox, y0 + oy, x1 + ox, y1 + oy), R[0], t[0]


def angles_deg(batch, obj, K=LINEMOD_K):
    """(B, n, m) angle between each vector and the direction to its keypoint projected with R, t."""
    u, R, t = (batch[k].double().numpy() for k in ("u", "R", "t"))
    p = (obj.kpts_3d @ R.transpose(0, 2, 1) + t[:, None]) @ K.T  # (B, n, 3)
    dx = (p[..., 0] / p[..., 2])[..., None] - (u[..., 0] * K[0, 0] + K[0, 2])
    dy = (p[..., 1] / p[..., 2])[..., None] - (u[..., 1] * K[1, 1] + K[1, 2])
    angle = np.degrees(np.abs(np.arctan2(dx * u[..., 3] - dy * u[..., 2], dx * u[..., 2] + dy * u[..., 3])))
    return np.where(batch["valid"].numpy()[:, None, None], angle, np.nan)


def test_zero_noise_vectors_point_at_the_keypoints():
    obj, inst = synthetic_instances(24, seed=1)
    sampler = BatchedSampler(obj, inst, config(), HeadOptions(), ZERO, 0)
    batch = sampler.batch(40)
    assert batch["u"].shape == (40, 9, 16, 4) and batch["u"].dtype == torch.float32
    assert batch["R"].shape == (40, 3, 3) and batch["t"].shape == (40, 3) and batch["valid"].all()
    R = batch["R"].double()
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(40, 3, 3),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(40, dtype=torch.float64), atol=1e-5, rtol=0)
    u, K = batch["u"].double().numpy(), LINEMOD_K
    for b in range(40):
        kp = project_points(obj.kpts_3d, K, R[b].numpy(), batch["t"][b].double().numpy())  # independent
        x, y = u[b, ..., 0] * K[0, 0] + K[0, 2], u[b, ..., 1] * K[1, 1] + K[1, 2]
        np.testing.assert_allclose(x, np.round(x), atol=1e-3)  # pixel centres
        np.testing.assert_allclose(y, np.round(y), atol=1e-3)
        dx, dy = kp[:, :1] - x, kp[:, 1:] - y
        assert np.abs(dx * u[b, ..., 3] - dy * u[b, ..., 2]).max() < 1e-3  # the line passes through k_i
        assert (dx * u[b, ..., 2] + dy * u[b, ..., 3] > 0).all()  # towards it
        np.testing.assert_allclose(np.hypot(u[b, ..., 2], u[b, ..., 3]), 1.0, atol=1e-5)


@pytest.mark.parametrize("theta, s", [(25.0, 1.15), (-30.0, 0.8), (0.0, 1.0)])
def test_augmentation_matches_warp_sample(theta, s):
    extent = np.array([120.0, 80.0, 60.0])
    corners = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in extent], indexing="ij")).reshape(3, -1).T
    obj = ObjectModel(7, "box", np.vstack([np.zeros(3), corners]) + (5.0, -3.0, 2.0), corners, 150.0, False)
    R, t = cv2.Rodrigues(np.array([0.4, -0.7, 0.2]))[0], np.array([60.0, -40.0, 750.0])
    mask = np.zeros((480, 640), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.round(project_points(corners, LINEMOD_K, R, t)).astype(np.int32)), 1)
    inst = instances_of(obj, [mask.astype(bool)], [R], [t])
    cfg = config(**{"augment.rotate_deg": (theta, theta), "augment.scale_range": (s, s)})
    crop, box, R_ref, t_ref = TrainingSampler(obj, inst, cfg, HeadOptions(sampler="numpy"), ZERO, 0).augment_pose(
        inst.masks[0], tuple(inst.boxes[0]), inst.K[0], R, t)  # warp_sample on a window, fixed theta and s
    crop_b, box_b, R_b, t_b = warped(BatchedSampler(obj, inst, cfg, HeadOptions(), ZERO, 0), 0, theta, s)
    np.testing.assert_allclose(R_b, R_ref, atol=1e-9)
    np.testing.assert_allclose(t_b, t_ref, atol=1e-6)
    full = np.zeros((2, 600, 800), bool)  # both masks on one canvas
    for k, (c, (x0, y0, x1, y1)) in enumerate(((crop, box), (crop_b, box_b))):
        full[k, y0 + 60:y1 + 60, x0 + 80:x1 + 80] = c
    differ = int((full[0] ^ full[1]).sum())
    assert differ <= (0 if theta == 0 and s == 1 else 3), (differ, int(full[0].sum()))  # ties may round apart
    assert np.abs(np.subtract(box, box_b)).max() <= 1


def test_pixel_draw_rule():
    """Without augmentation and erasing: pixels of the mask, distinct per keypoint from m pixels on
    (both subset paths), with replacement below m, uniform over the mask; the pose unchanged."""
    obj, _ = synthetic_instances(1)
    discs = []
    for radius in (1.5, 3.2, 6.0):  # 9, 37 and 113 pixels: with replacement, keys, first distinct
        yy, xx = np.mgrid[0:480, 0:640]
        discs.append((xx - 300) ** 2 + (yy - 200) ** 2 <= radius ** 2)
    R = np.eye(3)
    inst = instances_of(obj, discs, [R] * 3, [(0.0, 0.0, 800.0)] * 3)
    counts = [int(d.sum()) for d in discs]
    assert counts[0] < 16 <= counts[1] < 64 <= counts[2]
    for i in range(3):
        one = instances_of(obj, [discs[i]], [R], [(0.0, 0.0, 800.0)])
        cfg = config(**{"augment.erase_prob": 0.0})
        batch = BatchedSampler(obj, one, cfg, HeadOptions(pose_augment=False), ZERO, i).batch(400)
        assert torch.equal(batch["R"], torch.eye(3).expand(400, 3, 3))
        assert torch.equal(batch["t"], torch.tensor([0.0, 0.0, 800.0]).expand(400, 3))
        assert batch["valid"].all() and bool(batch["few"].all()) == (i == 0)
        u = batch["u"].double().numpy()
        x = np.round(u[..., 0] * LINEMOD_K[0, 0] + LINEMOD_K[0, 2]).astype(int)
        y = np.round(u[..., 1] * LINEMOD_K[1, 1] + LINEMOD_K[1, 2]).astype(int)
        assert discs[i][y, x].all()
        flat = (y * 640 + x).reshape(-1, 16)
        distinct = np.array([len(set(r)) for r in flat.tolist()])
        assert (distinct == 16).all() if i else (distinct < 16).any()
        freq = np.bincount(np.unique(flat, return_inverse=True)[1].ravel())
        assert len(freq) == counts[i] and stats.chisquare(freq).pvalue > 1e-3
    dot = np.zeros((480, 640), bool)
    dot[100, 100] = True  # erasing takes its only pixel: not valid, u = 0
    cfg = config(**{"augment.erase_prob": 1.0, "augment.erase_fraction": (0.9, 0.9)})
    batch = BatchedSampler(obj, instances_of(obj, [dot], [R], [(0.0, 0.0, 800.0)]), cfg, HeadOptions(), ZERO,
                           0).batch(8)
    assert not batch["valid"].any() and batch["few"].all() and not batch["u"].any()


def statistics_of(sampler, obj, batches, size, monkeypatch):
    """Per-path statistics of ``batches`` batches; the mask pixel counts through a spy."""
    counts = []
    if isinstance(sampler, BatchedSampler):
        ranks = sampler._ranks
        monkeypatch.setattr(sampler, "_ranks", lambda n_b, u: counts.extend(n_b.tolist()) or ranks(n_b, u))
    else:
        dv = head_training.direction_vectors
        monkeypatch.setattr(head_training, "direction_vectors",
                            lambda *a: (lambda r: counts.append(r[1]) or r)(dv(*a)))
    out = [sampler.batch(size) for _ in range(batches)]
    monkeypatch.undo()
    cat = {k: torch.cat([b[k] for b in out]) for k in out[0]}
    angle = np.concatenate([angles_deg(b, obj) for b in out])
    angle = angle[np.isfinite(angle)]
    inlier = angle[angle < 30]
    R = cat["R"].double()
    rot = np.degrees(np.arccos(np.clip((R.diagonal(dim1=1, dim2=2).sum(1).numpy() - 1) / 2, -1, 1)))
    return {"inlier_mean_deg": inlier.mean(), "inlier_median_deg": np.median(inlier),
            "outlier_share": (angle >= 30).mean() * 180 / 150, "pixels_mean": np.mean(counts),
            "few": cat["few"].double().mean().item(), "valid": cat["valid"].double().mean().item(),
            "rotation_mean_deg": rot.mean(), "depth_mean_mm": cat["t"][:, 2].double().mean().item()}


def test_statistics_match_the_numpy_sampler(small, monkeypatch):
    obj, inst = small
    cfg = config()
    got = {name: statistics_of(cls(obj, inst, cfg, HeadOptions(sampler=name), SimulatorConfig(), 11), obj, 20, 100,
                               monkeypatch)
           for name, cls in (("batched", BatchedSampler), ("numpy", TrainingSampler))}
    print({k: {s: round(float(v), 4) for s, v in d.items()} for k, d in got.items()})
    b, n = got["batched"], got["numpy"]
    assert 0.05 < n["few"] < 0.5 and n["valid"] > 0.9  # the fixture exercises the few-pixel path
    tolerance = {"inlier_mean_deg": 0.15, "inlier_median_deg": 0.15, "outlier_share": 0.02, "few": 0.04,
                 "valid": 0.02, "rotation_mean_deg": 4.0, "depth_mean_mm": 20.0}
    for key, tol in tolerance.items():
        assert abs(b[key] - n[key]) < tol, (key, b[key], n[key])
    assert abs(b["pixels_mean"] / n["pixels_mean"] - 1) < 0.08, (b["pixels_mean"], n["pixels_mean"])


def test_batches_are_deterministic(small):
    obj, inst = small
    a, b, c = (BatchedSampler(obj, inst, config(), HeadOptions(), SimulatorConfig(), seed) for seed in (4, 4, 5))
    for _ in range(2):
        x, y, z = a.batch(16), b.batch(16), c.batch(16)
        assert all(torch.equal(x[k], y[k]) for k in x)
        assert not torch.equal(x["u"], z["u"])
    assert set(x) == {"u", "R", "t", "valid", "few"}


def test_sampler_choice_and_bad_inputs(small):
    obj, inst = small
    assert isinstance(make_sampler(obj, inst, config(), HeadOptions(), ZERO, 0), BatchedSampler)
    for options in (HeadOptions(sampler="numpy"), HeadOptions(pose_update="pnp")):
        assert isinstance(make_sampler(obj, inst, config(), options, ZERO, 0), TrainingSampler)
    assert sampler_key(config(), HeadOptions()) != sampler_key(config(), HeadOptions(sampler="numpy"))
    with pytest.raises(ValueError, match="sampler"):
        HeadOptions(sampler="torch")
    with pytest.raises(ValueError, match="pose_update"):
        BatchedSampler(obj, inst, config(), HeadOptions(pose_update="pnp"), ZERO, 0)
    with pytest.raises(ValueError, match="seed"):
        BatchedSampler(obj, inst, config(), HeadOptions(), ZERO, -1)
    with pytest.raises(ValueError, match="config"):
        BatchedSampler(obj, inst, {"model": None}, HeadOptions(), ZERO, 0)
    with pytest.raises(ValueError, match="kpts_3d"):
        BatchedSampler(obj, inst, config(**{"model.n_keypoints": 8}), HeadOptions(), ZERO, 0)
    with pytest.raises(ValueError, match="instances of object"):
        BatchedSampler(ObjectModel(2, "other", obj.kpts_3d, obj.points, 1.0, False), inst, config(), HeadOptions(),
                       ZERO, 0)
    empty = instances_of(obj, [np.zeros((480, 640), bool)], [np.eye(3)], [(0.0, 0.0, 800.0)])
    with pytest.raises(ValueError, match="no training instance"):
        BatchedSampler(obj, empty, config(), HeadOptions(), ZERO, 0)
    behind = instances_of(obj, [np.ones((480, 640), bool)], [np.eye(3)], [(0.0, 0.0, -800.0)])
    with pytest.raises(ValueError, match="in front of the camera"):
        BatchedSampler(obj, behind, config(), HeadOptions(), ZERO, 0)
    sampler = BatchedSampler(obj, inst, config(), HeadOptions(), ZERO, 0)
    for size in (0, True, 2.5):
        with pytest.raises(ValueError, match="size"):
            sampler.batch(size)
