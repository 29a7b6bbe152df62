"""Tests of sspe.viz.constraints: synthetic direction vectors, the keypoint probe, the triplet demo, plots."""

import matplotlib

matplotlib.use("Agg")

import math  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from sspe.losses import triplet_regularization  # noqa: E402
from sspe.nn import PoseHead  # noqa: E402
from sspe import probes as P  # noqa: E402
from sspe.viz import constraints as C  # noqa: E402


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def scenes(S=3, n=4, m=6, size=(32, 40), seed=0):
    return P.synthetic_scenes(S, n, m, size, generator=torch.Generator().manual_seed(seed))


def clustered(n=3, h=5, D=3, noise=0.05, seed=0):
    g = torch.Generator().manual_seed(seed)
    angles = torch.arange(n) * 2 * math.pi / n
    centres = torch.zeros(n, D)
    centres[:, 0], centres[:, 1] = torch.cos(angles), torch.sin(angles)  # n directions in a plane
    return centres[:, None, :] + noise * torch.randn(n, h, D, generator=g)


# --------------------------------------------------------------------------- settings and scenes


def test_camera_matrix():
    K = P.camera_matrix((30, 50))
    torch.testing.assert_close(K, torch.tensor([[50.0, 0, 24.5], [0, 50.0, 14.5], [0, 0, 1]]))
    with pytest.raises(ValueError, match="image_size"):
        P.camera_matrix((4, 50))


def test_synthetic_scenes_vectors_point_at_their_keypoints():
    s = scenes()
    S, n, m = 3, 4, 6
    assert s["mask"].shape == (S, 32, 40) and s["kpts_2d"].shape == (S, n, 2)
    assert s["u"].shape == (S, n, m, 4) and s["kpts_norm"].shape == (S, n, 2)
    K = s["K"]
    for b in range(S):  # plain loop, independent of the vectorised construction
        for i in range(n):
            kx, ky = s["kpts_2d"][b, i].tolist()
            assert math.isclose(s["kpts_norm"][b, i, 0].item(), (kx - K[0, 2].item()) / K[0, 0].item(), rel_tol=1e-5)
            for k in range(m):
                xn, yn, dx, dy = s["u"][b, i, k].tolist()
                x, y = xn * K[0, 0].item() + K[0, 2].item(), yn * K[1, 1].item() + K[1, 2].item()
                col, row = round(x), round(y)
                assert abs(x - col) < 1e-4 and abs(y - row) < 1e-4 and s["mask"][b, row, col]
                d = math.hypot(kx - x, ky - y)
                assert abs(dx - (kx - x) / d) < 1e-5 and abs(dy - (ky - y) / d) < 1e-5


def test_synthetic_scenes_reproducible_and_checked():
    torch.testing.assert_close(scenes(seed=3)["u"], scenes(seed=3)["u"])
    assert not torch.equal(scenes(seed=3)["u"], scenes(seed=4)["u"])
    with pytest.raises(ValueError, match="n_scenes"):
        P.synthetic_scenes(0, 4, 6)
    with pytest.raises(ValueError, match="spread"):
        P.synthetic_scenes(1, 4, 6, spread=0.0)
    with pytest.raises(ValueError, match="image_size"):
        P.synthetic_scenes(1, 4, 6, image_size=(32,))


# --------------------------------------------------------------------------- probe


def test_ridge_probe_recovers_a_linear_map_like_numpy_lstsq():
    g = torch.Generator().manual_seed(0)
    X, Xt = torch.randn(200, 5, generator=g), torch.randn(50, 5, generator=g)
    A, b = torch.randn(5, 2, generator=g), torch.randn(2, generator=g)
    err = P.ridge_probe(X, X @ A + b, Xt, Xt @ A + b, ridge=0.0)
    assert err.shape == (50,) and err.max() < 1e-5  # float32 targets
    Y, Yt = torch.randn(200, 2, generator=g), torch.randn(50, 2, generator=g)  # noisy: compare to numpy
    X1 = np.c_[X.numpy(), np.ones(200)]
    w = np.linalg.lstsq(X1, Y.numpy(), rcond=None)[0]
    expected = np.linalg.norm(np.c_[Xt.numpy(), np.ones(50)] @ w - Yt.numpy(), axis=1)
    np.testing.assert_allclose(P.ridge_probe(X, Y, Xt, Yt, ridge=0.0).numpy(), expected, rtol=1e-4, atol=1e-6)
    assert P.ridge_probe(X, Y, Xt, Yt, ridge=10.0).mean() > 0  # a penalty is accepted


def test_ridge_probe_bad_shapes():
    with pytest.raises(ValueError, match="train_x"):
        P.ridge_probe(torch.zeros(4, 2), torch.zeros(4, 2), torch.zeros(3, 5), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="train_y"):
        P.ridge_probe(torch.zeros(4, 2), torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="ridge"):
        P.ridge_probe(torch.zeros(4, 2), torch.zeros(4, 2), torch.zeros(3, 2), torch.zeros(3, 2), ridge=-1.0)


def test_keypoint_probe_pairs_beat_single_vectors():
    train, test = scenes(S=40, n=3, m=10, size=(48, 48), seed=1), scenes(S=40, n=3, m=10, size=(48, 48), seed=2)
    errors = {}
    for pairwise in (False, True):
        torch.manual_seed(0)
        head = PoseHead(3, 10, pairwise=pairwise, local_widths=(256, 256), global_widths=(8,))
        errors[pairwise] = P.keypoint_probe(head, train, test)
        assert errors[pairwise].shape == (40 * 3 * (5 if pairwise else 10),)
        assert torch.isfinite(errors[pairwise]).all()
    assert errors[True].median() < errors[False].median()  # the pair fixes the keypoint, one vector cannot
    with pytest.raises(ValueError, match="PoseHead"):
        P.keypoint_probe(torch.nn.Linear(4, 4), train, test)
    with pytest.raises(ValueError, match="synthetic_scenes"):
        P.keypoint_probe(PoseHead(3, 10), {"u": train["u"]}, test)


def test_head_frame_keypoints_recounted_with_a_loop():
    s = scenes(S=3, n=4, m=6, size=(32, 40), seed=3)
    f = s["K"][0, 0].item()
    centroid, raw = PoseHead(4, 6, local_widths=(8,), global_widths=(8,)), PoseHead(4, 6, input_norm="none")
    kpts, px = P.head_frame_keypoints(centroid, s)
    assert kpts.shape == (3, 4, 2) and px.shape == (3,)
    for b in range(3):  # c and s of the scene's n*m sampled pixels, by hand
        xy = s["u"][b, :, :, :2].reshape(-1, 2).double()
        c = xy.mean(0)
        radius = math.sqrt(((xy - c) ** 2).sum(1).mean().item())
        assert px[b].item() == pytest.approx(f * radius, rel=1e-5)
        for i in range(4):
            expected = (s["kpts_norm"][b, i].double() - c) / radius
            torch.testing.assert_close(kpts[b, i].double(), expected, rtol=1e-4, atol=1e-5)
    kpts_raw, px_raw = P.head_frame_keypoints(raw, s)
    torch.testing.assert_close(kpts_raw, s["kpts_norm"])
    assert torch.all(px_raw == f)
    with pytest.raises(ValueError, match="PoseHead"):
        P.head_frame_keypoints(torch.nn.Linear(4, 4), s)


def test_keypoint_probe_of_the_default_head_follows_a_shift_and_zoom_of_each_scene():
    # Shifting and zooming each scene by its own amount (x -> a x + b in normalised coordinates) leaves
    # the default head's inputs, hence its features and the probe's fit, unchanged; one unit of the
    # head's coordinates grows by a pixels, so each error does. A probe of absolute positions would
    # have to guess each scene's b and a, and fail this.
    train, test = scenes(S=20, n=3, m=10, size=(48, 48), seed=1), scenes(S=20, n=3, m=10, size=(48, 48), seed=2)
    g = torch.Generator().manual_seed(5)

    def moved(s):
        S = s["u"].shape[0]
        a, b = 0.5 + torch.rand(S, generator=g), torch.randn(S, 2, generator=g)
        u = s["u"].clone()
        u[..., :2] = u[..., :2] * a[:, None, None, None] + b[:, None, None]
        return {**s, "u": u, "kpts_norm": s["kpts_norm"] * a[:, None, None] + b[:, None]}, a

    torch.manual_seed(0)
    head = PoseHead(3, 10, pairwise=True, local_widths=(32, 32), global_widths=(8,))
    (train_m, _), (test_m, a) = moved(train), moved(test)
    plain, big = P.keypoint_probe(head, train, test), P.keypoint_probe(head, train_m, test_m)
    per_row = a[:, None, None].expand(20, 3, 5).reshape(-1).double()  # (S n h,): each row's scene zoom
    torch.testing.assert_close(big, per_row * plain, rtol=2e-3, atol=1e-3)


# --------------------------------------------------------------------------- triplet


@pytest.mark.parametrize("mining", ["hardest", "random"])
def test_fit_triplet_lowers_the_term(mining):
    f = torch.nn.Parameter(torch.randn(1, 4, 6, 3, generator=torch.Generator().manual_seed(0)))
    start = triplet_regularization(f.detach(), 0.1, "hardest").item()
    hist = P.fit_triplet([f], lambda: f, steps=80, lr=0.05, margin=0.1, mining=mining)
    assert hist["loss"].shape == hist["hardest"].shape == (80,)
    assert hist["hardest"][-1] < 0.5 * start
    if mining == "hardest":
        np.testing.assert_allclose(hist["loss"], hist["hardest"])
    with pytest.raises(ValueError, match="steps"):
        P.fit_triplet([f], lambda: f, steps=0, lr=0.05)


# --------------------------------------------------------------------------- plots


def test_plot_vector_field_and_bad_field():
    s = scenes(S=1)
    from sspe.data.targets import vector_field_targets
    field = vector_field_targets(s["mask"][0], s["kpts_2d"][0])
    fig, ax = plt.subplots()
    assert C.plot_vector_field(ax, s["mask"][0], field[0], s["kpts_2d"][0, 0], stride=3) is ax
    assert len(ax.collections) == 1  # the quiver
    with pytest.raises(ValueError, match="field"):
        C.plot_vector_field(ax, s["mask"][0], field, s["kpts_2d"][0, 0])
    with pytest.raises(ValueError, match="stride"):
        C.plot_vector_field(ax, s["mask"][0], field[0], s["kpts_2d"][0, 0], stride=0)


def test_plot_line_constraint_marks_the_intersection_at_the_keypoint():
    mask = np.zeros((30, 40), bool)
    mask[10:20, 5:15] = True
    kpt = np.array([30.0, 12.0])
    pixels = np.array([[6.0, 11.0], [12.0, 19.0]])
    directions = (kpt - pixels) / np.linalg.norm(kpt - pixels, axis=1, keepdims=True)
    fig, ax = plt.subplots()
    C.plot_line_constraint(ax, mask, pixels, directions, kpt)
    found = [line for line in ax.lines if line.get_label() == "intersection"]
    assert len(found) == 1
    np.testing.assert_allclose(np.ravel(found[0].get_xydata()), kpt, atol=1e-9)
    fig, ax = plt.subplots()
    C.plot_line_constraint(ax, mask, pixels[:1], directions[:1], kpt)
    cands = [line for line in ax.lines if line.get_label() == "candidate keypoints"][0].get_xydata()
    assert len(cands) >= 2  # a whole ray of candidates, all on the line of the one vector
    cross = (cands[:, 0] - pixels[0, 0]) * directions[0, 1] - (cands[:, 1] - pixels[0, 1]) * directions[0, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="pixels and directions"):
        C.plot_line_constraint(ax, mask, pixels, directions[:1])


@pytest.mark.parametrize("D", [2, 3])
def test_plot_feature_geometry(D):
    fig, ax = plt.subplots()
    assert C.plot_feature_geometry(ax, clustered(D=D), "title") is ax
    assert len(ax.collections) == 3  # one scatter per keypoint
    if D == 2:  # points on the unit circle
        xy = np.concatenate([c.get_offsets() for c in ax.collections])
        np.testing.assert_allclose(np.linalg.norm(xy, axis=1), 1.0, atol=1e-9)
    with pytest.raises(ValueError, match="D >= 2"):
        C.plot_feature_geometry(ax, torch.ones(3, 4, 1))


def test_plot_similarity_matrix_is_the_cosine_matrix():
    f = clustered(noise=0.3)
    fig, ax = plt.subplots()
    image = C.plot_similarity_matrix(ax, f)
    flat = f.reshape(-1, f.shape[-1]).double()
    expected = [[float(a @ b / (a.norm() * b.norm())) for b in flat] for a in flat]
    np.testing.assert_allclose(image.get_array(), expected, atol=1e-9)
    with pytest.raises(ValueError, match="features"):
        C.plot_similarity_matrix(ax, torch.zeros(5, 3))
    assert len(set(C.keypoint_colours(12))) == 12  # distinct colours beyond tab10's ten


def test_frames_zoom_on_the_object_or_show_the_image():
    mask = np.zeros((60, 80), bool)
    mask[20:30, 30:40] = True
    field = np.zeros((2, 60, 80))
    fig, (a, b) = plt.subplots(1, 2)
    C.plot_vector_field(a, mask, field, (45.0, 25.0))
    C.plot_vector_field(b, mask, field, (45.0, 25.0), frame="image")
    assert b.get_xlim() == (-0.5, 79.5) and b.get_ylim() == (59.5, -0.5)
    (x0, x1), (y1, y0) = a.get_xlim(), a.get_ylim()
    assert x1 - x0 < 79 and x0 < 30 and x1 > 45 and y0 < 20 and y1 > 29  # the mask and the keypoint in view
    with pytest.raises(ValueError, match="frame"):
        C.plot_vector_field(a, mask, field, (45.0, 25.0), frame="zoom")
