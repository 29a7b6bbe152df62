"""Tests of sspe.viz.augmentation: keypoint residuals and sample panels."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from sspe.data.augment import warp_sample  # noqa: E402
from sspe.data.linemod import LINEMOD_K  # noqa: E402
from sspe.geometry import project_points  # noqa: E402
from sspe.viz import augmentation as A  # noqa: E402


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def sample(seed=0):
    """A 120 x 160 image of a box-shaped object with exact keypoints and pose."""
    rng = np.random.default_rng(seed)
    K = np.array(LINEMOD_K, np.float64) / 4
    K[2, 2] = 1.0
    kpts_3d = np.array([[0, 0, 0], [40, 30, 20], [-40, 30, -20], [40, -30, -20], [-40, -30, 20]], np.float64)
    R, t = np.eye(3), np.array([5.0, -3.0, 600.0])
    image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    kpts_2d = project_points(kpts_3d, K, R, t)
    mask = np.zeros((120, 160), bool)
    lo, hi = np.floor(kpts_2d.min(0)).astype(int), np.ceil(kpts_2d.max(0)).astype(int)
    mask[lo[1]:hi[1], lo[0]:hi[0]] = True
    return {"image": image, "mask": mask, "K": K, "R": R, "t": t, "kpts_3d": kpts_3d, "kpts_2d": kpts_2d}


def test_keypoint_residual_zero_for_exact_and_positive_for_pnp():
    s = sample()
    assert A.keypoint_residual_px(s).max() < 1e-9
    exact = warp_sample(s, rotate_deg=20.0, shift_px=(6.0, -4.0), scale=1.15, pose_update="exact")
    pnp = warp_sample(s, rotate_deg=20.0, shift_px=(6.0, -4.0), scale=1.15, pose_update="pnp")
    assert A.keypoint_residual_px(exact).max() < 1e-6
    res = A.keypoint_residual_px(pnp)
    for i in range(len(res)):  # plain loop against the vectorised residual
        p = project_points(pnp["kpts_3d"][i:i + 1], pnp["K"], pnp["R"], pnp["t"])[0]
        assert res[i] == pytest.approx(np.hypot(*(p - pnp["kpts_2d"][i])))
    assert res.max() > 1e-3


def test_keypoint_residual_bad_input():
    s = sample()
    with pytest.raises(ValueError, match="missing"):
        A.keypoint_residual_px({"kpts_2d": s["kpts_2d"]})
    with pytest.raises(ValueError, match="kpts_2d"):
        A.keypoint_residual_px({**s, "kpts_2d": s["kpts_2d"][:2]})


def test_plot_sample_grid_and_views():
    s = sample()
    chw = {**s, "image": np.moveaxis(s["image"], -1, 0) / 255.0}  # the tensor layout is accepted
    fig = A.plot_sample_grid({"a": [s, chw], "b": [s]}, titles={"a": ["one", "two"], "b": ["three"]})
    assert isinstance(fig, Figure) and len(fig.axes) == 4
    assert not fig.axes[3].axison  # the empty cell of the shorter row
    assert fig.axes[0].get_title() == "one"
    fig = A.plot_input_views(s, ((80.0, 60.0), 50.0), {"view": s})
    assert len(fig.axes) == 2 and len(fig.axes[0].patches) == 1


def test_plot_sample_bad_input():
    s = sample()
    _, ax = plt.subplots()
    with pytest.raises(ValueError, match="mask"):
        A.plot_sample(ax, {**s, "mask": s["mask"][:10]})
    with pytest.raises(ValueError, match="image"):
        A.plot_sample(ax, {**s, "image": s["image"][..., :2]})
    with pytest.raises(ValueError, match="non-empty"):
        A.plot_sample_grid({"a": []})
    with pytest.raises(ValueError, match="titles"):
        A.plot_sample_grid({"a": [s]}, titles={"a": ["x", "y"]})
    with pytest.raises(ValueError, match="window side"):
        A.plot_input_views(s, ((1.0, 1.0), 0.0), {})
