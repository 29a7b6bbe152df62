"""Tests of sspe.experiments.head_training: the sampling rule, erasing, the direction vectors against
the dense field, pose augmentation against the projected model, and shared-batch training."""

import dataclasses

import cv2
import numpy as np
import pytest
import torch
from scipy import stats

from sspe.config import make_config
from sspe.data.linemod import LINEMOD_K
from sspe.experiments.head_training import (HeadOptions, TrainingSampler, build_head,
                                            direction_vectors, erase_object, sample_indices, train_head,
                                            train_heads)
from sspe.experiments.instances import Instances, ObjectModel, load_instances, load_object
from sspe.geometry import project_points
from sspe.nn.sampling import gather_direction_vectors
from sspe.simulate import SimulatorConfig, mask_box, simulate_field

EXTENTS = np.array([120.0, 80.0, 60.0])
CORNERS = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in EXTENTS], indexing="ij")).reshape(3, -1).T


def hull_mask(R, t, K=LINEMOD_K, hw=(480, 640)):
    """(H, W) bool silhouette of the box: the filled hull of its projected corners."""
    uv = project_points(CORNERS, K, R, t)
    mask = np.zeros(hw, np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
    return mask.astype(bool)


@pytest.fixture(scope="module")
def box_object():
    """A box object (keypoints: centre + corners) with 6 instances at LINEMOD scale."""
    rng = np.random.default_rng(0)
    kpts = np.vstack([np.zeros(3), CORNERS])
    obj = ObjectModel(99, "box", kpts, CORNERS.copy(), float(np.linalg.norm(EXTENTS)), False)
    Rs, ts, masks, boxes = [], [], [], []
    for _ in range(6):
        R, _ = cv2.Rodrigues(rng.normal(size=3))
        t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(650, 900)])
        full = hull_mask(R, t)
        x0, y0, x1, y1 = mask_box(full)
        Rs.append(R), ts.append(t), masks.append(full[y0:y1, x0:x1]), boxes.append((x0, y0, x1, y1))
    inst = Instances("train", 99, np.array([(1, i, 0) for i in range(6)]), np.ones(6),
                     np.repeat(LINEMOD_K[None], 6, 0), np.array(Rs), np.array(ts), np.array(boxes),
                     tuple(masks), (480, 640))
    return obj, inst


def tiny_config(variant="SSPE-ours", **overrides):
    return make_config(variant, preset="tiny", **{"model.m_vectors": 8, "model.local_widths": (16, 16),
                                                   "model.global_widths": (32,), **overrides})


def test_sample_indices_rule():
    rng = np.random.default_rng(0)
    for count, m in ((5, 9), (30, 8), (600, 8)):  # with replacement, smallest keys, rejection
        idx = sample_indices(count, 9, m, rng)
        assert idx.shape == (9, m) and idx.min() >= 0 and idx.max() < count
        if count >= m:
            assert all(len(set(row)) == m for row in idx.tolist())
    # uniform over the pixels on both subset paths
    for count, m in ((12, 4), (300, 6)):
        idx = sample_indices(count, 20000, m, rng)
        assert stats.chisquare(np.bincount(idx.ravel(), minlength=count)).pvalue > 1e-3
    many = sample_indices(3, 4000, 6, rng)
    assert any(len(set(row)) < 6 for row in many.tolist())  # below m: with replacement
    with pytest.raises(ValueError, match="count"):
        sample_indices(0, 9, 8, rng)


@pytest.mark.parametrize("fraction", [(0.1, 0.3), (0.3, 0.9)])
def test_erasing_fraction_in_range(fraction):
    rng = np.random.default_rng(1)
    mask = np.zeros((70, 90), bool)
    mask[5:65, 10:80] = True  # the box is the mask, so erased pixels / box area = the fraction
    area = 60 * 70
    erased = []
    for _ in range(300):
        out, rect = erase_object(mask, rng, fraction)
        x0, y0, x1, y1 = rect
        assert 10 <= x0 < x1 <= 80 and 5 <= y0 < y1 <= 65
        expected = mask.copy()
        expected[y0:y1, x0:x1] = False
        np.testing.assert_array_equal(out, expected)
        erased.append((mask.sum() - out.sum()) / area)
    erased = np.array(erased)
    assert erased.min() >= fraction[0] - 0.03 and erased.max() <= fraction[1] + 0.03
    assert erased.max() - erased.min() > 0.5 * (fraction[1] - fraction[0])


def test_direction_vectors_match_the_dense_field(box_object):
    obj, inst = box_object
    i = 2
    crop, box, K, R, t = inst.masks[i], tuple(inst.boxes[i]), inst.K[i], inst.R[i], inst.t[i]
    sim = SimulatorConfig(noise_deg=0.0, outlier_fraction=0.0, correlated_deg=6.0)
    u, count = direction_vectors(crop, box, K, R, t, obj.kpts_3d, 12, np.random.default_rng(4), sim)
    assert u.shape == (9, 12, 4) and u.dtype == np.float32 and count == crop.sum()
    rng = np.random.default_rng(4)  # replay: the pixel draw, then the shared draws of the field
    flat = np.flatnonzero(crop)[sample_indices(count, 9, 12, rng)]
    ys, xs = np.divmod(flat, crop.shape[1])
    field = simulate_field(inst.full_mask(i), project_points(obj.kpts_3d, K, R, t), rng, sim)
    pixels = torch.from_numpy((ys + box[1]) * 640 + xs + box[0])[None]
    want = gather_direction_vectors(torch.from_numpy(field)[None], pixels, torch.from_numpy(K)[None].float())
    np.testing.assert_allclose(u, want[0].numpy(), atol=1e-5)
    empty, zero = direction_vectors(np.zeros((3, 4), bool), (0, 0, 4, 3), K, R, t, obj.kpts_3d, 12,
                                    np.random.default_rng(0), sim)
    assert zero == 0 and not empty.any()


@pytest.mark.parametrize("pose_update, min_iou", [("exact", 0.93), ("pnp", 0.85)])
def test_pose_augmentation_keeps_mask_and_pose_consistent(box_object, pose_update, min_iou):
    obj, inst = box_object
    config = tiny_config(**{"augment.rotate_deg": (-30.0, 30.0), "augment.scale_range": (0.8, 1.2)})
    sampler = TrainingSampler(obj, inst, config, HeadOptions(pose_update=pose_update), SimulatorConfig(), 3)
    for i in range(len(inst)):
        crop, box, R, t = sampler.augment_pose(inst.masks[i], tuple(inst.boxes[i]), inst.K[i], inst.R[i],
                                               inst.t[i])
        assert not np.allclose(R, inst.R[i])
        warped = np.zeros((480, 640), bool)
        x0, y0, x1, y1 = box
        warped[y0:y1, x0:x1] = crop
        truth = hull_mask(R, t)  # the silhouette the new pose would render
        iou = (warped & truth).sum() / (warped | truth).sum()
        assert iou > min_iou, (i, iou)


def test_sampler_batches_are_deterministic(box_object):
    obj, inst = box_object
    config = tiny_config()
    a = TrainingSampler(obj, inst, config, HeadOptions(), SimulatorConfig(), 5).batch(6)
    b = TrainingSampler(obj, inst, config, HeadOptions(), SimulatorConfig(), 5).batch(6)
    c = TrainingSampler(obj, inst, config, HeadOptions(), SimulatorConfig(), 6).batch(6)
    assert a["u"].shape == (6, 9, 8, 4) and a["R"].shape == (6, 3, 3) and a["t"].shape == (6, 3)
    for key in a:
        assert torch.equal(a[key], b[key])
    assert not torch.equal(a["u"], c["u"])
    assert a["valid"].all() and not a["few"].any()
    norms = torch.linalg.vector_norm(a["u"][..., 2:], dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms), atol=1e-5, rtol=0)


def test_shared_batches_equal_separate_training(box_object):
    obj, inst = box_object
    options = HeadOptions(steps=3, batch_size=2)
    specs = [(tiny_config("SSPE-r"), options),
             (tiny_config("SSPE-ours", **{"loss.mining": "random"}), options),
             (tiny_config("SSPE-m"), options)]  # SSPE-m erases less: a batch stream of its own
    together = train_heads(specs, obj, inst, SimulatorConfig(), seed=2)
    assert [s["heads_sharing_batches"] for _, s in together] == [2, 2, 1]
    for (config, opts), (head, stats) in zip(specs, together):
        alone, _ = train_head(config, opts, obj, inst, SimulatorConfig(), seed=2)
        for key, value in head.state_dict().items():
            assert torch.equal(value, alone.state_dict()[key]), (config.variant, key)
        assert not head.training and stats["steps"] == 3 and stats["samples"] == 6
        assert set(stats["final_loss"]) >= {"pose", "total"}
    assert "triplet" in together[1][1]["final_loss"] and "triplet" not in together[0][1]["final_loss"]


def test_zero_pose_option_counts_small_masks(tiny_bop_root):
    obj = load_object(tiny_bop_root, "test", "ape")
    inst = load_instances(tiny_bop_root, "test", "ape", min_visib_fract=1e-6)
    assert max(m.sum() for m in inst.masks) < 400
    config = tiny_config("SSPE-r", **{"model.m_vectors": 400})  # more than any mask has: all "few"
    for few_pixels in ("zero_pose", "resample"):
        _, info = train_head(config, HeadOptions(steps=2, batch_size=2, few_pixels=few_pixels), obj, inst,
                             SimulatorConfig(), seed=0)
        assert info["few_pixel_fraction"] == 1.0 and np.isfinite(info["final_loss"]["total"])


def test_training_changes_the_head_and_is_reproducible(box_object):
    obj, inst = box_object
    config, options = tiny_config("SSPE-lc"), HeadOptions(steps=4, batch_size=2)
    torch.manual_seed(0)
    init = build_head(config).state_dict()
    a, _ = train_head(config, options, obj, inst, SimulatorConfig(), seed=0)
    b, _ = train_head(config, options, obj, inst, SimulatorConfig(), seed=0)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    assert any(not torch.equal(v, a.state_dict()[k]) for k, v in init.items())


def test_bad_inputs(box_object):
    obj, inst = box_object
    with pytest.raises(ValueError, match="pose_update"):
        HeadOptions(pose_update="approx")
    with pytest.raises(ValueError, match="few_pixels"):
        HeadOptions(few_pixels="drop")
    with pytest.raises(ValueError, match="steps"):
        HeadOptions(steps=0)
    with pytest.raises(ValueError, match="no pose head"):
        build_head(make_config("PVNet", preset="tiny"))
    with pytest.raises(ValueError, match="Config, HeadOptions"):
        train_head({"variant": "SSPE-r"}, HeadOptions(), obj, inst, SimulatorConfig(), 0)
    empty = dataclasses.replace(inst, masks=tuple(np.zeros_like(m) for m in inst.masks))
    with pytest.raises(ValueError, match="no training instance"):
        TrainingSampler(obj, empty, tiny_config(), HeadOptions(), SimulatorConfig(), 0)


def test_size_prior_of_is_the_median_depth_times_rms_radius(box_object):
    from sspe.experiments.instances import size_prior_of

    obj, inst = box_object
    values = []
    for i in range(len(inst)):
        ys, xs = np.nonzero(inst.masks[i])
        K = inst.K[i]
        x = (xs + inst.boxes[i][0] - K[0, 2]) / K[0, 0]
        y = (ys + inst.boxes[i][1] - K[1, 2]) / K[1, 1]
        s = np.sqrt(((x - x.mean()) ** 2 + (y - y.mean()) ** 2).mean())
        values.append(inst.t[i][2] * s)
    assert size_prior_of(inst) == pytest.approx(float(np.median(values)))
    # and the trained head carries it
    head, stats = train_head(tiny_config("SSPE-r"), HeadOptions(steps=1, batch_size=2), obj, inst,
                             SimulatorConfig(), seed=0)
    assert float(head.size_prior_mm) == pytest.approx(size_prior_of(inst)) == stats["size_prior_mm"]


def test_learning_curve_and_gradient_probes(box_object):
    from sspe.experiments.head_training import CURVE_POINTS, _Run
    from sspe.losses import total_loss

    obj, inst = box_object
    options = HeadOptions(steps=40, batch_size=2)
    _, stats = train_head(tiny_config("SSPE-ours"), options, obj, inst, SimulatorConfig(), seed=1)
    curve = stats["curve"]
    assert len(curve) == CURVE_POINTS and curve[-1]["step"] == 40 and {"pose", "triplet"} <= set(curve[0])
    assert [g["step"] for g in stats["gradient_norms_phi_s"]] == [0, 4, 8, 12, 16, 20, 24, 28, 32, 36, 39]
    _, r_stats = train_head(tiny_config("SSPE-r"), options, obj, inst, SimulatorConfig(), seed=1)
    assert r_stats["gradient_norms_phi_s"] == []  # one term: nothing to balance
    # the probe equals the gradient of each weighted term computed directly
    config = tiny_config("SSPE-ours", **{"loss.mining": "random"})
    run = _Run(config, options, 0, 50.0)
    batch = TrainingSampler(obj, inst, config, options, SimulatorConfig(), 0).batch(2)
    kpts = torch.from_numpy(obj.kpts_3d).float()
    outputs = dict(run.head(batch["u"]), valid=batch["valid"])
    targets = {"R": batch["R"], "t": batch["t"], "kpts_3d": kpts}
    state = run.generator.get_state()
    got = run._gradient_norms(outputs, targets)
    assert torch.equal(run.generator.get_state(), state)  # the training's triplet stream is untouched
    params = list(run.head.phi_s.parameters())
    for name, cfg in (("pose", dataclasses.replace(run.loss_cfg, lambda_t=0.0)),
                      ("triplet", dataclasses.replace(run.loss_cfg, lambda_p=0.0))):
        loss, _ = total_loss(outputs, targets, cfg, generator=torch.Generator().set_state(state))
        grads = torch.autograd.grad(loss, params, retain_graph=True)
        assert got[name] == pytest.approx(float(torch.cat([g.flatten() for g in grads]).norm()), rel=1e-5)


def test_the_sampler_draws_vote_vectors_per_keypoint(box_object):
    obj, inst = box_object
    config = tiny_config("SSPE-r", **{"model.translation": "keypoints", "model.vote_vectors": 12})
    batch = TrainingSampler(obj, inst, config, HeadOptions(), SimulatorConfig(), 5).batch(3)
    assert batch["u"].shape == (3, 9, 12, 4)
    (head, stats), = train_heads([(config, HeadOptions(steps=2, batch_size=2))], obj, inst, SimulatorConfig(), seed=0)
    assert head.sampled_vectors == 12 and np.isfinite(stats["final_loss"]["total"])
