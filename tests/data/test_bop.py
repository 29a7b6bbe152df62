"""Tests of sspe.data.bop.BopDataset on the tiny BOP folder of tests/conftest.py."""

from __future__ import annotations

import json
import math
import pickle
import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

import sspe.geometry
from sspe.data import bop, bop_files, linemod
from sspe.data.bop import BopDataset
from sspe.errors import UserError
from tests.conftest import TINY_BOX_EXTENTS, TINY_DEPTH_SCALE, TINY_H, TINY_K, TINY_W


def _scene_json(root, scene_id, name):
    return json.loads((root / "test" / f"{scene_id:06d}" / f"{name}.json").read_text())


# ---------------------------------------------------------------------------------------------- index
@pytest.mark.parametrize(
    "kwargs, expected",
    [
        ({}, 7),
        ({"obj_id": 1}, 5),
        ({"obj_id": "ape"}, 5),
        ({"obj_id": "1"}, 5),
        ({"obj_id": 5}, 2),
        ({"obj_id": "can"}, 2),
        ({"scene_ids": [2]}, 5),
        ({"scene_ids": [1], "obj_id": 1}, 2),
    ],
)
def test_length_with_and_without_filters(tiny_bop_root, kwargs, expected):
    assert len(BopDataset(tiny_bop_root, "test", **kwargs)) == expected


def test_index_counts_instances_like_a_plain_loop_over_scene_gt(tiny_bop_root):
    expected = []
    for scene_id in (1, 2):
        for key, instances in _scene_json(tiny_bop_root, scene_id, "scene_gt").items():
            expected += [(scene_id, int(key), g, inst["obj_id"]) for g, inst in enumerate(instances)]
    ds = BopDataset(tiny_bop_root, "test")
    assert sorted((s.scene_id, s.im_id, s.gt_id, s.obj_id) for s in ds.samples) == sorted(expected)
    assert ds.obj_ids == (1, 5)
    assert BopDataset(tiny_bop_root, "test", obj_id=5).obj_ids == (5,)
    assert BopDataset(tiny_bop_root, "test", obj_id=5).annotated_obj_ids == (1, 5)


def test_sample_fields_dtypes_and_shapes(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    for i in range(len(ds)):
        s = ds[i]
        assert s["image"].shape == (TINY_H, TINY_W, 3) and s["image"].dtype == np.uint8
        assert s["mask"].shape == (TINY_H, TINY_W) and s["mask"].dtype == bool
        for key, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
            assert s[key].shape == shape and s[key].dtype == np.float64
        for key in ("obj_id", "scene_id", "im_id", "gt_id"):
            assert type(s[key]) is int
        assert isinstance(s["visib_fract"], float)
        assert "depth" not in s
        np.testing.assert_allclose(s["K"], TINY_K)
        np.testing.assert_allclose(s["R"] @ s["R"].T, np.eye(3), atol=1e-12)


def test_poses_match_the_json(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    for i in range(len(ds)):
        s = ds[i]
        inst = _scene_json(tiny_bop_root, s["scene_id"], "scene_gt")[str(s["im_id"])][s["gt_id"]]
        assert inst["obj_id"] == s["obj_id"]
        for r in range(3):  # row-major: row r holds values 3r .. 3r + 2
            np.testing.assert_array_equal(s["R"][r], inst["cam_R_m2c"][3 * r:3 * r + 3])
        np.testing.assert_array_equal(s["t"], inst["cam_t_m2c"])


def test_mask_and_visib_fract_match_files(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    for i in range(len(ds)):
        s = ds[i]
        scene_dir = tiny_bop_root / "test" / f"{s['scene_id']:06d}"
        path = scene_dir / "mask_visib" / f"{s['im_id']:06d}_{s['gt_id']:06d}.png"
        np.testing.assert_array_equal(s["mask"], np.array(Image.open(path)) == 255)
        info = _scene_json(tiny_bop_root, s["scene_id"], "scene_gt_info")[str(s["im_id"])][s["gt_id"]]
        assert s["mask"].sum() == info["px_count_visib"]
        assert s["visib_fract"] == info["visib_fract"]


def test_png_and_jpg_images_are_read(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    by_scene = {}
    for i, rec in enumerate(ds.samples):
        by_scene.setdefault(rec.scene_id, i)
    assert ds.image_path(1, 0).suffix == ".jpg" and ds.image_path(2, 2).suffix == ".png"
    png = ds[by_scene[2]]  # lossless: object pixels hold the object's colour exactly
    colour = [200, 40, 40] if png["obj_id"] == 1 else [40, 190, 60]
    assert (png["image"][png["mask"]] == np.array(colour)).all()
    jpg = ds[by_scene[1]]  # lossy: the red box is still red on average
    mean = jpg["image"][jpg["mask"]].mean(axis=0)
    assert mean[0] > 150 and mean[1] < 90


def test_gray_fallback(tiny_bop_copy):
    scene_dir = tiny_bop_copy / "test" / "000002"
    (scene_dir / "gray").mkdir()
    for path in sorted((scene_dir / "rgb").iterdir()):
        Image.open(path).convert("L").save(scene_dir / "gray" / path.name)
        path.unlink()
    s = BopDataset(tiny_bop_copy, "test", scene_ids=[2])[0]
    assert s["image"].shape == (TINY_H, TINY_W, 3) and s["image"].dtype == np.uint8
    assert (s["image"][..., 0] == s["image"][..., 2]).all() and s["image"][s["mask"]].min() > 0


def test_multi_object_image_gives_one_sample_per_instance(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test", scene_ids=[2])
    idx = [i for i, s in enumerate(ds.samples) if s.im_id == 7]
    items = [ds[i] for i in idx]
    assert [(s["gt_id"], s["obj_id"]) for s in items] == [(0, 5), (1, 1), (2, 1)]
    assert all(np.array_equal(items[0]["image"], s["image"]) for s in items)
    assert not (items[0]["mask"] & items[1]["mask"]).any()  # visible parts never overlap
    assert items[2]["mask"].sum() == 0 and items[2]["visib_fract"] == 0.0  # hidden, still listed
    assert 0.0 < items[1]["visib_fract"] < 1.0
    only_ape = BopDataset(tiny_bop_root, "test", obj_id=1, scene_ids=[2])
    assert [(s.im_id, s.gt_id) for s in only_ape.samples] == [(2, 0), (7, 1), (7, 2)]


@pytest.mark.parametrize("threshold, expected", [(0.0, 5), (0.1, 4), (0.7, 3), (1.0, 3)])
def test_min_visib_fract(tiny_bop_root, threshold, expected):
    ds = BopDataset(tiny_bop_root, "test", obj_id=1, min_visib_fract=threshold)
    assert len(ds) == expected
    assert all(s.visib_fract >= threshold for s in ds.samples)


def test_targets_restrict_to_listed_instances(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test", targets=tiny_bop_root / "test_targets_bop19.json")
    assert [(s.scene_id, s.im_id, s.obj_id) for s in ds.samples] == [(1, 0, 1), (2, 7, 5)]


def test_depth_is_scaled_to_mm(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test", scene_ids=[1], load_depth=True)
    s = ds[0]
    assert s["depth"].dtype == np.float32 and s["depth"].shape == (TINY_H, TINY_W)
    raw = np.array(Image.open(tiny_bop_root / "test" / "000001" / "depth" / "000000.png"))
    np.testing.assert_allclose(s["depth"], raw * TINY_DEPTH_SCALE, rtol=1e-6)
    np.testing.assert_allclose(s["depth"][s["mask"]], s["t"][2], atol=TINY_DEPTH_SCALE)


def test_visib_fract_without_scene_gt_info(tiny_bop_copy):
    info = {sid: _scene_json(tiny_bop_copy, sid, "scene_gt_info") for sid in (1, 2)}
    for sid in (1, 2):
        (tiny_bop_copy / "test" / f"{sid:06d}" / "scene_gt_info.json").unlink()
    ds = BopDataset(tiny_bop_copy, "test")
    assert all(math.isnan(s.visib_fract) for s in ds.samples)  # the index reads no image
    for i in range(len(ds)):
        s = ds[i]  # computed from mask_visib / mask
        expected = info[s["scene_id"]][str(s["im_id"])][s["gt_id"]]["visib_fract"]
        assert s["visib_fract"] == pytest.approx(expected)
    assert len(BopDataset(tiny_bop_copy, "test", obj_id=1, min_visib_fract=0.1)) == 4  # from masks
    for sid in (1, 2):
        shutil.rmtree(tiny_bop_copy / "test" / f"{sid:06d}" / "mask")
    assert math.isnan(BopDataset(tiny_bop_copy, "test")[0]["visib_fract"])
    with pytest.raises(ValueError, match="min_visib_fract=0.1 needs visib_fract.*scene_gt_info.json"):
        BopDataset(tiny_bop_copy, "test", min_visib_fract=0.1)


def test_pickle_and_dataloader_workers(tiny_bop_root):
    torch = pytest.importorskip("torch")
    ds = BopDataset(tiny_bop_root, "test", obj_id=1)
    ds.model_points(1)
    clone = pickle.loads(pickle.dumps(ds))
    assert len(clone) == len(ds) and clone._meshes == {}
    np.testing.assert_array_equal(clone[3]["mask"], ds[3]["mask"])
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=1)
    got = [(int(s["scene_id"]), int(s["im_id"]), int(s["gt_id"])) for s in loader]
    assert got == [(s.scene_id, s.im_id, s.gt_id) for s in ds.samples]


def test_negative_index_and_index_error(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    assert ds[-1]["gt_id"] == ds.samples[-1].gt_id
    with pytest.raises(IndexError, match="index 7 out of range for a dataset of 7 samples"):
        ds[7]


# ---------------------------------------------------------------------------------------------- models
def test_model_points_and_mesh(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    for oid, extents in TINY_BOX_EXTENTS.items():
        pts = ds.model_points(oid)
        assert pts.shape == (8, 3) and pts.dtype == np.float64
        np.testing.assert_allclose(pts.max(axis=0) - pts.min(axis=0), extents)
        assert ds.model_points(oid) is pts  # cached
        assert ds.model_mesh(oid).faces.shape == (12, 3)
    assert ds.model_points("ape") is ds.model_points(1)
    with pytest.raises(ValueError, match="read-only"):
        ds.model_points(1)[0, 0] = 1.0  # the shared cache cannot be corrupted by a caller


def test_diameter_sources(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    for oid, extents in TINY_BOX_EXTENTS.items():
        pts = ds.model_points(oid)  # independent: max pairwise vertex distance
        brute = max(np.linalg.norm(a - b) for a in pts for b in pts)
        assert ds.diameter(oid) == pytest.approx(brute)
    assert ds.diameter(1, source="bop") == pytest.approx(102.099)
    assert ds.diameter("ape", source="pvnet") == pytest.approx(97.4298)
    assert ds.diameter(5, source="pvnet") == pytest.approx(linemod.DIAMETERS_PVNET_CM[5] * 10)
    with pytest.raises(ValueError, match="source: expected one of .*'pvnet'.*got 'cm'"):
        ds.diameter(1, source="cm")


def test_symmetric_rule(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    assert ds.is_symmetric(5) and not ds.is_symmetric(1)  # from models_info symmetries_discrete
    lineage = BopDataset(tiny_bop_root, "test", symmetric_ids=linemod.SYMMETRIC_OBJECT_IDS)
    assert not lineage.is_symmetric(5) and not lineage.is_symmetric("ape")
    assert BopDataset(tiny_bop_root, "test", symmetric_ids=[1]).is_symmetric("ape")


class _Counter:
    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.fn(*args, **kwargs)


def test_keypoints_values_and_caches(tiny_bop_copy, monkeypatch):
    counter = _Counter(sspe.geometry.select_keypoints)
    monkeypatch.setattr(sspe.geometry, "select_keypoints", counter)
    ds = BopDataset(tiny_bop_copy, "test")
    kpts = ds.keypoints(1)
    assert kpts.shape == (9, 3) and kpts.dtype == np.float64
    np.testing.assert_allclose(kpts[0], 0.0, atol=1e-12)  # bbox centre of a centred box
    corners = {tuple(np.round(p, 6)) for p in ds.model_points(1)}
    assert {tuple(np.round(p, 6)) for p in kpts[1:]} == corners  # 8 FPS points of 8 vertices
    kpts[0] = 99.0  # the caller's copy, not the cache
    np.testing.assert_array_equal(ds.keypoints("ape")[0], 0.0)
    assert counter.calls == 1  # in-memory cache
    cache = tiny_bop_copy / "models" / "keypoints_obj_000001.json"
    record = json.loads(cache.read_text())
    np.testing.assert_allclose(record["keypoints_mm"], ds.keypoints(1))
    np.testing.assert_allclose(BopDataset(tiny_bop_copy, "test").keypoints(1), ds.keypoints(1))
    assert counter.calls == 1  # on-disk cache
    assert not list((tiny_bop_copy / "models").glob(".*.tmp"))  # atomic write left no temp file
    assert BopDataset(tiny_bop_copy, "test").keypoints(1, n=4).shape == (4, 3)
    assert counter.calls == 2  # other n: recomputed


def test_keypoint_cache_invalidated_by_an_edited_model(tiny_bop_copy, monkeypatch):
    BopDataset(tiny_bop_copy, "test").keypoints(1)
    import trimesh

    trimesh.creation.box(extents=(10.0, 20.0, 30.0)).export(tiny_bop_copy / "models" / "obj_000001.ply")
    kpts = BopDataset(tiny_bop_copy, "test").keypoints(1)
    np.testing.assert_allclose(np.abs(kpts[1:]).max(axis=0), [5.0, 10.0, 15.0])


@pytest.mark.parametrize("how", ["cache_keypoints=False", "read-only models/"])
def test_keypoints_without_disk_cache(tiny_bop_copy, monkeypatch, how):
    if how == "read-only models/":
        monkeypatch.setattr(bop.os, "access", lambda path, mode: False)
        ds = BopDataset(tiny_bop_copy, "test")
    else:
        ds = BopDataset(tiny_bop_copy, "test", cache_keypoints=False)
    assert ds.keypoints(5).shape == (9, 3)
    assert not (tiny_bop_copy / "models" / "keypoints_obj_000005.json").exists()


# ---------------------------------------------------------------------------------------------- bad input
def test_missing_root_says_how_to_get_data(tmp_path):
    with pytest.raises(FileNotFoundError) as err:
        BopDataset(tmp_path / "nowhere", "test")
    msg = str(err.value)
    assert str(tmp_path / "nowhere") in msg
    assert "python data_scripts/download_bop.py lm --out data/" in msg
    assert "python data_scripts/make_synthetic.py --preset cpu --out data/synth/cpu" in msg


def test_missing_split_lists_splits(tiny_bop_root):
    with pytest.raises(FileNotFoundError, match=r"split 'train_pbr' not found .*splits present: \['test'\]"):
        BopDataset(tiny_bop_root, "train_pbr")


def test_unknown_scene(tiny_bop_root):
    with pytest.raises(ValueError, match=r"scene_ids: scenes \[3\] not in .*present: \[1, 2\]"):
        BopDataset(tiny_bop_root, "test", scene_ids=[2, 3])


@pytest.mark.parametrize("obj", [3, "duck", "17", "teapot"])
def test_unknown_object_lists_objects_present(tiny_bop_root, obj):
    with pytest.raises(ValueError, match=r"1 \(ape\), 5 \(can\)"):
        BopDataset(tiny_bop_root, "test", obj_id=obj)


def test_object_absent_from_the_selected_scenes(tiny_bop_root):
    with pytest.raises(ValueError, match=r"object 5 is not annotated in scenes \[1\] of .*: 1 \(ape\)$"):
        BopDataset(tiny_bop_root, "test", obj_id=5, scene_ids=[1])


def test_unknown_object_in_model_queries(tiny_bop_root):
    ds = BopDataset(tiny_bop_root, "test")
    with pytest.raises(FileNotFoundError, match=r"obj_000009.ply.*1 \(ape\), 5 \(can\)"):
        ds.model_points(9)
    with pytest.raises(ValueError, match=r"object 9 not in .*models_info.json.*\[1, 5\]"):
        ds.diameter(9)


def _edit_scene_gt(root, edit):
    path = root / "test" / "000002" / "scene_gt.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda d: d["7"][1].pop("cam_R_m2c"),
         r"000002/scene_gt.json: image '7' instance 1: missing key 'cam_R_m2c'"),
        (lambda d: d["2"][0].pop("obj_id"), r"scene_gt.json: image '2' instance 0: missing key 'obj_id'"),
        (lambda d: d["7"][0].update(cam_t_m2c=[1.0, 2.0]),
         r"scene_gt.json: image '7' instance 0: key 'cam_t_m2c' expected 3"),
        (lambda d: d["7"][0].update(cam_R_m2c=[1.0] * 6),
         r"key 'cam_R_m2c' expected 9 numbers, got 6"),
        (lambda d: d["7"][0].update(cam_R_m2c=["a"] * 9), r"key 'cam_R_m2c' must hold finite numbers, got \['a'"),
        (lambda d: d.update(x=[]), r"scene_gt.json: key 'x' is not an integer id"),
        (lambda d: d["2"][1].update(obj_id=True), r"image '2' instance 1: key 'obj_id' must hold finite numbers"),
        (lambda d: d["2"][1].update(cam_t_m2c=[1.0, float("inf"), 3.0]), r"key 'cam_t_m2c' must hold finite"),
    ],
)
def test_malformed_scene_gt(tiny_bop_copy, edit, pattern):
    _edit_scene_gt(tiny_bop_copy, edit)
    with pytest.raises(ValueError, match=pattern):
        BopDataset(tiny_bop_copy, "test")


def test_scene_gt_bad_json(tiny_bop_copy):
    path = tiny_bop_copy / "test" / "000001" / "scene_gt.json"
    path.write_text(path.read_text()[:-10])
    with pytest.raises(ValueError, match=r"000001/scene_gt.json: not valid JSON"):
        BopDataset(tiny_bop_copy, "test")


def test_missing_camera_entry_and_file(tiny_bop_copy):
    path = tiny_bop_copy / "test" / "000001" / "scene_camera.json"
    cams = json.loads(path.read_text())
    del cams["1"]
    path.write_text(json.dumps(cams))
    with pytest.raises(ValueError, match=r"scene_camera.json: missing image '1'"):
        BopDataset(tiny_bop_copy, "test")
    path.unlink()
    with pytest.raises(FileNotFoundError, match=r"missing BOP file .*000001/scene_camera.json"):
        BopDataset(tiny_bop_copy, "test")


def test_bad_min_visib_fract(tiny_bop_root):
    with pytest.raises(ValueError, match=r"min_visib_fract: expected a value in \[0, 1\], got 1.5"):
        BopDataset(tiny_bop_root, "test", min_visib_fract=1.5)


def test_missing_image_names_the_folder(tiny_bop_copy):
    (tiny_bop_copy / "test" / "000001" / "rgb" / "000000.jpg").unlink()
    ds = BopDataset(tiny_bop_copy, "test", scene_ids=[1])
    with pytest.raises(FileNotFoundError, match=r"no image 000000.png\|jpg in .*000001/rgb"):
        ds[0]


@pytest.mark.parametrize("n", [0, -3, 2.5, True])
def test_bad_number_of_keypoints(tiny_bop_root, n):
    with pytest.raises(ValueError, match=f"n: expected a positive number of keypoints, got {n!r}"):
        BopDataset(tiny_bop_root, "test", cache_keypoints=False).keypoints(1, n=n)


@pytest.mark.parametrize(
    "content, pattern",
    [
        ('{"scene_id": 1}', "expected a list of targets, got dict"),
        ('[{"scene_id": 1, "im_id": 0}]', "target 0: missing key 'obj_id'"),
    ],
)
def test_malformed_targets(tiny_bop_root, tmp_path, content, pattern):
    path = tmp_path / "targets.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=pattern):
        BopDataset(tiny_bop_root, "test", targets=path)


# ---------------------------------------------------------------------------------------------- damaged files
@pytest.mark.parametrize("damage", ["empty", "truncated", "not an image"])
def test_a_damaged_image_is_a_value_error_naming_it(tiny_bop_copy, damage):
    """Issue 13, items 3 and 5: PIL's OSError ("image file is truncated", "cannot identify image
    file") becomes a ValueError that names the file (exit 2 on the command lines)."""
    ds = BopDataset(tiny_bop_copy, "test", obj_id=1)
    path = ds.image_path(2, 2)  # a png
    data = path.read_bytes()
    path.write_bytes({"empty": b"", "truncated": data[: len(data) // 2], "not an image": b"<html>"}[damage])
    index = next(i for i, s in enumerate(ds.samples) if (s.scene_id, s.im_id) == (2, 2))
    with pytest.raises(ValueError, match=f"{path}: not a readable image .*--verify"):
        ds[index]
    mask = tiny_bop_copy / "test" / "000001" / "mask_visib" / "000000_000000.png"
    mask.write_bytes(b"")
    with pytest.raises(ValueError, match=f"{mask}: not a readable image"):
        ds[0]


def test_a_truncated_model_is_a_value_error_naming_it(tiny_bop_copy):
    ply = tiny_bop_copy / "models" / "obj_000005.ply"
    ply.write_bytes(ply.read_bytes()[:300])
    ds = BopDataset(tiny_bop_copy, "test")
    with pytest.raises(ValueError, match=f"{ply}: not a readable model"):
        ds.model_points(5)
    ply.write_bytes(b"")
    with pytest.raises(ValueError, match=f"{ply}: not a readable model"):
        BopDataset(tiny_bop_copy, "test").keypoints(5)


def test_digests_follow_annotations_and_models(tiny_bop_copy):
    ds = BopDataset(tiny_bop_copy, "test", obj_id=1)
    digest, model = ds.annotation_digest(), ds.model_sha256(1)
    copy = shutil.copytree(tiny_bop_copy, tiny_bop_copy.parent / "elsewhere")
    assert BopDataset(copy, "test", obj_id=1).annotation_digest() == digest  # the path does not count
    gt = tiny_bop_copy / "test" / "000001" / "scene_gt.json"
    gt.write_text(gt.read_text().replace("400.0", "401.0"))
    assert BopDataset(tiny_bop_copy, "test", obj_id=1).annotation_digest() != digest
    ply = copy / "models" / "obj_000001.ply"
    ply.write_bytes(ply.read_bytes() + b"\n")
    assert BopDataset(copy, "test", obj_id=1).annotation_digest() != digest
    assert BopDataset(copy, "test", obj_id=1).model_sha256(1) != model


# ------------------------------------------------------------------ inputs checked where they are read
def _edit(root, scene_id, name, edit):
    path = root / "test" / f"{scene_id:06d}" / f"{name}.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


def _scaled(entry, key, factor):
    entry[key] = [factor * v for v in entry[key]]


@pytest.mark.parametrize(
    "name, edit, pattern",
    [  # issue 26: a pose that is not a rotation, a camera that is not invertible, were read silently
        ("scene_gt", lambda d: _scaled(d["7"][1], "cam_R_m2c", 2.0),
         r"scene_gt.json: image '7' instance 1: key 'cam_R_m2c': not a rotation .*to 0.001.*det R = 8"),
        ("scene_gt", lambda d: _scaled(d["2"][0], "cam_R_m2c", -1.0),  # orthonormal, det -1: a reflection
         r"scene_gt.json: image '2' instance 0: key 'cam_R_m2c': not a rotation .*, det R = -1\)"),
        ("scene_camera", lambda d: d["7"].update(cam_K=[0.0] * 8 + [1.0]),
         r"scene_camera.json: image '7': key 'cam_K': not a camera matrix .*positive focal lengths, so invertible"),
        ("scene_camera", lambda d: d["2"].update(cam_K=[100.0, 0, 40, 0, -100.0, 30, 0, 0, 1]),
         r"scene_camera.json: image '2': key 'cam_K': not a camera matrix"),
        ("scene_camera", lambda d: d["2"].update(cam_K=[100.0, 0, 40, 0, 100.0, 30, 0, 1, 1]),
         r"scene_camera.json: image '2': key 'cam_K': not a camera matrix"),
        ("scene_camera", lambda d: d["7"].update(depth_scale=0.0),
         r"scene_camera.json: image '7': key 'depth_scale': expected a positive number, got 0.0"),
        ("scene_gt_info", lambda d: d["7"][2].update(visib_fract=1.5),
         r"scene_gt_info.json: image '7' instance 2: key 'visib_fract': expected a fraction in \[0, 1\], got 1.5"),
    ],
)
def test_poses_cameras_and_fractions_are_checked_naming_the_file(tiny_bop_copy, name, edit, pattern):
    path = _edit(tiny_bop_copy, 2, name, edit)
    with pytest.raises(UserError, match=pattern) as err:
        BopDataset(tiny_bop_copy, "test")
    assert str(err.value).startswith(str(path))
    BopDataset(tiny_bop_copy, "test", scene_ids=[1])  # only what is read is checked


def test_a_rotation_written_with_four_decimals_is_one():
    """The tolerance is stated (ROTATION_TOLERANCE) and independent of how a rotation was made: a
    Rodrigues rotation rounded to 4 decimals passes, one perturbed by 10 times the tolerance does not."""
    rng = np.random.default_rng(0)
    R = np.stack([cv2.Rodrigues(rng.normal(size=3))[0] for _ in range(50)])  # (50, 3, 3)
    assert bop_files.rotation_defects(np.round(R, 4)) == {}
    bent = R.copy()
    bent[7, 0, 1] += 10 * bop_files.ROTATION_TOLERANCE
    assert list(bop_files.rotation_defects(bent)) == [7]
    K = np.stack([TINY_K, TINY_K, TINY_K * 0, TINY_K])
    K[3, 0, 1] = 0.5  # a skew is a camera
    assert list(bop_files.camera_defects(K)) == [2]


@pytest.mark.parametrize("diameter", [-5.0, 0.0])
def test_a_diameter_that_is_not_positive_names_the_file_and_object(tiny_bop_copy, diameter):
    path = tiny_bop_copy / "models" / "models_info.json"
    info = json.loads(path.read_text())
    info["5"]["diameter"] = diameter
    path.write_text(json.dumps(info))
    ds = BopDataset(tiny_bop_copy, "test")
    assert ds.diameter(1) > 0
    with pytest.raises(UserError, match=f"^{path}: object 5: key 'diameter': expected a positive length in mm, "
                                        f"got {diameter:g}$"):
        ds.diameter(5)


def test_a_mask_of_the_wrong_size_names_the_file_and_split(tiny_bop_copy):
    mask = tiny_bop_copy / "test" / "000001" / "mask_visib" / "000001_000000.png"
    Image.new("L", (10, 12)).save(mask)
    ds = BopDataset(tiny_bop_copy, "test", obj_id=1)
    index = next(i for i, s in enumerate(ds.samples) if (s.scene_id, s.im_id) == (1, 1))
    with pytest.raises(UserError, match=f"^{mask} \\(split 'test'\\): expected the size of its image, "
                                        f"{TINY_W} x {TINY_H}, got 10 x 12$"):
        ds[index]


def test_a_depth_image_of_the_wrong_size_names_the_file_and_split(tiny_bop_copy):
    """Issue 26: a depth image was scaled whatever its size; now checked like the masks."""
    depth = tiny_bop_copy / "test" / "000001" / "depth" / "000000.png"
    Image.fromarray(np.zeros((12, 10), np.uint16)).save(depth)
    ds = BopDataset(tiny_bop_copy, "test", scene_ids=[1], load_depth=True)
    index = next(i for i, s in enumerate(ds.samples) if s.im_id == 0)
    with pytest.raises(UserError, match=f"^{depth} \\(split 'test'\\): expected the size of its image, "
                                        f"{TINY_W} x {TINY_H}, got 10 x 12$"):
        ds[index]
