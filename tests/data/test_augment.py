"""Tests of sspe.data.augment on a synthetic box whose mask and keypoints we render ourselves."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from sspe.config import AugmentConfig
from sspe.data import augment as aug
from sspe.data.pipeline import crop_and_resize

H, W = 240, 320
K = np.array([[286.2, 0.0, 162.6], [0.0, 286.8, 121.0], [0.0, 0.0, 1.0]])
HALF = np.array([50.0, 40.0, 30.0])  # box half extents, mm
CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * HALF
KPTS = np.vstack([np.zeros(3), CORNERS])  # (9, 3): centre first, like select_keypoints
BLOB_SIGMA = 1.5


def project(points, K, R, t):
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def render_box_mask(K, R, t, hw):
    """Pixel centres inside the convex hull of the projected box corners (the box's silhouette)."""
    pts = project(CORNERS, K, R, t)
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    ys, xs = np.mgrid[0:hw[0], 0:hw[1]]
    inside = np.ones(hw, bool)
    sign = None
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        cross = (b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])
        sign = np.sign(np.sum((b[0] - a[0]) * (hull[:, 1] - a[1]) - (b[1] - a[1]) * (hull[:, 0] - a[0])))
        inside &= cross * sign >= 0
    return inside


def make_sample(R=None, t=(15.0, -8.0, 700.0)):
    R = cv2.Rodrigues(np.array([0.4, -0.6, 0.25]))[0] if R is None else R
    t = np.asarray(t, float)
    mask = render_box_mask(K, R, t, (H, W))
    rng = np.random.default_rng(0)
    image = np.zeros((H, W, 3), np.uint8)
    ys, xs = np.mgrid[0:H, 0:W]
    blobs = np.zeros((H, W))
    for x, y in project(KPTS, K, R, t):  # channel 0: a Gaussian blob at every keypoint
        blobs += np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * BLOB_SIGMA**2))
    image[..., 0] = np.round(250 * np.clip(blobs, 0, 1))
    image[..., 1] = np.where(mask, 200, 40)
    image[..., 2] = rng.integers(0, 256, (H, W))
    return {"image": image, "mask": mask, "K": K.copy(), "R": R, "t": t, "kpts_3d": KPTS.copy(),
            "obj_id": 5, "visib_fract": 1.0}


def blob_centroids(image, expected, radius=5):
    """Intensity centroid of channel 0 in a window around each expected position (x, y).

    Positions closer than 2 * radius to another one (overlapping blobs) come back as their expected
    position, so they neither pass nor fail a comparison by themselves.
    """
    ch = image[..., 0].astype(np.float64)
    dist = np.linalg.norm(expected[:, None] - expected[None], axis=-1) + np.eye(len(expected)) * 1e9
    out = []
    for i, (x, y) in enumerate(expected):
        if dist[i].min() < 2 * radius:
            out.append([x, y])
            continue
        x0, y0 = int(round(x)), int(round(y))
        win = ch[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1]
        gy, gx = np.mgrid[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1]
        out.append([(win * gx).sum() / win.sum(), (win * gy).sum() / win.sum()])
    assert (dist.min(axis=1) >= 2 * radius).sum() >= 3, "too few isolated blobs to compare"
    return np.array(out)


def interior(pts, hw, margin):
    """Which (x, y) points lie at least ``margin`` px inside an image of size hw."""
    return (pts >= margin).all(axis=1) & (pts[:, 0] < hw[1] - 1 - margin) & (pts[:, 1] < hw[0] - 1 - margin)


def boundary_band(mask):
    k = np.ones((3, 3), np.uint8)
    m = mask.astype(np.uint8)
    return (cv2.dilate(m, k) > 0) & ~(cv2.erode(m, k) > 0)


@pytest.fixture
def sample():
    return make_sample()


# ---------------------------------------------------------------------------------------------
# geometric warp
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rotate, shift, scale", [(25.0, (15.0, -10.0), 1.15), (-30.0, (-20.0, 12.0), 0.85)])
def test_exact_intrinsics_image_mask_pose_agree(sample, rotate, shift, scale):
    out = aug.warp_sample(sample, rotate_deg=rotate, shift_px=shift, scale=scale, scale_mode="intrinsics")
    # Pose and keypoints: the returned keypoints are the projection under the new pose and K.
    np.testing.assert_allclose(project(KPTS, out["K"], out["R"], out["t"]), out["kpts_2d"], atol=1e-9)
    # Image: the blobs drawn at the old keypoints now sit at the new keypoints (< 0.5 px).
    err = np.linalg.norm(blob_centroids(out["image"], out["kpts_2d"]) - out["kpts_2d"], axis=1)
    assert err.max() < 0.5, err
    # Mask: equals the box re-rendered under the new pose and K, except on the 1-px boundary band.
    rendered = render_box_mask(out["K"], out["R"], out["t"], (H, W))
    diff = rendered ^ out["mask"]
    assert not (diff & ~boundary_band(rendered)).any()
    # The centre moved by the requested shift and R stayed a rotation.
    c_old, c_new = project(KPTS[:1], K, sample["R"], sample["t"]), out["kpts_2d"][:1]
    np.testing.assert_allclose(c_new - c_old, [shift], atol=1e-6)
    np.testing.assert_allclose(out["R"] @ out["R"].T, np.eye(3), atol=1e-12)
    assert out["obj_id"] == 5 and sample["image"] is not out["image"]


def test_exact_rotation_is_about_object_centre(sample):
    out = aug.warp_sample(sample, rotate_deg=90.0)
    c = project(KPTS[:1], K, sample["R"], sample["t"])[0]
    np.testing.assert_allclose(out["kpts_2d"][0], c, atol=1e-9)
    # A 90 degree turn maps the offset (dx, dy) of each keypoint to about (-dy, dx) (fx ~ fy).
    d_old = project(KPTS, K, sample["R"], sample["t"]) - c
    d_new = out["kpts_2d"] - c
    np.testing.assert_allclose(d_new, np.c_[-d_old[:, 1], d_old[:, 0]], atol=2.0)


def test_depth_scale_error_matches_documented_formula(sample):
    scale = 1.2
    exact = aug.warp_sample(sample, rotate_deg=10.0, shift_px=(5, 5), scale=scale, scale_mode="intrinsics")
    depth = aug.warp_sample(sample, rotate_deg=10.0, shift_px=(5, 5), scale=scale, scale_mode="depth")
    np.testing.assert_array_equal(depth["K"], K)
    np.testing.assert_array_equal(depth["image"], exact["image"])  # same image warp S K R_c K^-1
    c = exact["kpts_2d"][0]
    np.testing.assert_allclose(depth["kpts_2d"][0], c, atol=1e-9)  # centre exact
    # Documented: a point r px from c at depth offset d_z lands at r (Z + d_z) / (Z + s d_z).
    cam = KPTS @ exact["R"].T + exact["t"]  # zoom-free camera frame (intrinsics mode keeps the pose)
    Z, d_z = cam[0, 2], cam[:, 2] - cam[0, 2]
    predicted = c + (exact["kpts_2d"] - c) * ((Z + d_z) / (Z + scale * d_z))[:, None]
    np.testing.assert_allclose(depth["kpts_2d"], predicted, atol=1e-6)
    err = np.linalg.norm(depth["kpts_2d"] - exact["kpts_2d"], axis=1)
    assert 0.05 < err.max() < 1.5


@pytest.mark.parametrize("t", [(15.0, -8.0, 700.0), (150.0, 100.0, 700.0)])
def test_pnp_pose_update(t):
    sample = make_sample(t=t)
    out = aug.warp_sample(sample, rotate_deg=20.0, shift_px=(10.0, -6.0), scale=1.1, pose_update="pnp")
    np.testing.assert_array_equal(out["K"], K)
    # Image and returned keypoints agree (the similarity moved both).
    err_img = np.linalg.norm(blob_centroids(out["image"], out["kpts_2d"]) - out["kpts_2d"], axis=1)
    assert err_img.max() < 0.5
    # Tolerance: the PnP residual (documented in the module) stays under 1 px for these moderate
    # parameters, on and 0.18 m off the optical axis.
    resid = np.linalg.norm(project(KPTS, K, out["R"], out["t"]) - out["kpts_2d"], axis=1)
    assert resid.max() < 1.0, resid
    # PnP pose close to the exact (depth-mode) pose.
    depth = aug.warp_sample(sample, rotate_deg=20.0, shift_px=(10.0, -6.0), scale=1.1)
    angle = np.degrees(np.arccos(np.clip((np.trace(out["R"] @ depth["R"].T) - 1) / 2, -1, 1)))
    assert angle < 2.0 and np.linalg.norm(out["t"] - depth["t"]) < 20.0
    rendered = render_box_mask(K, out["R"], out["t"], (H, W))
    assert (rendered & out["mask"]).sum() / (rendered | out["mask"]).sum() > 0.97


def test_identity_warp_is_identity(sample):
    out = aug.warp_sample(sample)
    np.testing.assert_array_equal(out["image"], sample["image"])
    np.testing.assert_array_equal(out["mask"], sample["mask"])
    np.testing.assert_allclose(out["R"], sample["R"], atol=1e-12)
    np.testing.assert_allclose(out["t"], sample["t"], atol=1e-9)


# ---------------------------------------------------------------------------------------------
# random erasing and photometric operations
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fraction", [(0.1, 0.3), (0.3, 0.9)])
def test_random_erase_fraction_in_range(sample, fraction):
    ys, xs = np.nonzero(sample["mask"])
    bw, bh = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
    tol = 0.5 * (bw + bh) / (bw * bh)  # one rounding step of the rectangle's sides
    fracs = []
    for seed in range(60):
        rng = np.random.default_rng(seed)
        img, mask, box = aug.random_erase(sample["image"], sample["mask"], rng, fraction)
        x0, y0, x1, y1 = box
        assert xs.min() <= x0 < x1 <= xs.max() + 1 and ys.min() <= y0 < y1 <= ys.max() + 1
        fracs.append((x1 - x0) * (y1 - y0) / (bw * bh))
        inside = np.zeros_like(mask)
        inside[y0:y1, x0:x1] = True
        np.testing.assert_array_equal(mask, sample["mask"] & ~inside)  # erased = removed from mask
        np.testing.assert_array_equal(img[~inside], sample["image"][~inside])
    fracs = np.array(fracs)
    assert fracs.min() >= fraction[0] - tol and fracs.max() <= fraction[1] + tol
    assert fracs.max() - fracs.min() > 0.5 * (fraction[1] - fraction[0])  # spread over the range


def test_random_erase_fills_and_empty_mask(sample):
    _, _, box = aug.random_erase(sample["image"], np.zeros((H, W), bool), np.random.default_rng(0))
    assert box is None
    img, _, (x0, y0, x1, y1) = aug.random_erase(sample["image"], sample["mask"], np.random.default_rng(1),
                                                fill="colour")
    patch = img[y0:y1, x0:x1].reshape(-1, 3)
    assert (patch == patch[0]).all()
    img, _, (x0, y0, x1, y1) = aug.random_erase(sample["image"], sample["mask"], np.random.default_rng(1),
                                                fill="noise")
    assert len(np.unique(img[y0:y1, x0:x1, 1])) > 20


def test_photometric_never_changes_mask_or_pose(sample):
    for seed in range(5):
        out = aug.augment(sample, np.random.default_rng(seed), AugmentConfig(
            erase_prob=0.0, blur_prob=1.0, brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1),
            geometric_prob=0.0, jitter_prob=1.0)
        np.testing.assert_array_equal(out["mask"], sample["mask"])
        for key in ("K", "R", "t"):
            np.testing.assert_array_equal(out[key], sample[key])
        np.testing.assert_allclose(out["kpts_2d"], project(KPTS, K, sample["R"], sample["t"]))
        assert not np.array_equal(out["image"], sample["image"])


def test_color_jitter_identity_and_blur_against_filter(sample):
    rng = np.random.default_rng(0)
    same = aug.color_jitter(sample["image"], rng, 0.0, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(same, sample["image"])
    # Brightness only: a factor in [0.5, 1.5] applied to every pixel.
    bright = aug.color_jitter(sample["image"], np.random.default_rng(3), 0.5, 0.0, 0.0, 0.0)
    sel = (sample["image"] > 20) & (sample["image"] < 160)
    ratio = bright[sel].astype(float) / sample["image"][sel]
    assert 0.5 - 0.05 < ratio.min() and ratio.max() < 1.5 + 0.05 and np.ptp(ratio) < 0.1
    blurred = aug.gaussian_blur(sample["image"], 1.2)
    ref = cv2.GaussianBlur(sample["image"], (0, 0), 1.2)
    np.testing.assert_array_equal(blurred, ref)
    assert blurred[..., 2].std() < sample["image"][..., 2].std()


# ---------------------------------------------------------------------------------------------
# the pipeline
# ---------------------------------------------------------------------------------------------
def test_augment_deterministic_given_seed(sample):
    a = aug.augment(sample, np.random.default_rng(7), AugmentConfig(erase_prob=1.0))
    b = aug.augment(sample, np.random.default_rng(7), AugmentConfig(erase_prob=1.0))
    c = aug.augment(sample, np.random.default_rng(8), AugmentConfig(erase_prob=1.0))
    for key in ("image", "mask", "K", "R", "t", "kpts_2d"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["image"], c["image"])
    np.testing.assert_array_equal(sample["image"], make_sample()["image"])  # input untouched


def test_augment_consistent_and_erased(sample):
    for seed in range(4):
        out = aug.augment(sample, np.random.default_rng(seed), AugmentConfig(erase_prob=1.0, blur_prob=0.0),
                          jitter_prob=0.0, scale_mode="intrinsics")
        np.testing.assert_allclose(project(KPTS, out["K"], out["R"], out["t"]), out["kpts_2d"], atol=1e-9)
        rendered = render_box_mask(out["K"], out["R"], out["t"], (H, W))
        assert not (out["mask"] & ~rendered & ~boundary_band(rendered)).any()  # mask only shrinks
        assert out["mask"].sum() < 0.95 * rendered.sum()


def test_augment_falls_back_when_too_little_stays_visible(sample):
    # A mask covering the whole image loses pixels under any shift: with min_visible=1 every draw
    # is rejected and the geometric warp is skipped.
    full = {**sample, "mask": np.ones((H, W), bool)}
    out = aug.augment(full, np.random.default_rng(0), AugmentConfig(
        translate_frac=0.5, rotate_deg=(0.0, 0.0), scale_range=(1.0, 1.0), erase_prob=0.0, blur_prob=0.0),
        min_visible=1.0, jitter_prob=0.0)
    np.testing.assert_array_equal(out["image"], sample["image"])
    np.testing.assert_array_equal(out["t"], sample["t"])
    # With the default threshold every kept draw keeps at least half the expected pixels.
    for seed in range(5):
        out = aug.augment(sample, np.random.default_rng(seed), AugmentConfig(translate_frac=0.4, erase_prob=0.0))
        assert out["mask"].sum() >= 0.5 * 0.8**2 * sample["mask"].sum()


def test_augment_takes_the_config_and_defaults_to_its_defaults(sample):
    a = aug.augment(sample, np.random.default_rng(2))
    b = aug.augment(sample, np.random.default_rng(2), AugmentConfig())
    np.testing.assert_array_equal(a["image"], b["image"])
    with pytest.raises(ValueError, match="AugmentConfig"):
        aug.augment(sample, np.random.default_rng(2), {"erase_prob": 1.0})


def test_augment_follows_each_field_of_the_config(sample):
    """The config's fields reach the steps they name: erasing on/off, blur on/off, the pose update,
    and a zero-range geometric warp leaves the pose untouched (independently of how augment reads
    them: each case is checked against the step functions or the input)."""
    still = AugmentConfig(scale_range=(1.0, 1.0), translate_frac=0.0, rotate_deg=(0.0, 0.0), erase_prob=0.0,
                          blur_prob=0.0, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    out = aug.augment(sample, np.random.default_rng(3), still)
    np.testing.assert_array_equal(out["image"], sample["image"])
    np.testing.assert_allclose(out["R"], sample["R"], atol=1e-12)
    np.testing.assert_allclose(out["t"], sample["t"], atol=1e-9)
    erased = aug.augment(sample, np.random.default_rng(3), dataclasses.replace(still, erase_prob=1.0))
    assert erased["mask"].sum() < sample["mask"].sum()
    blurred = aug.augment(sample, np.random.default_rng(3), dataclasses.replace(still, blur_prob=1.0))
    assert blurred["image"][..., 2].std() < sample["image"][..., 2].std()
    exact = aug.augment(sample, np.random.default_rng(5), AugmentConfig(pose_update="exact"))
    pnp = aug.augment(sample, np.random.default_rng(5), AugmentConfig(pose_update="pnp"))
    assert not np.allclose(exact["R"], pnp["R"], atol=1e-9) or not np.allclose(exact["t"], pnp["t"], atol=1e-9)


# ---------------------------------------------------------------------------------------------
# crop and resize
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("out_hw, scale", [((96, 128), 0.37), ((64, 64), None), ((90, 120), 1.7)])
def test_crop_and_resize_consistent(sample, out_hw, scale):
    out = crop_and_resize(sample, out_hw, scale=scale)
    assert out["image"].shape == (*out_hw, 3) and out["mask"].shape == out_hw
    np.testing.assert_allclose(project(KPTS, out["K"], out["R"], out["t"]), out["kpts_2d"], atol=1e-9)
    np.testing.assert_array_equal(out["R"], sample["R"])
    rendered = render_box_mask(out["K"], out["R"], out["t"], out_hw)
    assert not ((rendered ^ out["mask"]) & ~boundary_band(rendered)).any()
    if scale is not None and scale > 1:  # blobs stay resolvable when enlarging: image agrees too
        pts = out["kpts_2d"][interior(out["kpts_2d"], out_hw, 9)]
        assert len(pts) >= 3
        err = np.linalg.norm(blob_centroids(out["image"], pts, radius=8) - pts, axis=1)
        assert err.max() < 0.5, err


def test_crop_and_resize_area_downscale_keeps_blob_positions():
    sample = make_sample(t=(0.0, 0.0, 350.0))  # larger object: blobs far apart
    out = crop_and_resize(sample, (120, 160), center=(160.0, 120.0), scale=0.5)
    # A pure 2x area downscale: K' = A K with A = [[0.5, 0, 0.5 * (0.5 - x0) - 0.5], ...].
    assert out["K"][0, 0] == pytest.approx(0.5 * K[0, 0])
    inside = interior(out["kpts_2d"], (120, 160), 4)
    big = sample.copy()
    big["image"] = cv2.GaussianBlur(sample["image"], (0, 0), 2.0)  # blobs wider than 2 px
    out = crop_and_resize(big, (120, 160), center=(160.0, 120.0), scale=0.5)
    err = np.linalg.norm(blob_centroids(out["image"], out["kpts_2d"][inside], radius=3)
                         - out["kpts_2d"][inside], axis=1)
    assert err.max() < 0.5, err


def test_crop_default_window_contains_object(sample):
    out = crop_and_resize(sample, (64, 64))
    assert out["mask"].sum() > 0.2 * 64 * 64 and not out["mask"][[0, -1]].any()
    no_kpts = {k: v for k, v in sample.items() if k != "kpts_3d"}
    out = crop_and_resize(no_kpts, (64, 64))
    assert "kpts_2d" not in out and out["mask"].any()


# ---------------------------------------------------------------------------------------------
# bad inputs
# ---------------------------------------------------------------------------------------------
def test_bad_inputs(sample):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="missing key.*kpts_3d"):
        aug.augment({k: v for k, v in sample.items() if k != "kpts_3d"}, rng)
    with pytest.raises(ValueError, match=r"image of shape \(H, W, 3\) uint8, got \(240, 320\)"):
        aug.augment({**sample, "image": sample["image"][..., 0]}, rng)
    with pytest.raises(ValueError, match="mask of shape"):
        aug.augment({**sample, "mask": sample["mask"][:10]}, rng)
    with pytest.raises(ValueError, match=r"expected t of shape \(3,\), got \(2,\)"):
        aug.warp_sample({**sample, "t": np.zeros(2)})
    with pytest.raises(ValueError, match=r"kpts_3d of shape \(n, 3\)"):
        aug.augment({**sample, "kpts_3d": np.zeros((9, 2))}, rng)
    with pytest.raises(ValueError, match="erase_aspect with lo <= hi, got"):
        aug.augment(sample, rng, erase_aspect=(3.0, 0.3))
    with pytest.raises(ValueError, match="scale_mode"):
        aug.augment(sample, rng, scale_mode="zoom")
    with pytest.raises(ValueError, match=r"erase_fraction inside \[0.0, 1.0\]"):
        aug.random_erase(sample["image"], sample["mask"], rng, fraction=(0.5, 1.5))
    with pytest.raises(ValueError, match="jitter_prob in"):
        aug.augment(sample, rng, jitter_prob=1.5)
    with pytest.raises(ValueError, match="min_visible in"):
        aug.augment(sample, rng, min_visible=2.0)
    with pytest.raises(ValueError, match="expected scale > 0"):
        aug.warp_sample(sample, scale=0.0)
    with pytest.raises(ValueError, match="max_tries >= 1"):
        aug.augment(sample, rng, max_tries=0)
    with pytest.raises(ValueError, match="hue in"):
        aug.color_jitter(sample["image"], rng, hue=0.7)
    with pytest.raises(ValueError, match="in front of the camera"):
        aug.warp_sample({**sample, "t": np.array([0.0, 0.0, -500.0])})
    with pytest.raises(ValueError, match="out_hw"):
        crop_and_resize(sample, (0, 64))
    with pytest.raises(ValueError, match="kpts_3d or a non-empty mask"):
        crop_and_resize({**{k: v for k, v in sample.items() if k != "kpts_3d"},
                             "mask": np.zeros((H, W), bool)}, (64, 64))
    with pytest.raises(ValueError, match="expected sample to be a dict"):
        aug.augment([1, 2], rng)
