"""Tests of sspe.viz.data (figures of the data chapter) on the tiny BOP fixture of tests/conftest.py."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from sspe.data.bop import BopDataset  # noqa: E402
from sspe.viz import data as vd  # noqa: E402
from tests.conftest import TINY_H, TINY_W  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def ds(tiny_bop_root):
    return BopDataset(tiny_bop_root, "test", cache_keypoints=False)


# ----------------------------------------------------------------------------- bop_tree


def test_bop_tree_lists_the_layout(tiny_bop_root):
    text = vd.bop_tree(tiny_bop_root, max_scenes=1, max_files=1)
    lines = text.splitlines()
    assert lines[0] == "tiny/"
    for entry in ("models/", "test/", "000001/", "scene_gt.json", "scene_camera.json", "scene_gt_info.json",
                  "camera.json", "test_targets_bop19.json"):
        assert any(line.endswith(entry) for line in lines), entry
    assert any("rgb/  (2 files: 000000.jpg, ...)" in line for line in lines)
    assert any("... 1 more scene folders" in line for line in lines)  # scene 2 is counted, not shown
    assert not any(line.endswith("000002/") for line in lines)
    assert any("... 2 more files" in line for line in lines)  # models/: 3 files, 1 shown


def test_bop_tree_shows_every_scene_when_asked(tiny_bop_root):
    text = vd.bop_tree(tiny_bop_root, max_scenes=5, max_files=5)
    assert "000002/" in text and "more scene folders" not in text
    assert "mask_visib/  (3 files: 000002_000000.png, 000002_000001.png, 000007_000000.png, ...)" not in text
    assert "mask_visib/  (5 files:" in text  # scene 2: 2 + 3 instances


def test_bop_tree_hides_the_keypoint_cache(tiny_bop_copy):
    BopDataset(tiny_bop_copy, "test").keypoints(1)  # writes models/keypoints_obj_000001.json
    assert (tiny_bop_copy / "models" / "keypoints_obj_000001.json").is_file()
    assert "keypoints_obj" not in vd.bop_tree(tiny_bop_copy, max_files=9)
    assert "keypoints_obj_000001.json" in vd.bop_tree(tiny_bop_copy, max_files=9, hide=())


def test_bop_tree_bad_input(tiny_bop_root, tmp_path):
    with pytest.raises(FileNotFoundError, match="not a folder"):
        vd.bop_tree(tmp_path / "missing")
    with pytest.raises(ValueError, match="max_files"):
        vd.bop_tree(tiny_bop_root, max_files=0)
    with pytest.raises(ValueError, match="max_scenes"):
        vd.bop_tree(tiny_bop_root, max_scenes=True)


# ----------------------------------------------------------------------------- orbit_pose and renders


@pytest.mark.parametrize("elevation, azimuth", [(30.0, -60.0), (-45.0, 200.0), (0.0, 0.0), (80.0, 10.0)])
def test_orbit_pose_looks_at_the_origin_from_the_sphere(elevation, azimuth):
    d = 500.0
    R, t = vd.orbit_pose(elevation, azimuth, d)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(t, [0.0, 0.0, d], atol=1e-9)
    e, a = np.radians(elevation), np.radians(azimuth)
    expected = d * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    np.testing.assert_allclose(-R.T @ t, expected, atol=1e-9)  # camera centre in the model frame
    up = R @ np.array([0.0, 0.0, 10.0]) + t  # a point above the origin ...
    assert up[1] < 0  # ... is imaged above the principal point (image y points down)
    assert abs(up[0]) < 1e-9  # ... and straight above it


def test_orbit_pose_bad_input():
    with pytest.raises(ValueError, match="elevation_deg"):
        vd.orbit_pose(90.0, 0.0, 100.0)
    with pytest.raises(ValueError, match="distance_mm"):
        vd.orbit_pose(10.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="parallel"):
        vd.orbit_pose(0.0, 0.0, 100.0, up=(1.0, 0.0, 0.0))


def test_render_models_centres_each_object(ds):
    size = 48
    renders = vd.render_models(ds, size=size, fill=0.8)
    assert sorted(renders) == [1, 5]
    for image in renders.values():
        assert image.shape == (size, size, 3) and image.dtype == np.uint8
        obj = np.any(image != 255, axis=-1)
        assert not obj[0].any() and not obj[-1].any() and not obj[:, 0].any() and not obj[:, -1].any()
        ys, xs = np.nonzero(obj)
        assert abs(xs.mean() - (size - 1) / 2) < size / 8 and abs(ys.mean() - (size - 1) / 2) < size / 8
        # The diameter spans at most `fill` of the side: no silhouette is wider than that.
        assert xs.max() - xs.min() + 1 <= 0.8 * size + 1


def test_render_models_bad_input(ds):
    with pytest.raises(ValueError, match="size"):
        vd.render_models(ds, size=4)
    with pytest.raises(ValueError, match="fill"):
        vd.render_models(ds, fill=0.0)
    with pytest.raises(ValueError, match="background"):
        vd.render_models(ds, background=(1, 2))


# ----------------------------------------------------------------------------- images and masks


def test_plot_image_grid(ds):
    images = [ds[i]["image"] for i in range(3)]
    fig = vd.plot_image_grid(images, titles=["a", "b", "c"], ncols=2)
    assert isinstance(fig, Figure)
    shown = [ax for ax in fig.axes if ax.images]
    assert len(shown) == 3 and [ax.get_title() for ax in shown] == ["a", "b", "c"]
    from sspe.viz.style import WIDTH_IN
    assert fig.get_figwidth() == pytest.approx(WIDTH_IN)  # the grid fills the book's column
    assert vd.plot_image_grid(images, ncols=3, size=1.0).get_figwidth() == pytest.approx(3.0)
    with pytest.raises(ValueError, match="size > 0"):
        vd.plot_image_grid(images, size=0)
    with pytest.raises(ValueError, match="titles"):
        vd.plot_image_grid(images, titles=["a"])
    with pytest.raises(ValueError, match="images\\[1\\]"):
        vd.plot_image_grid([images[0], np.zeros((4, 4))])
    with pytest.raises(ValueError, match="at least one image"):
        vd.plot_image_grid([])


def test_overlay_masks_blends_only_inside():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(6, 7, 3)).astype(np.uint8)
    mask = np.zeros((6, 7), bool)
    mask[2:4, 3:6] = True
    out = vd.overlay_masks(image, [mask], colors=[(1.0, 0.0, 0.5)], alpha=0.25)
    np.testing.assert_array_equal(out[~mask], image[~mask])
    for y, x in zip(*np.nonzero(mask)):  # one pixel at a time, by the formula
        expected = [round(0.75 * float(image[y, x, c]) + 0.25 * 255.0 * col) for c, col in enumerate((1.0, 0.0, 0.5))]
        np.testing.assert_array_equal(out[y, x], expected)
    with pytest.raises(ValueError, match="masks\\[0\\]"):
        vd.overlay_masks(image, [mask[:3]])
    with pytest.raises(ValueError, match="colors"):
        vd.overlay_masks(image, [mask], colors=[])
    with pytest.raises(ValueError, match="alpha"):
        vd.overlay_masks(image, [mask], alpha=2.0)


def test_plot_masks_and_image_instances(ds):
    first = vd.image_instances(ds, 2)
    assert [(s["im_id"], s["gt_id"]) for s in first] == [(2, 0), (2, 1)]
    samples = vd.image_instances(ds, 2, 7)
    assert [s["gt_id"] for s in samples] == [0, 1, 2]
    ax = vd.plot_masks(samples[0]["image"], [s["mask"] for s in samples], labels=["a", "b", "c"], title="t")
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["a", "b", "c"]
    assert ax.get_title() == "t"
    with pytest.raises(ValueError, match="labels"):
        vd.plot_masks(samples[0]["image"], [s["mask"] for s in samples], labels=["a"])
    with pytest.raises(ValueError, match="scene 2 image 5"):
        vd.image_instances(ds, 2, 5)
    with pytest.raises(ValueError, match="scene 3"):
        vd.image_instances(ds, 3)


def test_plot_visib_hist_counts_every_finite_value():
    values = [0.0, 0.05, 0.5, 0.99, 1.0, float("nan")]
    ax = vd.plot_visib_hist(values, bins=10, threshold=0.1)
    heights = [p.get_height() for p in ax.patches]
    assert len(heights) == 10 and sum(heights) == 5
    assert heights[0] == 2 and heights[5] == 1 and heights[9] == 2
    assert any(line.get_xdata()[0] == 0.1 for line in ax.lines)
    with pytest.raises(ValueError, match="\\[0, 1\\]"):
        vd.plot_visib_hist([0.5, 1.5])
    with pytest.raises(ValueError, match="finite"):
        vd.plot_visib_hist([float("nan")])
    with pytest.raises(ValueError, match="bins"):
        vd.plot_visib_hist([0.5], bins=0)


# ----------------------------------------------------------------------------- keypoints


def test_plot_keypoints_3d(ds):
    points, kpts = ds.model_points(1), ds.keypoints(1)
    ax = vd.plot_keypoints_3d(points, kpts, max_points=5, title="ape")
    assert ax.name == "3d" and ax.get_title() == "ape"
    offsets = [c._offsets3d for c in ax.collections]
    assert len(offsets[0][0]) == 5  # vertices, subsampled
    np.testing.assert_allclose(np.array([np.asarray(o) for o in offsets[1]]).T, kpts[1:])
    np.testing.assert_allclose(np.array([np.asarray(o) for o in offsets[2]]).T, kpts[:1])
    _, flat = plt.subplots()
    with pytest.raises(ValueError, match="3D axes"):
        vd.plot_keypoints_3d(points, kpts, ax=flat)
    with pytest.raises(ValueError, match="keypoints"):
        vd.plot_keypoints_3d(points, kpts[:, :2])


def test_plot_keypoints_2d(ds):
    s = ds[0]
    kpts = np.array([[40.0, 30.0], [10.0, 12.0], [70.0, 50.0], [np.nan, np.nan]])
    ax = vd.plot_keypoints_2d(s["image"], kpts, mask=s["mask"], zoom=1.0)
    np.testing.assert_allclose(ax.collections[0].get_offsets(), kpts[1:3])
    np.testing.assert_allclose(ax.collections[1].get_offsets(), kpts[:1])
    # zoom 1: a square view on the keypoints' box (60 x 38 px about (40, 31))
    assert ax.get_xlim() == pytest.approx((10.0, 70.0)) and ax.get_ylim() == pytest.approx((61.0, 1.0))
    ax = vd.plot_keypoints_2d(s["image"], kpts)
    assert ax.get_xlim() == pytest.approx((-0.5, TINY_W - 0.5))
    with pytest.raises(ValueError, match="kpts_2d"):
        vd.plot_keypoints_2d(s["image"], kpts[:, :1])
    with pytest.raises(ValueError, match="zoom"):
        vd.plot_keypoints_2d(s["image"], kpts, zoom=0.5)
    with pytest.raises(ValueError, match="mask"):
        vd.plot_keypoints_2d(s["image"], kpts, mask=np.zeros((TINY_H, TINY_W + 1), bool))
