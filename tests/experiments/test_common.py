"""Tests of sspe.experiments.common's caches: keyed by the contents of their inputs, recomputed when
a cached file has the wrong shape."""

import json

import pytest

from sspe.experiments.common import StudyContext
from sspe.scale.studies import study_scale


def _ctx(root, work):
    return StudyContext(data=root, out=work / "out", work=work, scale=study_scale("tiny"), command="test",
                        train_split="test", test_splits=("test",), progress=False)


def _untimed(result):
    """A voting result without its timings (they differ from run to run)."""
    def drop(d):
        return {k: v for k, v in d.items() if "time" not in k}
    return {"summary": drop(result["summary"]), "per_image": [drop(r) for r in result["per_image"]]}


def _voting(ctx):
    data = ctx.object_data("ape")
    return ctx.voting(data, "test", 0), sorted((ctx.work / "voting").rglob("*.json"))


def test_a_voting_cache_of_the_wrong_shape_is_recomputed(tiny_bop_copy, tmp_path):
    """Issue 26: valid JSON of another shape gave ``KeyError: 'summary'``, though recomputation was promised."""
    ctx = _ctx(tiny_bop_copy, tmp_path / "work")
    first, (path,) = _voting(ctx)
    assert set(first) == {"summary", "per_image"}
    for wrong in ({"x": 1}, [1, 2], {"summary": {}, "per_image": []}, {**first, "per_image": first["per_image"][:-1]}):
        path.write_text(json.dumps(wrong))
        again, files = _voting(ctx)
        assert _untimed(again) == _untimed(first) and files == [path]
        assert json.loads(path.read_text()) == again  # rewritten


@pytest.mark.parametrize("edit", ["scene_camera", "mask"])
def test_an_edited_camera_or_mask_changes_the_voting_key(edit, tiny_bop_copy, tmp_path):
    """Issue 26: the voting cache was keyed on the instances' ids and boxes: an edited camera or
    mask gave the old per-image errors back."""
    from PIL import Image
    import numpy as np

    ctx = _ctx(tiny_bop_copy, tmp_path / "work")
    first, (path,) = _voting(ctx)
    scene = tiny_bop_copy / "test" / "000001"
    if edit == "scene_camera":
        cams = json.loads((scene / "scene_camera.json").read_text())
        cams["0"]["cam_K"][0] += 3.0
        (scene / "scene_camera.json").write_text(json.dumps(cams))
    else:
        mask_path = scene / "mask_visib" / "000000_000000.png"
        mask = np.array(Image.open(mask_path))
        ys, xs = np.nonzero(mask)
        cy, cx = int(np.median(ys)), int(np.median(xs))
        mask[cy - 1:cy + 2, cx - 1:cx + 2] = 0  # a hole inside: the same box, as the old key saw it
        Image.fromarray(mask).save(mask_path)
    again, files = _voting(ctx)
    assert len(files) == 2 and path in files  # recomputed under a new key; the old file stays
    fresh = _voting(_ctx(tiny_bop_copy, tmp_path / "fresh"))[0]
    assert _untimed(again) == _untimed(fresh)
    if edit == "scene_camera":
        assert _untimed(again) != _untimed(first)
