"""Tests of sspe.data.pipeline: input policies, batch contents, targets, determinism with workers."""

import numpy as np
import pytest
import torch

from sspe.config import make_config
from sspe.data.bop import BopDataset
from sspe.data.pipeline import (
    EpochSampler, PoseDataset, candidate_windows, collate, first_pass_tile, letterbox, make_loader, mask_window,
    object_window,
)
from sspe.geometry import project_points


def _config(**overrides):
    base = {"train.input_size": (32, 32), "train.crop": "object"}
    return make_config("SSPE-ours", "tiny", **{**base, **overrides})


@pytest.fixture(scope="module")
def bop(tiny_bop_root):
    return BopDataset(tiny_bop_root, "test", obj_id=1, min_visib_fract=0.1)


def _sample(bop, i=0):
    s = dict(bop[i])
    s["kpts_3d"] = bop.keypoints(1)
    return s


def test_letterbox_keeps_the_projection_consistent(bop):
    s = _sample(bop)
    out = letterbox(s, (40, 40))  # 80 x 60 -> scale 0.5 -> 40 x 30 content, 5 rows of padding
    assert out["image"].shape == (40, 40, 3) and out["mask"].shape == (40, 40)
    assert np.allclose(out["K"][0, 0], 0.5 * s["K"][0, 0]) and np.allclose(out["K"][1, 1], 0.5 * s["K"][1, 1])
    assert np.all(out["image"][:4] == 0) and np.all(out["image"][-4:] == 0)  # padding rows
    expected = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])
    # pixel centres: x_out = 0.5 (x + 0.5) - 0.5, y_out = 0.5 (y + 0.5) - 0.5 + 5
    assert np.allclose(out["kpts_2d"][:, 0], 0.5 * (expected[:, 0] + 0.5) - 0.5, atol=1e-9)
    assert np.allclose(out["kpts_2d"][:, 1], 0.5 * (expected[:, 1] + 0.5) - 0.5 + 5, atol=1e-9)


def test_mask_window_matches_a_plain_box_and_drops_specks():
    mask = np.zeros((50, 60), bool)
    mask[10:20, 5:35] = True  # box x 5..34, y 10..19
    centre, side = mask_window(mask, margin=1.5)
    assert centre == (19.5, 14.5) and side == 1.5 * 30
    noisy = mask.copy()
    noisy[45, 58] = True  # a one-pixel false positive far away
    assert mask_window(noisy, 1.5) == (centre, side)
    split = mask.copy()
    split[10:20, 18:22] = False  # an occluder cuts the object into comparable pieces: both kept
    assert mask_window(split, 1.5) == (centre, side)
    assert mask_window(np.zeros((4, 4), bool)) is None
    far = mask.copy()
    far[40:48, 48:58] = True  # a false positive on another object (80 px, 27 % of the box), 21 px below it
    assert mask_window(far, 1.5)[1] > side  # counted: the window grows to cover both
    assert mask_window(far, 1.5, near=0.5) == (centre, side)  # 21 px > 0.5 x 30 px: left out
    assert mask_window(far, 1.5, near=1.0)[1] > side  # within one box side: kept
    assert mask_window(split, 1.5, near=0.5) == (centre, side)  # the occluded pieces, 4 px apart: kept
    with pytest.raises(ValueError, match="near None or >= 0"):
        mask_window(mask, 1.5, near=-1.0)
    with pytest.raises(ValueError, match="margin >= 1"):
        mask_window(mask, 0.5)
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        mask_window(np.zeros((2, 3, 4), bool))


def test_object_window_centres_the_object(bop):
    s = _sample(bop)
    centre, side = mask_window(s["mask"], 1.5)
    out = object_window(s, (32, 32), centre, side)
    ys, xs = np.nonzero(out["mask"])
    assert abs(0.5 * (xs.min() + xs.max()) - 15.5) <= 1.0 and abs(0.5 * (ys.min() + ys.max()) - 15.5) <= 1.0
    assert np.allclose(out["kpts_2d"], project_points(s["kpts_3d"], out["K"], out["R"], out["t"]))
    with pytest.raises(ValueError, match="positive window side"):
        object_window(s, (32, 32), centre, 0.0)


def test_batch_contents_and_targets(bop):
    ds = PoseDataset(bop, 1, _config(), train=True)
    batch = collate([ds[(i, 0)] for i in range(len(ds))])
    B, n = len(ds), 9
    assert batch["image"].shape == (B, 3, 32, 32) and batch["image"].dtype == torch.float32
    assert 0.0 <= batch["image"].min() and batch["image"].max() <= 1.0
    assert batch["mask"].shape == (B, 32, 32) and batch["mask"].dtype == torch.bool
    assert batch["K"].shape == (B, 3, 3) and batch["R"].shape == (B, 3, 3) and batch["t"].shape == (B, 3)
    assert batch["kpts_3d"].shape == (B, n, 3) and batch["kpts_2d"].shape == (B, n, 2)
    assert batch["vectors"].shape == (B, n, 2, 32, 32)
    assert torch.equal(batch["obj_id"], torch.ones(B, dtype=torch.int64))
    for b in range(B):
        R, t, K = (batch[k][b].double().numpy() for k in ("R", "t", "K"))
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and t[2] > 0
        # the 2D keypoints are the projections under the (augmented) pose and K of the input
        proj = project_points(batch["kpts_3d"][b].double().numpy(), K, R, t)
        assert np.allclose(proj, batch["kpts_2d"][b].numpy(), atol=1e-2)
        mask = batch["mask"][b].numpy()
        assert mask.sum() > 0
        # targets, against a plain loop: unit vectors from each mask pixel to each keypoint, zero outside
        vec = batch["vectors"][b].numpy()
        assert np.all(vec[:, :, ~mask] == 0)
        for y, x in list(zip(*np.nonzero(mask)))[::7]:
            for i in range(n):
                d = proj[i] - (x, y)
                assert np.allclose(vec[i, :, y, x], d / np.linalg.norm(d), atol=1e-3)


def test_candidate_windows_one_per_large_component():
    mask = np.zeros((60, 80), bool)
    mask[5:20, 5:35] = True  # the largest (450 px)
    mask[5:20, 37:40] = True  # a piece 2 px from it (45 px: a speck, < 20 %)
    mask[40:55, 50:70] = True  # another object far away (300 px)
    first = candidate_windows(mask, 1.5, near=0.5, k=3)
    assert first[0] == mask_window(mask, 1.5, near=0.5)  # the largest's window comes first
    assert first[1] == mask_window(mask & (np.arange(60)[:, None] >= 40), 1.5)  # then the far object's
    assert len(first) == 2 and candidate_windows(mask, 1.5, near=0.5, k=1) == first[:1]
    assert candidate_windows(np.zeros((4, 4), bool), 1.5, 0.5, 3) == []
    with pytest.raises(ValueError, match="k a positive int"):
        candidate_windows(mask, 1.5, 0.5, 0)


def test_eval_view_is_deterministic_and_unaugmented(bop):
    ds = PoseDataset(bop, 1, _config(), train=False)
    a, b = ds[(0, 0)], ds[(0, 5)]
    assert torch.equal(a["image"], b["image"])  # no epoch-dependent draw without training
    s = _sample(bop)
    centre, side = mask_window(s["mask"], 1.5)
    assert np.array_equal(a["mask"].numpy(), object_window(s, (32, 32), centre, side)["mask"])


def test_full_policy_letterboxes(bop):
    ds = PoseDataset(bop, 1, _config(**{"train.crop": "full", "train.input_size": (30, 40)}), train=False)
    s = _sample(bop)
    assert np.array_equal(ds[0]["mask"].numpy(), letterbox(s, (30, 40))["mask"])


def test_first_pass_tile_is_a_cut_of_the_letterboxed_image(bop):
    s = _sample(bop)
    full = letterbox(s, (64, 64))
    centred, anywhere = 0, 0
    for seed in range(40):
        tile = first_pass_tile(s, (64, 64), (16, 16), np.random.default_rng(seed))
        assert tile["image"].shape == (16, 16, 3) and tile["mask"].shape == (16, 16)
        # K' = K_full shifted: the tile is an unscaled cut, found by its offset in the letterboxed image
        dx, dy = full["K"][0, 2] - tile["K"][0, 2], full["K"][1, 2] - tile["K"][1, 2]
        assert np.allclose(tile["K"][[0, 1], [0, 1]], full["K"][[0, 1], [0, 1]])
        x0, y0 = int(round(dx)), int(round(dy))
        assert np.isclose(dx, x0) and np.isclose(dy, y0)
        ref = np.zeros((16, 16, 3), np.uint8)
        ys, xs = slice(max(y0, 0), min(y0 + 16, 64)), slice(max(x0, 0), min(x0 + 16, 64))
        ref[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0] = full["image"][ys, xs]
        assert np.array_equal(tile["image"], ref)
        expected = project_points(s["kpts_3d"], tile["K"], s["R"], s["t"])
        assert np.allclose(tile["kpts_2d"], expected, atol=1e-9)
        yy, xx = np.nonzero(full["mask"])
        centre = (0.5 * (xx.min() + xx.max()) - x0, 0.5 * (yy.min() + yy.max()) - y0)
        inside = -0.5 <= centre[0] <= 15.5 and -0.5 <= centre[1] <= 15.5
        centred += inside
        anywhere += not inside
    assert centred >= 10 and anywhere >= 5  # about half contain the object's centre, most others not
    with pytest.raises(ValueError, match="at least the tile"):
        first_pass_tile(s, (8, 8), (16, 16), np.random.default_rng(0))


def test_full_view_size_shows_first_pass_tiles(bop):
    cfg = _config(**{"train.full_view_prob": 1.0, "train.full_view_size": (64, 64), "train.input_size": (16, 16)})
    ds = PoseDataset(bop, 1, cfg, train=True)
    key = (0, 0, 10**6)  # after the curriculum: every sample a whole-image view
    rng = np.random.default_rng([cfg.train.seed, 0, 0])
    rng.random()  # the draw of "whole"
    tile = first_pass_tile(ds._read(0) | {"kpts_3d": ds.kpts_3d}, (64, 64), (16, 16), rng)
    got = ds[key]
    assert got["image"].shape == (3, 16, 16)
    assert np.allclose(got["K"].numpy(), tile["K"], atol=1e-4)  # the augmentation keeps K (scale_mode "depth")
    with pytest.raises(ValueError, match="full_view_size"):
        _config(**{"train.full_view_size": (8, 8)})


def test_augmentation_depends_on_seed_epoch_and_index(bop):
    ds = PoseDataset(bop, 1, _config(), train=True)
    assert torch.equal(ds[(1, 3)]["image"], ds[(1, 3)]["image"])
    assert not torch.equal(ds[(1, 3)]["image"], ds[(1, 4)]["image"])
    other = PoseDataset(bop, 1, _config(), train=True, seed=7)
    assert not torch.equal(ds[(1, 3)]["image"], other[(1, 3)]["image"])


def _batches(ds, num_workers, epochs=2):
    loader, sampler = make_loader(ds, batch_size=2, num_workers=num_workers)
    out = []
    for epoch in range(epochs):
        sampler.set_epoch(epoch)
        out.extend(loader)
    return out


def test_loader_is_deterministic_with_workers(bop):
    ds = PoseDataset(bop, 1, _config(), train=True)
    first, second, serial = _batches(ds, 2), _batches(ds, 2), _batches(ds, 0)
    assert len(first) == 2 * (len(ds) // 2)
    for a, b, c in zip(first, second, serial):
        assert set(a) == set(b) == set(c)
        for key in a:
            assert torch.equal(a[key], b[key]) and torch.equal(a[key], c[key]), key
    assert not torch.equal(first[0]["index"], first[2]["index"]) or not torch.equal(
        first[0]["image"], first[2]["image"])  # the second epoch is drawn anew


def test_sampler_resumes_part_way_and_splits_ranks(bop):
    ds = PoseDataset(bop, 1, _config(), train=True)
    full = EpochSampler(ds, seed=3)
    full.set_epoch(2)
    keys = list(full)
    assert sorted(i for i, _ in keys) == list(range(len(ds))) and {e for _, e in keys} == {2}
    part = EpochSampler(ds, seed=3)
    part.set_epoch(2, start=2)
    assert list(part) == keys[2:] and len(part) == len(keys) - 2
    ranks = [EpochSampler(ds, num_replicas=2, rank=r, seed=3) for r in (0, 1)]
    for r in ranks:
        r.set_epoch(2)
    assert sorted(i for r in ranks for i, _ in r) == sorted(i for i, _ in keys)
    with pytest.raises(ValueError, match="start in"):
        part.set_epoch(0, start=99)


def test_bad_inputs(bop):
    with pytest.raises(ValueError, match="no instance of object"):
        PoseDataset(bop, 5, _config())
    with pytest.raises(ValueError, match="expected a Config"):
        PoseDataset(bop, 1, {"train": {}})
    ds = PoseDataset(bop, 1, _config())
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(ValueError, match="at least one sample"):
        collate([])
    with pytest.raises(ValueError, match="positive batch_size"):
        make_loader(ds, 0)


# --------------------------------------------------------------------------- recipe options (train.*)


def test_sampler_with_a_batch_size_yields_the_step_of_each_sample(bop):
    ds = PoseDataset(bop, 1, _config(), train=True)
    n = EpochSampler(ds, seed=3).num_samples
    plain = EpochSampler(ds, seed=3)
    plain.set_epoch(2)
    stepped = EpochSampler(ds, seed=3, batch_size=2)
    stepped.set_epoch(2)
    keys = list(stepped)
    per_epoch = n // 2
    assert [(i, e) for i, e, _ in keys] == list(plain)
    assert [s for _, _, s in keys] == [2 * per_epoch + p // 2 for p in range(n)]  # hand-computed
    part = EpochSampler(ds, seed=3, batch_size=2)
    part.set_epoch(2, start=2)  # a resumed run: the skipped samples keep counting
    assert list(part) == keys[2:]
    with pytest.raises(ValueError, match="batch_size None or a positive int"):
        EpochSampler(ds, batch_size=0)


def _curriculum_config(after):
    # every sample is changed by the augmentation (erasing always on), so augmented != plain view
    return _config(**{"train.augment_after_steps": after, "train.full_view_prob": 0.5, "augment.erase_prob": 1.0})


def test_curriculum_first_steps_are_unaugmented_and_have_no_whole_views(bop):
    cfg = _curriculum_config(2)
    ds = PoseDataset(bop, 1, cfg, train=True)
    plain = PoseDataset(bop, 1, cfg, train=False)  # the window from the true mask, no augmentation
    configured = PoseDataset(bop, 1, _curriculum_config(0), train=True)
    loader, sampler = make_loader(ds, batch_size=2)
    steps_per_epoch = len(sampler) // 2
    seen_before = seen_after = 0
    for epoch in range(3):
        sampler.set_epoch(epoch)
        for b, batch in enumerate(loader):
            step = epoch * steps_per_epoch + b
            for j, index in enumerate(batch["index"].tolist()):
                if step < 2:
                    expected, seen_before = plain[index], seen_before + 1
                else:
                    expected, seen_after = configured[(index, epoch)], seen_after + 1
                    assert not torch.equal(batch["image"][j], plain[index]["image"])
                assert torch.equal(batch["image"][j], expected["image"]), (step, index)
                assert torch.equal(batch["kpts_2d"][j], expected["kpts_2d"])
    assert seen_before == 4 and seen_after > 0
    assert torch.equal(ds[(0, 1, 1)]["image"], plain[0]["image"])  # an explicit early step
    assert torch.equal(ds[(0, 1, 2)]["image"], ds[(0, 1)]["image"])  # no step: as configured


class _CountingReads:
    """A BopDataset wrapper that counts the samples read from the files."""

    def __init__(self, bop):
        self.bop, self.reads = bop, 0
        self.samples = bop.samples

    def keypoints(self, *args, **kwargs):
        return self.bop.keypoints(*args, **kwargs)

    def object_id(self, obj):
        return self.bop.object_id(obj)

    def __getitem__(self, i):
        self.reads += 1
        return self.bop[i]


@pytest.mark.parametrize("crop", ["object", "full"])
def test_image_cache_gives_identical_batches_and_reads_each_file_once(bop, crop):
    base = {"train.crop": crop, "train.full_view_prob": 0.5}
    uncached = PoseDataset(bop, 1, _config(**base), train=True)
    counting = _CountingReads(bop)
    cached = PoseDataset(counting, 1, _config(**base, **{"train.cache_images": True}), train=True)
    a, b = _batches(uncached, 0, epochs=3), _batches(cached, 0, epochs=3)
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        assert set(x) == set(y)
        for key in x:
            assert torch.equal(x[key], y[key]), key
    assert counting.reads == len(cached)  # every later epoch came from memory
    assert not cached._cache[0]["image"].flags.writeable  # a view cannot change the stored image
