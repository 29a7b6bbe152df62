"""Tests of sspe.nn.pose_head: Phi_s, Lambda, Phi_g (Eqs. 1, 4, 5) and the translation mapping."""

import pytest
import torch

from sspe.geometry import quaternion_to_rotation_matrix
from sspe.nn.pose_head import PoseHead
from sspe.nn.sampling import gather_direction_vectors, sample_pixels

SMALL = dict(local_widths=(16, 8), global_widths=(12,))
#: The paper's literal head: raw inputs, a camera-frame quaternion (the structural tests read Phi_s
#: and Phi_g directly on the inputs).
LITERAL = dict(input_norm="none", rotation="quaternion", rotation_frame="camera", translation="centre_logdepth")


def small_head(**kw):
    args = dict(n_keypoints=3, m_vectors=6, **SMALL, **LITERAL)
    args.update(kw)
    torch.manual_seed(0)
    return PoseHead(**args)


def K_batch(B, fx=50.0, fy=60.0, cx=7.5, cy=4.0, dtype=torch.float32):
    K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=dtype)
    return K.expand(B, 3, 3).clone()


# ------------------------------------------------------------------------------------- the head


@pytest.mark.parametrize("pairwise, aggregator", [(False, "max"), (False, "mean"), (True, "mean"), (True, "max")])
def test_head_shapes(pairwise, aggregator):
    head = small_head(pairwise=pairwise, aggregator=aggregator)
    out = head(torch.randn(2, 3, 6, 4))
    h = 3 if pairwise else 6
    assert out["features"].shape == (2, 3, h, 8)
    assert out["quaternion"].shape == (2, 4) and out["R"].shape == (2, 3, 3) and out["translation"].shape == (2, 3)
    torch.testing.assert_close(out["quaternion"].norm(dim=-1), torch.ones(2))
    torch.testing.assert_close(out["R"], quaternion_to_rotation_matrix(out["quaternion"]))


@pytest.mark.parametrize("aggregator", ["max", "mean"])
def test_single_vectors_permutation_invariant(aggregator):
    head = small_head(pairwise=False, aggregator=aggregator)
    u = torch.randn(2, 3, 6, 4)
    perm = torch.stack([torch.stack([torch.randperm(6) for _ in range(3)]) for _ in range(2)])  # (B, n, m)
    u_perm = torch.gather(u, 2, perm[..., None].expand(-1, -1, -1, 4))
    a, b = head(u), head(u_perm)
    torch.testing.assert_close(a["translation"], b["translation"])
    torch.testing.assert_close(a["quaternion"], b["quaternion"])
    # and the output does depend on which vector goes with which keypoint
    c = head(u[:, [1, 0, 2]])
    assert not torch.allclose(a["translation"], c["translation"])


@pytest.mark.parametrize("aggregator", ["max", "mean"])
def test_pairs_invariant_to_permuting_whole_pairs(aggregator):
    head = small_head(pairwise=True, aggregator=aggregator)
    u = torch.randn(1, 3, 6, 4)
    pairs = u.reshape(1, 3, 3, 2, 4)
    u_perm = pairs[:, :, [2, 0, 1]].reshape(1, 3, 6, 4)
    torch.testing.assert_close(head(u)["translation"], head(u_perm)["translation"])
    # breaking pairs (swapping one vector between two pairs) changes the features
    u_broken = u.clone()
    u_broken[:, :, [1, 2]] = u[:, :, [2, 1]]
    assert not torch.allclose(head(u)["features"], head(u_broken)["features"])


def test_pairwise_features_are_mlp_of_consecutive_pairs():
    """Eq. (1): f_ih = Phi_s([u_ik, u_il]), k = 2h-1, l = 2h (1-based)."""
    head = small_head(pairwise=True)
    u = torch.randn(2, 3, 6, 4)
    feats = head(u)["features"]
    for b in range(2):
        for i in range(3):
            for h in range(1, 4):
                k, l = 2 * h - 1, 2 * h
                x = torch.cat([u[b, i, k - 1], u[b, i, l - 1]])
                torch.testing.assert_close(feats[b, i, h - 1], head.phi_s(x))


@pytest.mark.parametrize("pairwise, aggregator", [(False, "max"), (True, "mean")])
def test_aggregation_and_phi_g_by_loop(pairwise, aggregator):
    head = small_head(pairwise=pairwise, aggregator=aggregator, translation="direct")
    u = torch.randn(1, 3, 6, 4)
    out = head(u)
    groups = []
    for i in range(3):
        f = out["features"][0, i]  # (h, D)
        for d in range(f.shape[1]):
            column = [f[r, d] for r in range(f.shape[0])]
            if aggregator == "max":
                value = column[0]
                for c in column[1:]:
                    value = torch.maximum(value, c)
            else:
                value = sum(column) / len(column)
            groups.append(value)
    raw = head.phi_g(torch.stack(groups)[None])  # [g_1, ..., g_n] concatenated
    torch.testing.assert_close(out["translation"], head.depth_ref_mm * raw[:, 4:])
    torch.testing.assert_close(out["quaternion"], raw[:, :4] / raw[:, :4].norm(dim=-1, keepdim=True))


def test_translation_parameterisations_of_the_literal_head():
    for translation in ("centre_logdepth", "direct"):
        head = small_head(translation=translation, depth_ref_mm=800.0)
        last = head.phi_g[-1]
        with torch.no_grad():
            last.weight.zero_()
            a, b, s = 0.2, -0.1, 0.5
            last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 2.0, a, b, s]))
        out = head(torch.randn(1, 3, 6, 4))
        if translation == "centre_logdepth":
            z = 800.0 * torch.exp(torch.tensor(s))
            want = torch.stack([a * z, b * z, z])
            t = out["translation"][0]
            torch.testing.assert_close(t[:2] / t[2], torch.tensor([a, b]))  # (a, b) = projection of t
        else:
            want = 800.0 * torch.tensor([a, b, s])
        torch.testing.assert_close(out["translation"][0], want)
        torch.testing.assert_close(out["quaternion"][0], torch.tensor([0.0, 0.0, 0.0, 1.0]))


def test_initial_pose_of_the_literal_head_is_identity_at_reference_depth():
    for translation in ("centre_logdepth", "direct"):
        head = small_head(translation=translation)
        with torch.no_grad():
            head.phi_g[-1].weight.zero_()
        out = head(torch.randn(1, 3, 6, 4))
        torch.testing.assert_close(out["R"][0], torch.eye(3))
        torch.testing.assert_close(out["translation"][0], torch.tensor([0.0, 0.0, 1000.0]))


def test_forward_dense_matches_forward():
    head = small_head()
    vectors = torch.randn(2, 3, 2, 8, 10)
    mask = torch.zeros(2, 8, 10, dtype=torch.bool)
    mask[0, 2:6, 3:8] = True
    K = K_batch(2)
    out = head.forward_dense(vectors, mask, K, generator=torch.Generator().manual_seed(3))
    pixels, valid = sample_pixels(mask, 3, 6, torch.Generator().manual_seed(3))
    assert torch.equal(out["pixels"], pixels) and out["valid"].tolist() == [True, False]
    ref = head(gather_direction_vectors(vectors, pixels, K))
    torch.testing.assert_close(out["translation"], ref["translation"])
    assert torch.isfinite(out["translation"]).all()  # the invalid sample still gives finite numbers


@pytest.mark.parametrize("pairwise, aggregator", [(True, "mean"), (False, "max")])
def test_head_gradcheck(pairwise, aggregator):
    torch.manual_seed(0)
    head = PoseHead(n_keypoints=2, m_vectors=4, pairwise=pairwise, aggregator=aggregator,
                    local_widths=(5, 3), global_widths=(4,), **LITERAL).double()
    u = torch.randn(1, 2, 4, 4, dtype=torch.float64, requires_grad=True)

    def f(x):
        out = head(x)
        return out["R"], out["translation"], out["features"]

    assert torch.autograd.gradcheck(f, (u,))


def test_head_bad_inputs():
    head = small_head(pairwise=True)
    with pytest.raises(ValueError, match=r"expected vectors of shape \(B, 3, m, 4\), got \(2, 9, 4\)"):
        head(torch.randn(2, 9, 4))
    with pytest.raises(ValueError, match="even number of vectors"):
        head(torch.randn(1, 3, 5, 4))
    with pytest.raises(ValueError, match=r"expected mask of shape \(1, 4, 4\)"):
        head.forward_dense(torch.randn(1, 3, 2, 4, 4), torch.ones(1, 4, 5, dtype=torch.bool), K_batch(1))
    with pytest.raises(ValueError, match="aggregator"):
        PoseHead(aggregator="sum")
    with pytest.raises(ValueError, match="translation"):
        PoseHead(translation="xyz")
    with pytest.raises(ValueError, match="even for pairs"):
        PoseHead(m_vectors=5, pairwise=True)


# ------------------------------------------------------------------ the default head and its options

import math  # noqa: E402

import numpy as np  # noqa: E402

from sspe.config import make_config  # noqa: E402
from sspe.geometry import rotation_matrix_to_quaternion  # noqa: E402
from sspe.nn.pose_head import estimate_size_prior, normalise_inputs, pair_intersections  # noqa: E402
from sspe.nn.pose_parts import clamp_through, ray_rotation, rotation_6d_to_matrix  # noqa: E402


def object_vectors(B=2, n=3, m=6, seed=0, dtype=torch.float64):
    """Direction vectors of a small object off the optical axis (normalised coordinates ~0.1)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(B, n, m, 4, generator=g, dtype=dtype)
    u[..., :2] = 0.04 * u[..., :2] + torch.tensor([0.1, -0.05], dtype=dtype)
    u[..., 2:] = torch.nn.functional.normalize(u[..., 2:], dim=-1)
    return u


def test_normalise_inputs_against_a_loop():
    u = object_vectors(B=2, n=3, m=4)
    u_n, c, s = normalise_inputs(u)
    for b in range(2):
        pts = [u[b, i, k, :2] for i in range(3) for k in range(4)]
        centre = sum(pts) / len(pts)
        radius = math.sqrt(sum(float((p - centre) @ (p - centre)) for p in pts) / len(pts))
        torch.testing.assert_close(c[b], centre)
        assert abs(float(s[b]) - radius) < 1e-12
        for i in range(3):
            for k in range(4):
                torch.testing.assert_close(u_n[b, i, k, :2], (u[b, i, k, :2] - centre) / radius)
                torch.testing.assert_close(u_n[b, i, k, 2:], u[b, i, k, 2:])
    # an empty (all-zero) sample keeps finite values
    _, _, s0 = normalise_inputs(torch.zeros(1, 3, 4, 4))
    assert float(s0) > 0


def test_default_head_is_invariant_to_moving_and_scaling_the_pixels_in_its_inputs():
    """Under input_norm="centroid" Phi_s sees the same numbers after a shift and zoom of the pixels."""
    head = PoseHead(n_keypoints=3, m_vectors=6, **SMALL).double()
    u = object_vectors()
    v = u.clone()
    v[..., :2] = 1.7 * u[..., :2] + 0.03
    torch.testing.assert_close(head(u)["features"], head(v)["features"])


def test_pair_intersections_against_a_solved_system():
    torch.manual_seed(1)
    pairs = torch.randn(5, 8, dtype=torch.float64)
    out = pair_intersections(pairs, limit=1e9)
    for row, got in zip(pairs, out):
        p_k, d_k, p_l, d_l = row[0:2], row[2:4], row[4:6], row[6:8]
        A = torch.stack([d_k, -d_l], dim=1)  # p_k + a d_k = p_l + b d_l
        a, b = torch.linalg.solve(A, p_l - p_k)
        torch.testing.assert_close(got[:2], p_k + a * d_k)
        torch.testing.assert_close(got[:2], p_l + b * d_l)
        cos = float(d_k @ d_l) / float(d_k.norm() * d_l.norm())
        assert abs(float(got[2]) - math.sqrt(1 - cos * cos)) < 1e-9
    # parallel lines: a finite point on the clamp
    par = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0]])
    assert torch.isfinite(pair_intersections(par)).all() and float(pair_intersections(par)[0, 2]) == 0.0


def test_rotation_6d_gives_rotations_and_recovers_a_rotation_from_its_columns():
    torch.manual_seed(2)
    R = rotation_6d_to_matrix(torch.randn(4, 6, dtype=torch.float64))
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(4, 3, 3))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(4, dtype=torch.float64))
    q = torch.nn.functional.normalize(torch.randn(3, 4, dtype=torch.float64), dim=-1)
    R0 = quaternion_to_rotation_matrix(q)
    six = torch.cat([R0[:, :, 0], R0[:, :, 1]], dim=1)
    torch.testing.assert_close(rotation_6d_to_matrix(six), R0)


def test_ray_rotation_maps_the_optical_axis_onto_the_ray_by_the_smallest_rotation():
    t = torch.tensor([[100.0, -50.0, 800.0], [0.0, 0.0, 500.0], [-300.0, 200.0, 400.0]], dtype=torch.float64)
    R = ray_rotation(t)
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(3, 3, 3))
    torch.testing.assert_close(R[:, :, 2], t / t.norm(dim=1, keepdim=True))  # R e_z = t / |t|
    torch.testing.assert_close(R[1], torch.eye(3, dtype=torch.float64))
    # smallest rotation: its axis is perpendicular to both e_z and the ray (axis = e_z x r)
    q = rotation_matrix_to_quaternion(R)
    axis = torch.nn.functional.normalize(q[:, 1:], dim=-1)
    r = t / t.norm(dim=1, keepdim=True)
    for b in (0, 2):
        want = torch.nn.functional.normalize(torch.linalg.cross(torch.tensor([0.0, 0, 1], dtype=torch.float64), r[b]), dim=0)
        torch.testing.assert_close(axis[b], want)


@pytest.mark.parametrize("rotation", ["quaternion", "6d"])
def test_default_head_initial_pose_is_frontal_at_the_apparent_size_depth(rotation):
    """With Phi_g's last layer at its bias only: t = (k / s) [c, 1] and R = R_ray(t) (allocentric)."""
    head = PoseHead(n_keypoints=3, m_vectors=6, rotation=rotation, size_prior_mm=40.0, **SMALL).double()
    with torch.no_grad():
        head.phi_g[-1].weight.zero_()
    u = object_vectors()
    out = head(u)
    _, c, s = normalise_inputs(u)
    z = 40.0 / s
    torch.testing.assert_close(out["translation"], torch.cat([c * z[:, None], z[:, None]], dim=1))
    torch.testing.assert_close(out["R"], ray_rotation(out["translation"]))
    torch.testing.assert_close(out["R"], quaternion_to_rotation_matrix(out["quaternion"]))


def test_size_translation_and_allocentric_rotation_against_their_formulas():
    head = PoseHead(n_keypoints=3, m_vectors=6, rotation="quaternion", size_prior_mm=55.0, **SMALL).double()
    p = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    q = torch.tensor([0.9, 0.1, -0.3, 0.2], dtype=torch.float64)
    with torch.no_grad():
        head.phi_g[-1].weight.zero_()
        head.phi_g[-1].bias.copy_(torch.cat([q, p]))
    u = object_vectors(B=1)
    out = head(u)
    _, c, s = normalise_inputs(u)
    a, b = c[0] + s[0] * p[:2]  # (a, b) = c + s (p0, p1)
    z = 55.0 / s[0] * math.exp(0.1)  # z = k / s exp(p2)
    t = torch.stack([a * z, b * z, z])
    torch.testing.assert_close(out["translation"][0], t)
    R_allo = quaternion_to_rotation_matrix(q)
    torch.testing.assert_close(out["R"][0], ray_rotation(t[None])[0] @ R_allo)


@pytest.mark.parametrize("kw", [dict(), dict(rotation="6d"), dict(pair_features=True),
                                dict(pairwise=False, aggregator="max"), dict(translation="direct"),
                                dict(anchor="keypoints"), dict(anchor="keypoints", keypoint_inputs=True),
                                dict(keypoint_inputs=True)])
def test_default_head_and_options_gradcheck(kw):
    torch.manual_seed(0)
    head = PoseHead(n_keypoints=2, m_vectors=4, local_widths=(5, 3), global_widths=(4,), **kw).double()
    u = object_vectors(B=1, n=2, m=4).requires_grad_(True)

    def f(x):
        out = head(x)
        return out["R"], out["translation"], out["features"]

    assert torch.autograd.gradcheck(f, (u,))


def test_pair_features_enter_phi_s():
    head = PoseHead(n_keypoints=3, m_vectors=6, pair_features=True, **SMALL).double()
    assert head.phi_s[0].in_features == 11
    u = object_vectors()
    x = normalise_inputs(u)[0].reshape(2, 3, 3, 8)
    want = head.phi_s(torch.cat([x, pair_intersections(x)], dim=-1))
    torch.testing.assert_close(head(u)["features"], want)


def test_estimate_size_prior_is_the_median_of_depth_times_rms_radius():
    rng = np.random.default_rng(0)
    xy, depths, values = [], [], []
    for _ in range(5):
        p = rng.normal(0.1, 0.03, size=(50, 2))
        z = rng.uniform(600, 1200)
        xy.append(p)
        depths.append(z)
        values.append(z * np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()))
    assert abs(estimate_size_prior(xy, depths) - float(np.median(values))) < 1e-9
    with pytest.raises(ValueError, match="as many pixel sets as depths"):
        estimate_size_prior(xy, depths[:2])
    with pytest.raises(ValueError, match=r"shape \(P, 2\)"):
        estimate_size_prior([np.zeros((3, 3))], [1.0])
    with pytest.raises(ValueError, match="no instance"):
        estimate_size_prior([np.zeros((1, 2))], [1.0])


def test_size_prior_is_saved_with_the_weights():
    head = PoseHead(n_keypoints=3, m_vectors=6, **SMALL)
    head.size_prior_mm.fill_(61.5)
    other = PoseHead(n_keypoints=3, m_vectors=6, **SMALL)
    other.load_state_dict(head.state_dict())
    assert float(other.size_prior_mm) == 61.5


def test_from_config_builds_the_configured_head():
    cfg = make_config("SSPE-lc", preset="tiny", **{"model.pair_features": True, "model.rotation": "6d",
                                                   "model.size_prior_mm": 33.0})
    head = PoseHead.from_config(cfg.model)
    assert head.pair_features and head.rotation == "6d" and float(head.size_prior_mm) == 33.0
    with pytest.raises(ValueError, match="pair_features False for single vectors"):
        make_config("SSPE-r", preset="tiny", **{"model.pair_features": True})
    with pytest.raises(ValueError, match="no pose head"):
        PoseHead.from_config(make_config("PVNet", preset="tiny").model)


def test_new_options_reject_bad_values():
    for kw, match in ((dict(input_norm="rms"), "input_norm"), (dict(rotation="euler"), "rotation"),
                      (dict(rotation_frame="world"), "rotation_frame"), (dict(size_prior_mm=0.0), "size_prior_mm"),
                      (dict(pairwise=False, pair_features=True), "pair_features"), (dict(anchor="x"), "anchor"),
                      (dict(anchor="keypoints", input_norm="none"), "input_norm='centroid'"),
                      (dict(keypoint_inputs=True, input_norm="none"), "input_norm='centroid'")):
        with pytest.raises(ValueError, match=match):
            PoseHead(**kw)
    for key, value in (("model.input_norm", "x"), ("model.rotation", "x"), ("model.rotation_frame", "x"),
                       ("model.size_prior_mm", -1.0), ("model.pair_features", "yes"), ("model.anchor", "x"),
                       ("model.keypoint_inputs", 1)):
        with pytest.raises(ValueError, match=key):
            make_config("SSPE-lc", preset="tiny", **{key: value})


def test_clamp_through_clamps_the_values_and_passes_the_gradient():
    x = torch.tensor([-30.0, -10.0, -2.5, 0.0, 3.0, 10.0, 12.0], dtype=torch.float64, requires_grad=True)
    y = clamp_through(x, 10.0)
    assert torch.equal(y, x.detach().clamp(-10.0, 10.0))  # the values of a clamp, exactly
    (y * torch.arange(1.0, 8.0, dtype=torch.float64)).sum().backward()
    assert torch.equal(x.grad, torch.arange(1.0, 8.0, dtype=torch.float64))  # identity, also where it clamps
    with pytest.raises(ValueError, match="limit > 0"):
        clamp_through(x, 0.0)


@pytest.mark.parametrize("translation", ["size", "centre_logdepth"])
def test_a_depth_pushed_past_the_clamp_still_gets_a_gradient(translation):
    # a head whose log-depth output sits far below -10 (z = e^-10 of the prior, about 0) must be
    # pulled back by the pose loss; with a plain clamp its gradient was 0 and the head stayed there
    torch.manual_seed(0)
    head = PoseHead(n_keypoints=3, m_vectors=4, pairwise=True, aggregator="mean", translation=translation).double()
    with torch.no_grad():
        head.phi_g[-1].bias[-1] = -40.0  # p_2, the log-depth (last output)
    u = torch.randn(2, 3, 4, 4, dtype=torch.float64)
    u[..., 2:] = torch.nn.functional.normalize(u[..., 2:], dim=-1)
    out = head(u)
    assert (out["translation"][:, 2] < 0.1).all()  # stuck at the clamp: z = e^-10 of the prior, about 0
    loss = (out["translation"][:, 2] - 800.0).abs().mean()  # the object is 800 mm away
    loss.backward()
    assert head.phi_g[-1].bias.grad[-1] < 0  # descent raises p_2, i.e. the depth


def test_keypoint_anchor_uses_the_voted_keypoints_frame():
    """anchor='keypoints': c and s of the translation are the voted keypoints' centroid and RMS radius,
    and Phi_s reads the inputs in that frame; keypoint_inputs appends the keypoints to Phi_g's input."""
    from sspe.nn.keypoint_vote import vote_keypoints
    from sspe.nn.pose_head import anchor_frame

    torch.manual_seed(0)
    u = object_vectors().float()
    u_n, c, s = normalise_inputs(u)
    u_k, c_k, s_k, X_k = anchor_frame(u_n, c, s)
    X = vote_keypoints(u_n)
    c_v = X.mean(1)
    s_v = (X - c_v[:, None]).square().sum(-1).mean(1).sqrt()
    torch.testing.assert_close(c_k, c + s[:, None] * c_v)
    torch.testing.assert_close(s_k, s * s_v)
    torch.testing.assert_close(u_k[..., :2], (u_n[..., :2] - c_v[:, None, None]) / s_v[:, None, None, None])
    torch.testing.assert_close(X_k, (X - c_v[:, None]) / s_v[:, None, None])
    head = PoseHead(n_keypoints=3, m_vectors=6, anchor="keypoints", keypoint_inputs=True, **SMALL)
    assert head.phi_g[0].in_features == 3 * 8 + 3 + 2 * 3
    out = head(u)
    torch.testing.assert_close(out["features"], head.phi_s(u_k.reshape(2, 3, 3, 8)))
    g = torch.cat([out["features"].mean(2).reshape(2, -1), c_k, s_k.log()[:, None], X_k.reshape(2, 6)], 1)
    p = head.phi_g(g)[:, 6:]
    z = float(head.size_prior_mm) / s_k * torch.exp(p[:, 2])
    ab = c_k + s_k[:, None] * p[:, :2]
    torch.testing.assert_close(out["translation"], torch.cat([ab * z[:, None], z[:, None]], 1))


def test_keypoint_anchor_does_not_move_when_pixels_are_hidden():
    """The pixels' centroid moves when half the object is hidden; the voted keypoints' does not."""
    from sspe.nn.pose_head import anchor_frame

    g = torch.Generator().manual_seed(3)
    kpts = torch.tensor([[0.0, 0.0], [0.05, 0.02], [-0.04, 0.03], [0.01, -0.05]])  # normalised units
    pix = torch.rand(400, 2, generator=g) * 0.1 - 0.05
    def vectors(p):
        d = torch.nn.functional.normalize(kpts[:, None] - p[None], dim=-1)  # (n, P, 2)
        return torch.cat([p[None].expand(4, -1, -1), d], -1)[None]  # (1, n, P, 4)
    full, half = vectors(pix), vectors(pix[pix[:, 0] > 0.02])
    for u in (full, half):
        u_n, c, s = normalise_inputs(u)
        _, c_k, s_k, _ = anchor_frame(u_n, c, s)
        torch.testing.assert_close(c_k[0], kpts.mean(0), atol=1e-4, rtol=0)  # 0.06 px at f = 572
        torch.testing.assert_close(s_k[0], kpts.sub(kpts.mean(0)).square().sum(1).mean().sqrt(), atol=0, rtol=2e-3)
    assert (normalise_inputs(half)[1] - normalise_inputs(full)[1]).norm() > 0.02


def test_keypoint_translation_is_solved_from_the_rotation_and_the_voted_keypoints():
    """translation='keypoints': Phi_g has no translation output; t is translation_from_keypoints of the
    head's R and the voted keypoints, R's allocentric ray the one through their centroid."""
    from sspe.nn.keypoint_vote import translation_from_keypoints
    from sspe.nn.pose_head import anchor_frame

    torch.manual_seed(0)
    head = PoseHead(n_keypoints=3, m_vectors=6, translation="keypoints", **SMALL).double()
    assert head.phi_g[-1].out_features == 6
    u = object_vectors()
    with pytest.raises(ValueError, match="keypoints_mm"):
        head(u)  # the object's keypoints not set
    kpts = torch.tensor([[0.0, 0.0, 0.0], [40.0, 10.0, -5.0], [-20.0, 30.0, 15.0]], dtype=torch.float64)
    head.keypoints_mm.copy_(kpts)
    out = head(u)
    u_n, c, s = normalise_inputs(u)
    _, c_k, s_k, X_k = anchor_frame(u_n, c, s)
    X = c_k[:, None] + s_k[:, None, None] * X_k
    g = torch.cat([head.phi_s(u_n.reshape(2, 3, 3, 8)).mean(2).reshape(2, -1), c, s.log()[:, None]], 1)
    ray = torch.cat([X.mean(1), torch.ones(2, 1, dtype=X.dtype)], 1)
    R = ray_rotation(ray) @ rotation_6d_to_matrix(head.phi_g(g))
    torch.testing.assert_close(out["R"], R)
    torch.testing.assert_close(out["translation"], translation_from_keypoints(R, X, kpts))
    # R enters the solve without its gradient: t reaches the vectors (through the vote), not Phi_g
    assert out["R"].requires_grad and not out["translation"].requires_grad  # no parameter reaches t
    assert "keypoints_mm" in head.state_dict()  # travels with the weights
    assert "keypoints_mm" not in PoseHead(n_keypoints=3, m_vectors=6, **SMALL).state_dict()
    u.requires_grad_(True)
    frozen = out["R"].detach()  # with R held fixed, t is differentiable in the vectors
    assert torch.autograd.gradcheck(
        lambda x: translation_from_keypoints(frozen, _voted(x), kpts), (u,))
    with pytest.raises(ValueError, match="input_norm='centroid'"):
        PoseHead(n_keypoints=3, m_vectors=6, translation="keypoints", input_norm="none", **SMALL)


def _voted(u):
    from sspe.nn.pose_head import anchor_frame

    u_n, c, s = normalise_inputs(u)
    _, c_k, s_k, X_k = anchor_frame(u_n, c, s)
    return c_k[:, None] + s_k[:, None, None] * X_k


def test_keypoint_translation_recovers_the_pose_of_perfect_vectors():
    """With vectors that point exactly at projected keypoints and the true rotation, the solved t is the true one."""
    from sspe.geometry import quaternion_to_rotation_matrix
    from sspe.nn.keypoint_vote import translation_from_keypoints, vote_keypoints

    g = torch.Generator().manual_seed(1)
    R = quaternion_to_rotation_matrix(torch.randn(1, 4, generator=g, dtype=torch.float64))
    P = 50 * torch.randn(9, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([[30.0, -40.0, 800.0]], dtype=torch.float64)
    cam = (R[0] @ P.T).T + t
    kp = cam[:, :2] / cam[:, 2:]  # (9, 2)
    pix = kp.mean(0) + 0.04 * torch.randn(200, 2, generator=g, dtype=torch.float64)
    d = torch.nn.functional.normalize(kp[:, None] - pix[None], dim=-1)
    u = torch.cat([pix[None].expand(9, -1, -1), d], -1)[None]
    u_n, c, s = normalise_inputs(u)
    X = c[:, None] + s[:, None, None] * vote_keypoints(u_n)
    torch.testing.assert_close(X[0], kp, atol=3e-4, rtol=0)  # the vote's ridge: < 0.2 px at f = 572
    err = (translation_from_keypoints(R, X, P) - t)[0]
    assert float(err.norm()) < 1.0  # mm


def test_vote_vectors_feed_the_vote_all_and_phi_s_the_first_m():
    """vote_vectors M: the frame and the voting layer read all M vectors, Phi_s the first m."""
    from sspe.nn.keypoint_vote import translation_from_keypoints
    from sspe.nn.sampling import sample_pixels

    torch.manual_seed(0)
    head = PoseHead(n_keypoints=3, m_vectors=4, translation="keypoints", keypoint_inputs=True, vote_vectors=10,
                    **SMALL).double()
    kpts = torch.tensor([[0.0, 0.0, 0.0], [40.0, 10.0, -5.0], [-20.0, 30.0, 15.0]], dtype=torch.float64)
    head.keypoints_mm.copy_(kpts)
    assert head.sampled_vectors == 10 and head.m_vectors == 4
    u = object_vectors(m=10)
    out = head(u)
    u_n, _, _ = normalise_inputs(u)  # the frame of all M pixels
    torch.testing.assert_close(out["features"], head.phi_s(u_n[:, :, :4].reshape(2, 3, 2, 8)))
    torch.testing.assert_close(out["translation"], translation_from_keypoints(out["R"], _voted(u), kpts))
    assert not torch.equal(_voted(u), _voted(u[:, :, :4]))  # the vote used more than the first m
    with pytest.raises(ValueError, match="vote_vectors"):
        head(object_vectors(m=4))
    for bad in (dict(vote_vectors=2), dict(vote_vectors=10, translation="size")):
        with pytest.raises(ValueError, match="vote_vectors"):
            PoseHead(n_keypoints=3, m_vectors=4, **{"translation": "keypoints", **bad}, **SMALL)
    # the first m of a draw of M are the draw of m with the same generator (the keys' top-k order)
    mask = torch.rand(1, 12, 12, generator=torch.Generator().manual_seed(3)) > 0.4
    big, _ = sample_pixels(mask, 3, 10, torch.Generator().manual_seed(5))
    small, _ = sample_pixels(mask, 3, 4, torch.Generator().manual_seed(5))
    assert torch.equal(big[..., :4], small)


def test_vote_vectors_config():
    cfg = make_config("SSPE-r", "tiny", **{"model.translation": "keypoints", "model.vote_vectors": 256})
    assert cfg.model.sampled_vectors == 256 and make_config("SSPE-r", "tiny").model.sampled_vectors == cfg.model.m_vectors
    head = PoseHead.from_config(cfg.model)
    assert head.vote_vectors == 256 and head.sampled_vectors == 256
    for bad in ({"model.vote_vectors": 256}, {"model.translation": "keypoints", "model.vote_vectors": 1}):
        with pytest.raises(ValueError, match="model.vote_vectors"):
            make_config("SSPE-r", "tiny", **bad)
