"""Tests of sspe.losses (Eqs. 2, 3, 6, 7) against loops and hand cases."""

import math

import pytest
import torch

from sspe.config import make_config
from sspe.losses import (
    pose_loss, segmentation_loss, total_loss, triplet_regularization, unit_cube_points, vector_loss,
)

D64 = torch.float64


def rot_z(deg, dtype=D64):
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]], dtype=dtype)


# ------------------------------------------------------------------------------- segmentation


def test_segmentation_matches_manual():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 3, 4, dtype=D64)
    mask = torch.rand(2, 3, 4) > 0.5
    logp = torch.log_softmax(logits, dim=1)
    manual = -sum(logp[b, int(mask[b, y, x]), y, x] for b in range(2) for y in range(3) for x in range(4)) / 24
    torch.testing.assert_close(segmentation_loss(logits, mask), manual)
    assert torch.autograd.gradcheck(lambda z: segmentation_loss(z, mask), (logits.requires_grad_(),))


def test_segmentation_bad_inputs():
    with pytest.raises(ValueError, match=r"expected logits of shape \(B, 2, H, W\)"):
        segmentation_loss(torch.zeros(1, 3, 4, 4), torch.zeros(1, 4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"expected mask of shape \(1, 4, 4\)"):
        segmentation_loss(torch.zeros(1, 2, 4, 4), torch.zeros(4, 4, dtype=torch.bool))


# ------------------------------------------------------------------------------------ vectors


def vector_loss_loop(pred, target, mask, kind):
    per_image = []
    B, n, _, H, W = pred.shape
    for b in range(B):
        total, count = 0.0, 0
        for y in range(H):
            for x in range(W):
                if mask[b, y, x]:
                    count += 1
                    for i in range(n):
                        for c in range(2):
                            d = abs(float(pred[b, i, c, y, x] - target[b, i, c, y, x]))
                            total += d if kind == "l1" else (0.5 * d * d if d < 1 else d - 0.5)
        if count:
            per_image.append(total / (count * 2 * n))
    return sum(per_image) / len(per_image)


@pytest.mark.parametrize("kind", ["l1", "smooth_l1"])
def test_vector_loss_matches_loop(kind):
    torch.manual_seed(0)
    pred = 2 * torch.randn(3, 2, 2, 4, 5, dtype=D64)
    target = torch.randn(3, 2, 2, 4, 5, dtype=D64)
    mask = torch.rand(3, 4, 5) > 0.5
    mask[2] = False  # an image without object pixels is left out
    value = vector_loss(pred, target, mask, kind)
    assert value.shape == ()
    assert value.item() == pytest.approx(vector_loss_loop(pred, target, mask, kind), rel=1e-12)
    assert torch.autograd.gradcheck(lambda p: vector_loss(p, target, mask, kind), (pred.requires_grad_(),))


def test_vector_loss_ignores_outside_mask_and_empty_batch():
    pred = torch.randn(1, 1, 2, 3, 3, requires_grad=True)
    target = pred.detach().clone()
    mask = torch.zeros(1, 3, 3, dtype=torch.bool)
    mask[0, 1, 1] = True
    target[..., 0, 0] += 5.0  # differs only outside the mask
    assert vector_loss(pred, target, mask).item() == 0.0
    empty = vector_loss(pred, target, torch.zeros(1, 3, 3, dtype=torch.bool))
    assert empty.item() == 0.0
    empty.backward()  # still differentiable
    assert pred.grad is not None


def test_vector_loss_bad_inputs():
    p = torch.zeros(1, 2, 2, 3, 3)
    with pytest.raises(ValueError, match="kind"):
        vector_loss(p, p, torch.ones(1, 3, 3, dtype=torch.bool), kind="l2")
    with pytest.raises(ValueError, match=r"expected target of shape \(1, 2, 2, 3, 3\)"):
        vector_loss(p, p[:, :1], torch.ones(1, 3, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"expected pred of shape \(B, n, 2, H, W\)"):
        vector_loss(p[0], p[0], torch.ones(1, 3, 3, dtype=torch.bool))


# --------------------------------------------------------------------------------------- pose


def test_pose_loss_translation_only_equals_shift():
    R = rot_z(30)[None].repeat(2, 1, 1)
    t = torch.tensor([[10.0, 20.0, 900.0], [0.0, 0.0, 700.0]], dtype=D64)
    shift = torch.tensor([3.0, 4.0, 12.0], dtype=D64)  # |shift| = 13 mm
    points = torch.randn(5, 3, dtype=D64) * 50
    loss = pose_loss(R, t + shift, R, t, points)
    assert loss.item() == pytest.approx(13.0)  # mm by default
    assert pose_loss(R, t + shift, R, t, points, unit_mm=1000.0).item() == pytest.approx(13.0 / 1000.0)
    cube = pose_loss(R, t + shift, R, t, unit_cube_points(dtype=D64))
    assert cube.item() == pytest.approx(13.0)  # a pure shift moves every point equally


def test_pose_loss_rotation_loop_and_cube():
    torch.manual_seed(0)
    R_hat, R = rot_z(90)[None], torch.eye(3, dtype=D64)[None]
    t = torch.tensor([[0.0, 0.0, 1000.0]], dtype=D64)
    points = torch.randn(4, 3, dtype=D64) * 100
    want = sum(math.sqrt(2) * math.hypot(p[0], p[1]) for p in points.tolist()) / 4 / 1000
    assert pose_loss(R_hat, t, R, t, points, unit_mm=1000.0).item() == pytest.approx(want)
    cube = unit_cube_points(dtype=D64)
    assert cube.shape == (8, 3) and torch.all(cube.abs() == 500.0)
    assert len({tuple(c) for c in cube.tolist()}) == 8
    # every cube corner is at sqrt(0.5) m from the z axis: each moves sqrt(2) * sqrt(0.5) = 1 m
    assert pose_loss(R_hat, t, R, t, cube, unit_mm=1000.0).item() == pytest.approx(1.0)


def test_pose_loss_points_batched_and_valid():
    torch.manual_seed(0)
    R_hat = torch.linalg.qr(torch.randn(3, 3, 3, dtype=D64))[0]
    R = torch.eye(3, dtype=D64).expand(3, 3, 3)
    t_hat, t = torch.randn(3, 3, dtype=D64) * 10, torch.randn(3, 3, dtype=D64) * 10
    points = torch.randn(6, 3, dtype=D64) * 50
    per = [pose_loss(R_hat[b:b + 1], t_hat[b:b + 1], R[b:b + 1], t[b:b + 1], points) for b in range(3)]
    torch.testing.assert_close(pose_loss(R_hat, t_hat, R, t, points), sum(per) / 3)
    torch.testing.assert_close(pose_loss(R_hat, t_hat, R, t, points.expand(3, 6, 3)), sum(per) / 3)
    valid = torch.tensor([True, False, True])
    torch.testing.assert_close(pose_loss(R_hat, t_hat, R, t, points, valid=valid), (per[0] + per[2]) / 2)
    none = pose_loss(R_hat, t_hat, R, t, points, valid=torch.zeros(3, dtype=torch.bool))
    assert none.item() == 0.0


def test_pose_loss_gradcheck():
    torch.manual_seed(0)
    R_hat = torch.randn(2, 3, 3, dtype=D64, requires_grad=True)
    t_hat = torch.randn(2, 3, dtype=D64, requires_grad=True)
    R, t = torch.eye(3, dtype=D64).expand(2, 3, 3), torch.randn(2, 3, dtype=D64)
    points = torch.randn(4, 3, dtype=D64)
    assert torch.autograd.gradcheck(lambda a, b: pose_loss(a, b, R, t, points, unit_mm=1.0), (R_hat, t_hat))


def test_losses_in_fp32_for_bf16_inputs():
    R = torch.eye(3)[None]
    t = torch.tensor([[0.0, 0.0, 1000.0]])
    loss = pose_loss(R.bfloat16(), (t + torch.tensor([[1.0, 0.0, 0.0]])).bfloat16(), R, t, torch.zeros(2, 3))
    assert loss.dtype == torch.float32 and loss.item() == pytest.approx(1.0)
    f = torch.randn(1, 2, 3, 4)
    assert triplet_regularization(f.bfloat16()).dtype == torch.float32
    p = torch.randn(1, 1, 2, 3, 3)
    assert vector_loss(p.bfloat16(), p, torch.ones(1, 3, 3, dtype=torch.bool)).dtype == torch.float32


def test_pose_loss_bad_inputs():
    R, t = torch.eye(3)[None], torch.zeros(1, 3)
    with pytest.raises(ValueError, match=r"expected R_hat of shape \(B, 3, 3\)"):
        pose_loss(torch.eye(3), t, R, t, torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"expected t of shape \(1, 3\), got \(3,\)"):
        pose_loss(R, t, R, t[0], torch.zeros(4, 3))
    with pytest.raises(ValueError, match="expected points"):
        pose_loss(R, t, R, t, torch.zeros(2, 4, 3))
    with pytest.raises(ValueError, match=r"expected valid of shape \(1,\)"):
        pose_loss(R, t, R, t, torch.zeros(4, 3), valid=torch.ones(2, dtype=torch.bool))


# ------------------------------------------------------------------------------------ triplet


def cos(a, b):
    return float(a @ b / (a.norm() * b.norm()))


def triplet_hardest_loop(features, margin):
    """Eq. (2) with batch-hard mining: per anchor, the largest hinge over all (positive, negative)."""
    B, n, h, _ = features.shape
    per_image = []
    for b in range(B):
        total = 0.0
        for i in range(n):
            for k in range(h):
                anchor = features[b, i, k]
                worst = 0.0
                for s in range(h):
                    if s == k:
                        continue
                    s_pos = cos(anchor, features[b, i, s])
                    for j in range(n):
                        if j == i:
                            continue
                        for d in range(h):
                            s_neg = cos(anchor, features[b, j, d])
                            worst = max(worst, s_neg - s_pos + margin)
                total += worst
        per_image.append(total / (n * h))
    return sum(per_image) / B


def test_triplet_hardest_matches_triple_loop():
    torch.manual_seed(0)
    features = torch.randn(2, 3, 4, 5, dtype=D64)
    value = triplet_regularization(features, margin=0.1, mining="hardest")
    assert value.item() == pytest.approx(triplet_hardest_loop(features, 0.1), rel=1e-12)
    assert value.item() > 0


def test_triplet_zero_for_orthogonal_groups():
    n, h, D = 3, 4, 6
    features = torch.zeros(2, n, h, D, dtype=D64)
    for i in range(n):
        features[:, i, :, i] = torch.rand(2, h, dtype=D64) + 0.5  # same direction, any length
    for mining in ("hardest", "random"):
        assert triplet_regularization(features, 0.1, mining, torch.Generator().manual_seed(0)).item() == 0.0
    # a margin above 1 cannot be met even then: S_neg - S_pos + alpha = 0 - 1 + 1.5
    assert triplet_regularization(features, 1.5).item() == pytest.approx(0.5)


def test_triplet_random_rules():
    torch.manual_seed(0)
    features = torch.randn(2, 3, 4, 5, dtype=D64)
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    a = triplet_regularization(features, 0.1, "random", g(0))
    assert a.item() == triplet_regularization(features, 0.1, "random", g(0)).item()
    draws = [triplet_regularization(features, 0.1, "random", g(s)).item() for s in range(20)]
    assert len(set(draws)) > 1
    hardest = triplet_regularization(features, 0.1, "hardest").item()
    assert max(draws) <= hardest + 1e-12  # a random triplet is never harder than the hardest
    # identical features inside each group: every choice is the hardest one
    f2 = torch.randn(1, 2, 1, 3, dtype=D64).expand(1, 2, 3, 3)
    torch.testing.assert_close(triplet_regularization(f2, 0.5, "random", g(1)),
                               triplet_regularization(f2, 0.5, "hardest"))


def test_triplet_random_matches_loop_with_same_draws():
    """The documented draw order: positive offset r, negative keypoint offset, negative index."""
    torch.manual_seed(0)
    B, n, h, D = 2, 3, 4, 5
    features = torch.randn(B, n, h, D, dtype=D64)
    gen = torch.Generator().manual_seed(7)
    r = torch.randint(h - 1, (B, n, h), generator=gen)
    jr = torch.randint(n - 1, (B, n, h), generator=gen)
    d = torch.randint(h, (B, n, h), generator=gen)
    per_image = []
    for b in range(B):
        total = 0.0
        for i in range(n):
            for k in range(h):
                s = int(r[b, i, k]) + (1 if r[b, i, k] >= k else 0)  # skip the anchor itself
                j = int(jr[b, i, k]) + (1 if jr[b, i, k] >= i else 0)  # skip the anchor's keypoint
                anchor = features[b, i, k]
                s_pos = cos(anchor, features[b, i, s])
                s_neg = cos(anchor, features[b, j, int(d[b, i, k])])
                total += max(s_neg - s_pos + 0.1, 0.0)
        per_image.append(total / (n * h))
    value = triplet_regularization(features, 0.1, "random", torch.Generator().manual_seed(7))
    assert value.item() == pytest.approx(sum(per_image) / B, rel=1e-12)


def test_triplet_random_is_uniform_on_average():
    """Averaged over draws, random mining tends to the mean hinge over all (positive, negative)."""
    torch.manual_seed(0)
    n, h = 3, 3
    features = torch.randn(1, n, h, 4, dtype=D64)
    expected = 0.0
    for i in range(n):
        for k in range(h):
            a = features[0, i, k]
            hinges = [max(cos(a, features[0, j, dd]) - cos(a, features[0, i, s]) + 0.3, 0.0)
                      for s in range(h) if s != k for j in range(n) if j != i for dd in range(h)]
            expected += sum(hinges) / len(hinges)
    expected /= n * h
    draws = torch.tensor([triplet_regularization(features, 0.3, "random", torch.Generator().manual_seed(s)).item()
                          for s in range(400)])
    assert abs(draws.mean().item() - expected) < 5 * draws.std().item() / 20 + 1e-9


def test_triplet_valid():
    torch.manual_seed(0)
    features = torch.randn(3, 2, 3, 4, dtype=D64)
    per = [triplet_regularization(features[b:b + 1]) for b in range(3)]
    valid = torch.tensor([False, True, True])
    torch.testing.assert_close(triplet_regularization(features, valid=valid), (per[1] + per[2]) / 2)


@pytest.mark.parametrize("mining", ["hardest", "random"])
def test_triplet_gradcheck(mining):
    torch.manual_seed(0)
    features = torch.randn(1, 2, 3, 4, dtype=D64, requires_grad=True)
    f = lambda x: triplet_regularization(x, 0.5, mining, torch.Generator().manual_seed(0))  # noqa: E731
    assert f(features).item() > 0  # the hinge is active, so the gradient is not trivially zero
    assert torch.autograd.gradcheck(f, (features,))


def test_triplet_bad_inputs():
    with pytest.raises(ValueError, match=r"n >= 2 and h >= 2, got \(1, 1, 3, 4\)"):
        triplet_regularization(torch.randn(1, 1, 3, 4))
    with pytest.raises(ValueError, match="h >= 2"):
        triplet_regularization(torch.randn(1, 3, 1, 4))
    with pytest.raises(ValueError, match="mining"):
        triplet_regularization(torch.randn(1, 3, 2, 4), mining="semi-hard")


# -------------------------------------------------------------------------------------- total


def fake_outputs_and_batch(B=2, n=3, H=4, W=5):
    torch.manual_seed(0)
    outputs = {
        "seg": torch.randn(B, 2, H, W), "vectors": torch.randn(B, n, 2, H, W),
        "R": torch.linalg.qr(torch.randn(B, 3, 3))[0], "translation": torch.randn(B, 3) * 10,
        "features": torch.randn(B, n, 4, 6), "valid": torch.tensor([True] * B),
    }
    batch = {
        "mask": torch.rand(B, H, W) > 0.3, "vectors": torch.randn(B, n, 2, H, W),
        "R": torch.eye(3).expand(B, 3, 3), "t": torch.zeros(B, 3), "kpts_3d": torch.randn(n, 3) * 50,
    }
    return outputs, batch


def test_total_loss_is_eq_7():
    outputs, batch = fake_outputs_and_batch()
    cfg = make_config("SSPE-ours", "tiny", loss={"lambda_s": 0.5, "lambda_k": 2.0})
    assert cfg.loss.mining == "random"  # the default: the authors' code's mining
    total, terms = total_loss(outputs, batch, cfg.loss, generator=torch.Generator().manual_seed(3))
    assert set(terms) == {"seg", "vector", "pose", "triplet", "total"}
    want = (0.5 * segmentation_loss(outputs["seg"], batch["mask"])
            + 2.0 * vector_loss(outputs["vectors"], batch["vectors"], batch["mask"])
            + 0.01 * pose_loss(outputs["R"], outputs["translation"], batch["R"], batch["t"], batch["kpts_3d"])
            + 0.1 * triplet_regularization(outputs["features"], 0.1, "random", torch.Generator().manual_seed(3)))
    torch.testing.assert_close(total, want)
    torch.testing.assert_close(terms["total"], want)


def test_total_loss_variants_choose_terms():
    outputs, batch = fake_outputs_and_batch()
    _, terms = total_loss(outputs, batch, make_config("SSPE-r", "tiny").loss)
    assert set(terms) == {"seg", "vector", "pose", "total"}
    pv_out = {k: outputs[k] for k in ("seg", "vectors")}
    _, terms = total_loss(pv_out, batch, make_config("PVNet", "tiny").loss)
    assert set(terms) == {"seg", "vector", "total"}
    with pytest.raises(ValueError, match="needs pose-head outputs"):
        total_loss(pv_out, batch, make_config("SSPE-r", "tiny").loss)
    cube = make_config("SSPE-ours", "tiny", **{"loss.pose_points": "cube", "loss.vector_loss": "smooth_l1"}).loss
    no_kpts = {k: v for k, v in batch.items() if k != "kpts_3d"}
    total, terms = total_loss(outputs, no_kpts, cube)
    torch.testing.assert_close(
        terms["pose"], pose_loss(outputs["R"], outputs["translation"], batch["R"], batch["t"], unit_cube_points()))
    with pytest.raises(ValueError, match="kpts_3d"):
        total_loss(outputs, no_kpts, make_config("SSPE-ours", "tiny").loss)


def test_cosine_of_eq3_against_a_loop_and_its_gradient():
    from sspe.losses import cosine_matrix, cosine_similarity

    g = torch.Generator().manual_seed(3)
    f = torch.randn(2, 5, 4, generator=g, dtype=torch.float64)
    S = cosine_matrix(f)
    for b in range(2):
        for j in range(5):
            for k in range(5):
                loop = float(f[b, j] @ f[b, k] / (f[b, j].norm() * f[b, k].norm()))
                assert float(S[b, j, k]) == pytest.approx(loop, abs=1e-12)
                assert float(cosine_similarity(f[b, j], f[b, k])) == pytest.approx(loop, abs=1e-12)
    assert float(cosine_similarity(torch.zeros(4, dtype=torch.float64), f[0, 0])) == 0.0  # a zero feature
    a = torch.randn(3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(cosine_similarity, (a, b))
    assert torch.autograd.gradcheck(cosine_matrix, (a,))


def test_split_pose_loss_gives_the_rotation_its_own_error():
    """loss.pose_split: L_p(R_hat, t) + L_p(sg(R_hat), t_hat); R_hat's gradient is that of its error with
    the true t, t_hat's that of Eq. (6) with R_hat held, the value their sum."""
    import dataclasses

    from sspe.config import LossConfig
    from sspe.geometry import quaternion_to_rotation_matrix
    from sspe.losses import pose_loss, total_loss

    g = torch.Generator().manual_seed(0)
    R = quaternion_to_rotation_matrix(torch.randn(3, 4, generator=g, dtype=torch.float64))
    t = torch.randn(3, 3, generator=g, dtype=torch.float64) * 50 + torch.tensor([0, 0, 800.0], dtype=torch.float64)
    P = torch.randn(9, 3, generator=g, dtype=torch.float64) * 40
    q = torch.randn(3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    t_hat = (t + 30 * torch.randn(3, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    base = dataclasses.replace(LossConfig(), lambda_s=0.0, lambda_k=0.0, lambda_t=0.0, lambda_p=1.0)
    split = dataclasses.replace(base, pose_split=True)
    valid = torch.ones(3, dtype=torch.bool)

    def grads(config):
        R_hat = quaternion_to_rotation_matrix(q)
        out = {"R": R_hat, "translation": t_hat, "features": torch.zeros(3, 2, 2, 1), "valid": valid}
        loss, terms = total_loss(out, {"R": R, "t": t, "kpts_3d": P}, config)
        gq, gt = torch.autograd.grad(loss, (q, t_hat))
        return loss, terms, gq, gt

    loss, terms, gq, gt = grads(split)
    R_hat = quaternion_to_rotation_matrix(q)
    want_q, = torch.autograd.grad(pose_loss(R_hat, t, R, t, P), (q,))
    want_t, = torch.autograd.grad(pose_loss(R_hat.detach(), t_hat, R, t, P), (t_hat,))
    torch.testing.assert_close(gq, want_q)
    torch.testing.assert_close(gt, want_t)
    value = pose_loss(R_hat, t, R, t, P) + pose_loss(R_hat, t_hat, R, t, P)
    torch.testing.assert_close(terms["pose"], value.detach())
    _, _, gq_joint, _ = grads(base)
    assert not torch.allclose(gq_joint, gq)  # the joint loss's rotation gradient carries t's error
    with pytest.raises(ValueError, match="loss.pose_split"):
        LossConfig(pose_split=1)
