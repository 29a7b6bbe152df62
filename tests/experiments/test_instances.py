"""Tests of sspe.experiments.instances: crops equal the dataset's masks, the cache round-trips."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from sspe.data.bop import BopDataset
from sspe.experiments.instances import instances_digest, load_instances, load_object, single_object_scenes
from sspe.simulate import mask_box


def test_instances_match_the_dataset(tiny_bop_root, tmp_path):
    inst = load_instances(tiny_bop_root, "test", "ape", cache_dir=tmp_path)
    ds = BopDataset(tiny_bop_root, "test", obj_id=1, cache_keypoints=False)
    assert len(inst) == len(ds) == 5 and inst.image_hw == (60, 80)
    for i in range(len(ds)):
        s = ds[i]
        np.testing.assert_array_equal(inst.full_mask(i), s["mask"])
        np.testing.assert_array_equal(inst.R[i], s["R"])
        np.testing.assert_array_equal(inst.t[i], s["t"])
        np.testing.assert_array_equal(inst.K[i], s["K"])
        assert tuple(inst.ids[i]) == (s["scene_id"], s["im_id"], s["gt_id"])
        assert tuple(inst.boxes[i]) == (mask_box(s["mask"]) or (0, 0, 0, 0))
    assert list(inst.nonempty()) == [i for i in range(len(ds)) if ds[i]["mask"].any()]
    assert len(inst.nonempty()) == 4  # the instance hidden behind object 5 has no visible pixel


def test_cache_round_trip_without_images(tiny_bop_copy, tmp_path):
    first = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    (cache,) = tmp_path.glob("*.npz")
    for image in tiny_bop_copy.glob("test/*/rgb/*"):
        image.unlink()  # a cached load reads no image
    again = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    for name in ("ids", "visib_fract", "K", "R", "t", "boxes"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert all(np.array_equal(a, b) for a, b in zip(first.masks, again.masks))
    assert again.split == "test" and again.obj_id == 1 and again.image_hw == (60, 80)
    assert oct(cache.stat().st_mode & 0o777) == "0o644"


def test_a_truncated_cache_is_read_again(tiny_bop_copy, tmp_path):
    """Issue 13, item 6: a truncated .npz (a full disk, a copy cut short) is recomputed, not a crash."""
    first = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    (cache,) = tmp_path.glob("*.npz")
    whole = cache.read_bytes()
    for cut in (len(whole) // 2, len(whole) - 30, 0):
        cache.write_bytes(whole[:cut])
        again = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
        np.testing.assert_array_equal(first.ids, again.ids)
        assert all(np.array_equal(a, b) for a, b in zip(first.masks, again.masks))
        assert cache.read_bytes() == whole  # rewritten


def test_cache_follows_the_annotations(tiny_bop_copy, tmp_path):
    load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    load_instances(tiny_bop_copy, "test", "ape", min_visib_fract=0.5, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2  # another selection, another file
    gt = tiny_bop_copy / "test" / "000001" / "scene_gt.json"
    stat = gt.stat()
    os.utime(gt, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # touched, not edited: the same contents
    load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def _edit_pose(root):
    path = root / "test" / "000001" / "scene_gt.json"
    gt = json.loads(path.read_text())
    gt["0"][0]["cam_t_m2c"][2] += 5.0
    path.write_text(json.dumps(gt))
    return lambda inst: inst.t[0, 2]


def _edit_camera(root):
    path = root / "test" / "000001" / "scene_camera.json"
    cams = json.loads(path.read_text())
    cams["0"]["cam_K"][0] += 1.0
    path.write_text(json.dumps(cams))
    return lambda inst: inst.K[0, 0, 0]


def _edit_mask(root):
    path = root / "test" / "000001" / "mask_visib" / "000000_000000.png"
    mask = np.array(Image.open(path))
    ys, xs = np.nonzero(mask)
    mask[ys[0], xs[0]] = 0  # one visible pixel less
    Image.fromarray(mask).save(path)
    return lambda inst: int(inst.masks[0].sum())


@pytest.mark.parametrize("edit", [_edit_pose, _edit_camera, _edit_mask])
def test_an_edited_input_is_read_again_with_its_edit(edit, tiny_bop_copy, tmp_path):
    """Issue 26: the cache was keyed on scene_gt*.json's sizes and times; an edited scene_camera.json
    or mask (or scene_gt.json of the same size and time) gave the old instances back."""
    first = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    gt = tiny_bop_copy / "test" / "000001" / "scene_gt.json"
    times = gt.stat().st_atime_ns, gt.stat().st_mtime_ns
    value = edit(tiny_bop_copy)
    os.utime(gt, ns=times)  # no size or time of scene_gt.json tells the edit
    again = load_instances(tiny_bop_copy, "test", "ape", cache_dir=tmp_path)
    fresh = load_instances(tiny_bop_copy, "test", "ape")
    assert value(again) == value(fresh) != value(first)
    assert instances_digest(again) == instances_digest(fresh) != instances_digest(first)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_scene_and_visibility_selection(tiny_bop_root):
    assert single_object_scenes(tiny_bop_root, "test", "ape") == [1]  # scene id = object id exists
    assert single_object_scenes(tiny_bop_root, "test", 5) is None
    assert len(load_instances(tiny_bop_root, "test", "ape", scene_ids=[1])) == 2
    assert len(load_instances(tiny_bop_root, "test", "ape", min_visib_fract=1e-6)) == 4


def test_load_object(tiny_bop_root):
    ape = load_object(tiny_bop_root, "test", "ape")
    assert ape.obj_id == 1 and ape.name == "ape" and not ape.symmetric
    assert ape.kpts_3d.shape == (9, 3) and ape.points.shape == (8, 3)
    assert ape.diameter == pytest.approx(np.linalg.norm([60.0, 40.0, 30.0]))
    assert load_object(tiny_bop_root, "test", 5).symmetric


def test_bad_object(tiny_bop_root):
    with pytest.raises(ValueError, match="unknown"):
        load_instances(tiny_bop_root, "test", "teapot")
