"""Tests of sspe.viz.correspondences (figures of the correspondences chapter)."""


import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from sspe.data.targets import vector_field_targets  # noqa: E402
from sspe.geometry import box_corners  # noqa: E402
from sspe.nn import PVNet  # noqa: E402
from sspe.viz import correspondences as vc  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _scene(H=40, W=50):
    """An image, a rectangular mask and the exact field towards two keypoints (one outside the image)."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(H, W, 3)).astype(np.uint8)
    mask = np.zeros((H, W), bool)
    mask[10:30, 12:35] = True
    kpts = np.array([[20.5, 18.25], [60.0, -5.0]])
    return image, mask, kpts, vector_field_targets(mask, kpts)


# ----------------------------------------------------------------------------- architecture


def test_architecture_summary_strides_dilations_and_parameters():
    net = PVNet(n_keypoints=9, base_channels=8)
    net.train()
    rows = vc.architecture_summary(net, (64, 48))
    by_name = {r["name"]: r for r in rows}
    assert rows[-1]["name"] == "convraw" and rows[-1]["out_shape"] == (2 + 2 * 9, 64, 48)
    assert [by_name[f"backbone.layer{k}"]["stride"] for k in (1, 2, 3, 4)] == [4, 8, 8, 8]
    assert [by_name[f"backbone.layer{k}"]["dilation"] for k in (1, 2, 3, 4)] == [1, 1, 2, 4]
    assert by_name["backbone.layer4"]["out_shape"] == (64, 8, 6)
    assert sum(r["params"] for r in rows) == sum(p.numel() for p in net.parameters())
    assert net.training  # the mode is restored
    text = vc.format_summary(rows)
    assert "convraw" in text and f"{sum(p.numel() for p in net.parameters()):,}" in text.splitlines()[-1]


def test_architecture_summary_accepts_a_model_holding_pvnet():
    holder = torch.nn.Module()
    holder.pvnet = PVNet(n_keypoints=4, base_channels=4)
    assert vc.architecture_summary(holder, (16, 16))[-1]["out_shape"] == (10, 16, 16)


def test_architecture_summary_bad_input():
    with pytest.raises(ValueError, match="PVNet"):
        vc.architecture_summary(torch.nn.Linear(2, 2), (16, 16))
    with pytest.raises(ValueError, match="input_hw"):
        vc.architecture_summary(PVNet(base_channels=4), (4, 16))
    with pytest.raises(ValueError, match="input_hw"):
        vc.architecture_summary(PVNet(base_channels=4), 16)
    with pytest.raises(ValueError, match="row"):
        vc.format_summary([])


# ----------------------------------------------------------------------------- fields


def test_field_to_rgb_colours_directions():
    v = np.zeros((2, 1, 4))
    v[:, 0, 0] = (1.0, 0.0)  # +x: red
    v[:, 0, 1] = (0.0, 1.0)  # +y (down): a quarter turn of hue
    v[:, 0, 2] = (-1.0, 0.0)  # -x: cyan
    mask = np.array([[True, True, True, False]])
    rgb = vc.field_to_rgb(torch.from_numpy(v), mask)
    np.testing.assert_allclose(rgb[0, 0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(rgb[0, 1], [0.5, 1.0, 0.0])
    np.testing.assert_allclose(rgb[0, 2], [0.0, 1.0, 1.0])
    np.testing.assert_allclose(rgb[0, 3], [1.0, 1.0, 1.0])  # outside the mask
    wheel = vc.direction_wheel(9)
    np.testing.assert_allclose(wheel[4, 8], [1.0, 0.0, 0.0])  # right of centre: +x
    np.testing.assert_allclose(wheel[0, 0], [1.0, 1.0, 1.0])  # corner: outside the disc
    with pytest.raises(ValueError, match="vectors"):
        vc.field_to_rgb(np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="mask"):
        vc.field_to_rgb(np.zeros((2, 2, 2)), np.ones((3, 2), bool))
    with pytest.raises(ValueError, match="size"):
        vc.direction_wheel(2)


def test_plot_vector_field_draws_one_unit_arrow_per_grid_pixel():
    image, mask, kpts, field = _scene()
    ax = vc.plot_vector_field(image, field[0], mask, keypoint_xy=kpts[0], step=4, zoom=1.5)
    quiver = ax.collections[0]
    xy = quiver.get_offsets()
    ys, xs = np.nonzero(mask)
    on_grid = (xs % 4 == 0) & (ys % 4 == 0)
    assert len(xy) == on_grid.sum()
    np.testing.assert_array_equal(xy, np.stack([xs[on_grid], ys[on_grid]], 1))
    u, v = quiver.U, quiver.V
    np.testing.assert_allclose(np.hypot(u, v), 0.8 * 4)
    expected = (kpts[0] - xy) / np.linalg.norm(kpts[0] - xy, axis=1, keepdims=True) * 0.8 * 4
    np.testing.assert_allclose(np.stack([u, v], 1), expected, atol=1e-5)
    with pytest.raises(ValueError, match="vectors"):
        vc.plot_vector_field(image, field[0][:, :5], mask)
    with pytest.raises(ValueError, match="step"):
        vc.plot_vector_field(image, field[0], mask, step=0)
    with pytest.raises(ValueError, match="zoom"):
        vc.plot_vector_field(image, field[0], mask, zoom=0.5)


def test_plot_field_panels():
    image, mask, kpts, field = _scene()
    tensor_image = torch.from_numpy(image).permute(2, 0, 1).float() / 255.0  # as the network sees it
    fig = vc.plot_field_panels(tensor_image, {"gt": (mask, field), "pred": (torch.from_numpy(mask),
                                                                            torch.from_numpy(field))},
                               keypoint=1, kpts_2d=kpts, zoom=2.0)
    assert isinstance(fig, Figure)
    titles = [ax.get_title() for ax in fig.axes]
    assert "gt: mask" in titles and "pred: arrows" in titles and "pred: direction to keypoint 1" in titles
    with pytest.raises(ValueError, match="keypoint"):
        vc.plot_field_panels(image, {"gt": (mask, field)}, keypoint=2)
    with pytest.raises(ValueError, match="vectors"):
        vc.plot_field_panels(image, {"gt": (mask, field[0])})
    with pytest.raises(ValueError, match="at least one row"):
        vc.plot_field_panels(image, {})


# ----------------------------------------------------------------------------- voting


def test_voting_hypotheses_counts_match_a_plain_loop():
    image, mask, kpts, field = _scene(20, 24)
    rng = np.random.default_rng(1)
    noisy = field[0] + 0.3 * rng.standard_normal(field[0].shape) * mask  # imperfect directions
    votes = vc.voting_hypotheses(mask, noisy, n_hypotheses=16, inlier_cos=0.95,
                                 generator=torch.Generator().manual_seed(3))
    hyps, counts, pixels = votes["hypotheses"], votes["counts"], votes["pixels"]
    assert hyps.shape[1] == 2 and len(counts) == len(hyps) > 0
    for h, c in zip(hyps, counts):
        expected = 0
        for x, y in pixels:
            d = noisy[:, int(y), int(x)]
            e = h - (x, y)
            if np.linalg.norm(e) > 0 and d @ e / (np.linalg.norm(d) * np.linalg.norm(e)) > 0.95:
                expected += 1
        assert c == expected
    best = hyps[np.argmax(counts)]
    for (x, y), inlier in zip(pixels, votes["best_inliers"]):
        d, e = noisy[:, int(y), int(x)], best - (x, y)
        assert inlier == (d @ e / (np.linalg.norm(d) * np.linalg.norm(e)) > 0.95)


def test_voting_hypotheses_on_an_exact_field_all_meet_the_keypoint():
    image, mask, kpts, field = _scene()
    for k in range(2):
        votes = vc.voting_hypotheses(torch.from_numpy(mask), torch.from_numpy(field[k]), n_hypotheses=32)
        np.testing.assert_allclose(votes["hypotheses"], np.broadcast_to(kpts[k], votes["hypotheses"].shape),
                                   atol=1e-4)  # float32 targets
        assert votes["best_inliers"].mean() > 0.99  # pixels at the keypoint itself cannot vote


def test_voting_hypotheses_bad_input():
    image, mask, kpts, field = _scene()
    one = np.zeros_like(mask)
    one[3, 4] = True
    with pytest.raises(ValueError, match="at least 2"):
        vc.voting_hypotheses(one, field[0])
    with pytest.raises(ValueError, match="n_hypotheses"):
        vc.voting_hypotheses(mask, field[0], n_hypotheses=0)
    with pytest.raises(ValueError, match="inlier_cos"):
        vc.voting_hypotheses(mask, field[0], inlier_cos=1.0)
    with pytest.raises(ValueError, match="mask"):
        vc.voting_hypotheses(mask[:5], field[0])


def test_plot_voting():
    image, mask, kpts, field = _scene()
    votes = vc.voting_hypotheses(mask, field[1], n_hypotheses=8)
    ax = vc.plot_voting(image, votes, voted=kpts[1], truth=kpts[1], title="kp 1")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"hypotheses", "best hypothesis", "voted (refined)", "ground truth"} <= set(labels)
    x0, x1 = ax.get_xlim()
    assert x0 < 12 and x1 > 60  # the view reaches the keypoint outside the image
    bare = vc.plot_voting(image, votes, voted=kpts[1], truth=kpts[1], legend=False)
    assert bare.get_legend() is None  # the caller draws one legend for several panels
    assert set(bare.get_legend_handles_labels()[1]) == set(labels)
    with pytest.raises(ValueError, match="counts"):
        vc.plot_voting(image, {"hypotheses": votes["hypotheses"]})


# ----------------------------------------------------------------------------- boxes


def test_plot_pose_boxes_projects_the_corners():
    image = np.zeros((60, 80, 3), np.uint8)
    K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
    points = np.array([[-10.0, -5.0, -3.0], [10.0, 5.0, 3.0]])
    R, t = np.eye(3), np.array([1.0, 2.0, 200.0])
    failed = (np.full((3, 3), np.nan), np.full(3, np.nan))
    ax = vc.plot_pose_boxes(image, K, points, {"gt": (R, t), "estimate": failed}, zoom=1.2)
    lines = [line for line in ax.lines if isinstance(line, Line2D) and len(line.get_xdata()) == 2]
    assert len(lines) == 12
    ends = {(round(float(x), 9), round(float(y), 9)) for line in lines for x, y in line.get_xydata()}
    manual = set()
    for c in box_corners(points):
        p = K @ (R @ c + t)
        manual.add((round(p[0] / p[2], 9), round(p[1] / p[2], 9)))
    assert ends == manual
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["gt", "estimate (failed)"]
    with pytest.raises(ValueError, match="K"):
        vc.plot_pose_boxes(image, K[:2], points, {"gt": (R, t)})
    with pytest.raises(ValueError, match="colors"):
        vc.plot_pose_boxes(image, K, points, {"gt": (R, t)}, colors=[])
    with pytest.raises(ValueError, match="poses\\['gt'\\]"):
        vc.plot_pose_boxes(image, K, points, {"gt": (R, t[:2])})
