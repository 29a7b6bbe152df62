"""Tests of the BOP challenge's VSD (sspe.metrics.bop.vsd, AR_VSD) against hand-built depth maps,
a per-pixel loop, and loops over taus and thresholds; and of the depth renderer it is fed with."""

import math

import numpy as np
import pytest

from sspe import metrics as M

K = np.array([[500.0, 0.0, 15.5], [0.0, 500.0, 11.5], [0.0, 0.0, 1.0]])


def _loop_vsd(d_i, d_e, d_g, taus, delta, K=None):
    """bop_toolkit's vsd (bop19 visibility, step cost), one pixel at a time in plain Python."""
    h, w = d_i.shape
    cells = []
    for v in range(h):
        for u in range(w):
            s = 1.0 if K is None else math.sqrt(((u - K[0, 2]) / K[0, 0]) ** 2 + ((v - K[1, 2]) / K[1, 1]) ** 2 + 1)
            i, e, g = d_i[v, u] * s, d_e[v, u] * s, d_g[v, u] * s
            vg = g > 0 and (g - i <= delta or i == 0)
            ve = (e > 0 and (e - i <= delta or i == 0)) or (vg and e > 0)
            cells.append((vg, ve, abs(e - g)))
    union = sum(1 for vg, ve, _ in cells if vg or ve)
    if union == 0:
        return [1.0] * len(taus)
    return [1.0 - sum(1 for vg, ve, d in cells if vg and ve and d < tau) / union for tau in taus]


def test_a_flat_square_half_shifted_beyond_tau():
    d_i = np.zeros((10, 10))  # no test depth: everything rendered is visible
    d_g = np.zeros((10, 10))
    d_g[2:8, 2:8] = 500.0  # a 6 x 6 square at 500 mm
    d_e = d_g.copy()
    d_e[2:5, 2:8] = 530.0  # half of it 30 mm further
    e = M.vsd(d_i, d_e, d_g, [10.0, 20.0, 40.0], delta=15.0)
    assert e == pytest.approx([0.5, 0.5, 0.0])
    # the estimate slid 3 pixels sideways (6 x 5 on the canvas): union 48 pixels, 18 matched
    d_e = np.zeros((10, 10))
    d_e[2:8, 5:10] = 500.0
    e = M.vsd(d_i, d_e, d_g, [5.0])
    assert e == pytest.approx([1 - 18 / 48])


def test_identity_is_zero_and_nothing_visible_is_one():
    rng = np.random.default_rng(0)
    d_g = np.where(rng.random((12, 16)) < 0.5, rng.uniform(400, 600, (12, 16)), 0.0)
    d_i = np.where(d_g > 0, d_g + rng.uniform(-5, 5, d_g.shape), 800.0)
    assert np.array_equal(M.vsd(d_i, d_g, d_g, M.VSD_TAUS), np.zeros(10))
    assert np.array_equal(M.vsd(d_i, d_g, d_g, [1.0], K=K), [0.0])
    zero = np.zeros((12, 16))
    assert np.array_equal(M.vsd(d_i, zero, zero, [1.0, 2.0]), [1.0, 1.0])


def test_behind_an_occluder():
    """An occluder at 300 mm hides the left half of both renderings (at 500 and 505 mm): only the
    right half is compared, where the 5 mm offset is within tau = 10 and beyond tau = 2."""
    d_g = np.zeros((6, 8))
    d_g[1:5, 1:7] = 500.0
    d_e = np.where(d_g > 0, 505.0, 0.0)
    d_i = np.full((6, 8), 900.0)
    d_i[:, :4] = 300.0  # the occluder covers columns 0-3
    d_i[1:5, 4:7] = 500.0  # the object is seen where the occluder is not
    assert M.vsd(d_i, d_e, d_g, [10.0, 2.0]) == pytest.approx([0.0, 1.0])
    # the estimate wholly behind the occluder, the ground truth visible on the right: the
    # estimate is still compared on V_gt (bop_toolkit's visib_est), so e is the same
    d_i[1:5, 4:7] = 500.0
    d_far = np.where(d_g > 0, 505.0, 0.0)
    d_far[1:5, 4:7] = 700.0  # beyond delta from D_I = 500: not visible by itself
    assert M.vsd(d_i, d_far, d_g, [10.0, 300.0]) == pytest.approx([1.0, 0.0])
    # everything behind the occluder: no visible pixel, the error is 1
    d_i[:] = 300.0
    assert M.vsd(d_i, d_e, d_g, [10.0]) == pytest.approx([1.0])


@pytest.mark.parametrize("seed", range(6))
def test_the_vectorised_vsd_matches_a_per_pixel_loop(seed):
    rng = np.random.default_rng(seed)
    shape = (9, 13)

    def depth(p_zero):
        d = rng.uniform(450, 550, shape)
        return np.where(rng.random(shape) < p_zero, 0.0, d)

    d_i, d_e, d_g = depth(0.2), depth(0.5), depth(0.5)
    near = (rng.random(shape) < 0.4) & (d_g > 0) & (d_e > 0)
    d_e[near] = d_g[near] + rng.uniform(-20, 20, near.sum())  # some pixels close to the ground truth
    taus = [2.0, 10.0, 30.0, 60.0]
    for k in (None, K):
        got = M.vsd(d_i, d_e, d_g, taus, delta=15.0, K=k)
        assert got == pytest.approx(_loop_vsd(d_i, d_e, d_g, taus, 15.0, k), abs=1e-12)


def test_ar_vsd_against_a_loop_over_taus_and_thresholds():
    rng = np.random.default_rng(3)
    errors = [rng.random(4).tolist() for _ in range(7)] + [None, [0.0] * 4]
    thetas = [0.1, 0.3, 0.5]
    hits = [e is not None and e[k] < th for e in errors for k in range(4) for th in thetas]
    assert M.vsd_average_recall(errors, thetas) == pytest.approx(100 * sum(hits) / len(hits))
    assert M.vsd_average_recall([[0.0] * 10] * 3) == 100.0
    assert M.vsd_average_recall([[0.05] * 10]) == pytest.approx(90.0)  # strictly below 0.05 fails
    assert M.vsd_average_recall([None, None]) == 0.0
    assert M.vsd_average_recall([]) is None
    assert M.VSD_TAUS == M.VSD_THRESHOLDS == (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    with pytest.raises(ValueError, match="one value per tau"):
        M.vsd_average_recall([[0.1, 0.2], [0.1]])
    with pytest.raises(ValueError, match="thresholds"):
        M.vsd_average_recall([[0.1]], [-0.1])


def test_bop_summary_adds_ar_vsd_only_when_asked():
    records = [{"mssd_mm": 1.0, "mspd_px": 1.0, "vsd": [0.0] * 10}, {"valid": False}]
    plain = M.bop_summary(records, 100.0, 640)
    assert plain["ar_vsd"] is None and plain["ar_bop"] is None
    s = M.bop_summary(records, 100.0, 640, with_vsd=True)
    assert s["ar_vsd"] == 50.0
    assert s["ar_bop"] == pytest.approx((s["ar_vsd"] + s["ar_mssd"] + s["ar_mspd"]) / 3)


def test_bad_inputs_name_the_argument():
    d = np.zeros((4, 5))
    with pytest.raises(ValueError, match="depth_test"):
        M.vsd(np.zeros(5), d, d, [1.0])
    with pytest.raises(ValueError, match="depth_est"):
        M.vsd(d, np.zeros((4, 6)), d, [1.0])
    with pytest.raises(ValueError, match="depth_gt"):
        M.vsd(d, d, np.full((4, 5), -1.0), [1.0])
    with pytest.raises(ValueError, match="depth_gt"):
        M.vsd(d, d, np.full((4, 5), np.nan), [1.0])
    with pytest.raises(ValueError, match="taus"):
        M.vsd(d, d, d, [-1.0])
    with pytest.raises(ValueError, match="taus"):
        M.vsd(d, d, d, [])
    with pytest.raises(ValueError, match="delta"):
        M.vsd(d, d, d, [1.0], delta=-1.0)
    with pytest.raises(ValueError, match="K"):
        M.vsd(d, d, d, [1.0], K=np.eye(2))


# --------------------------------------------------------------------------- the depth renderer


def _box(side=40.0):
    import trimesh

    mesh = trimesh.creation.box(extents=(side, side, side))
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_render_depth_of_a_box_facing_the_camera():
    from sspe.data.depth import render_depth

    v, f = _box()
    Kc = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    d = render_depth(v, f, Kc, np.eye(3), [0.0, 0.0, 500.0], (48, 64))
    # the face at z = 480 spans |x| <= 20 mm: |u - cx| <= 100 * 20 / 480 = 4.17 px
    assert d[23, 31] == pytest.approx(480.0) and d[23, 28] == pytest.approx(480.0) and d[23, 27] == 0
    assert np.count_nonzero(d) == 8 * 8 and np.allclose(d[d > 0], 480.0)
    # a pose with the box across the camera plane draws what lies in front, without raising
    part = render_depth(v, f, Kc, np.eye(3), [0.0, 0.0, 10.0], (48, 64))
    assert part.shape == (48, 64) and (part >= 0).all()
    assert not render_depth(v, f, Kc, np.eye(3), [0.0, 0.0, -100.0], (48, 64)).any()


def test_render_depth_rejects_bad_input():
    from sspe.data.depth import render_depth

    v, f = _box()
    args = dict(K=K, R=np.eye(3), t=[0, 0, 500.0], size=(24, 32))
    with pytest.raises(ValueError, match="vertices"):
        render_depth(v[:, :2], f, **args)
    with pytest.raises(ValueError, match="faces"):
        render_depth(v, f + 100, **args)
    with pytest.raises(ValueError, match="R"):
        render_depth(v, f, **{**args, "R": np.full((3, 3), np.nan)})
    with pytest.raises(ValueError, match="size"):
        render_depth(v, f, **{**args, "size": (0, 32)})


def test_rendered_ground_truth_matches_the_benchmark_depth(synth_root):
    """The synthetic benchmark's depth images agree with the object rendered at its ground truth
    where it is visible, so VSD of the ground truth is 0 on every instance with a visible pixel."""
    from sspe.data.bop import BopDataset
    from sspe.data.depth import render_depth, split_has_depth

    assert split_has_depth(synth_root, "test_lmo") and not split_has_depth(synth_root, "no_such_split")
    ds = BopDataset(synth_root, "test_lmo", obj_id=1, load_depth=True)
    mesh = ds.model_mesh(1)
    for i in range(min(3, len(ds))):
        s = ds[i]
        d_gt = render_depth(mesh.vertices, mesh.faces, s["K"], s["R"], s["t"], s["depth"].shape)
        seen = s["mask"] & (d_gt > 0)
        assert np.abs(d_gt[seen] - s["depth"][seen]).max() <= 1.0  # uint16 mm, and rasterisation ties
        e = M.vsd(s["depth"], d_gt, d_gt, [0.05 * ds.diameter(1)], K=s["K"])
        assert e[0] == (0.0 if seen.any() else 1.0)
