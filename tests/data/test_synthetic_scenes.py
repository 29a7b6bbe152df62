"""Tests of the synthetic benchmark's images and files (sspe.data.synthetic.scenes, .backgrounds,
.writer, .generate, .presets, data_scripts/make_synthetic.py, sspe.bench.data), read through BopDataset."""

from __future__ import annotations

import hashlib
import json
import runpy
import socket
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from sspe.data import linemod
from sspe.data.bop import BopDataset
from sspe.data.synthetic import backgrounds, render, writer
from sspe.data.synthetic.generate import generate, image_rng
from sspe.scale.data import PRESETS, SynthPreset, synth_preset
from sspe.data.synthetic.scenes import bbox_of
from sspe.geometry import project_points

REPO = Path(__file__).resolve().parents[2]
SPLITS = ("train", "test_lm", "test_lmo")
MINI = SynthPreset("mini", train_per_object=1, train_composites=1, test_lm_per_object=1, test_lmo=1)


def quiet(_msg):
    pass


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "tiny"
    generate(out, "tiny", seed=0, workers=1, progress=False, log=quiet)
    return out


def file_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under root except .complete (which records the run's timing) and .lock
    (the pid of the last writer)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in (".complete", ".lock")}


def read_mask(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
    return img > 0


def instances(root: Path, split: str):
    """(scene_dir, im_id, gt_id, gt, info) for every annotated instance of a split."""
    for scene_dir in sorted((root / split).iterdir()):
        gt = json.loads((scene_dir / "scene_gt.json").read_text())
        info = json.loads((scene_dir / "scene_gt_info.json").read_text())
        for im in gt:
            for k, (g, i) in enumerate(zip(gt[im], info[im])):
                yield scene_dir, int(im), k, g, i


def model_vertices(root: Path, oid: int) -> np.ndarray:
    return writer.read_ply(root / "models" / f"obj_{oid:06d}.ply")[0]


# --------------------------------------------------------------------------- layout and reading
def test_layout_and_summary(tiny):
    summary = json.loads((tiny / ".complete").read_text())
    assert summary["splits"]["train"]["images"] == 8 * 6 + 4
    assert summary["splits"]["test_lm"]["images"] == 16 and summary["splits"]["test_lmo"]["images"] == 4
    camera = json.loads((tiny / "camera.json").read_text())
    assert (camera["width"], camera["height"], camera["depth_scale"]) == (640, 480, 1.0)
    assert camera["fx"] == linemod.LINEMOD_K[0, 0] and camera["cy"] == linemod.LINEMOD_K[1, 2]
    scenes = {split: sorted(int(p.name) for p in (tiny / split).iterdir()) for split in SPLITS}
    assert scenes == {"train": [0, *linemod.LMO_OBJECT_IDS], "test_lm": list(linemod.LMO_OBJECT_IDS),
                      "test_lmo": [linemod.LMO_TEST_SCENE]}
    assert list((tiny / "train" / "000001" / "rgb").iterdir())[0].suffix == ".jpg"
    assert list((tiny / "test_lmo" / "000002" / "rgb").iterdir())[0].suffix == ".png"
    assert not list(tiny.rglob(writer.SHARDS)) and not list(tiny.rglob("*.tmp"))
    cam = json.loads((tiny / "test_lm" / "000005" / "scene_camera.json").read_text())
    np.testing.assert_array_equal(np.reshape(cam["0"]["cam_K"], (3, 3)), linemod.LINEMOD_K)


@pytest.mark.parametrize("split", SPLITS)
def test_bop_dataset_reads_every_split(tiny, split):
    ds = BopDataset(tiny, split, cache_keypoints=False)
    assert len(ds) > 0 and set(ds.obj_ids) == set(linemod.LMO_OBJECT_IDS)
    s = ds[len(ds) - 1]
    assert s["image"].shape == (480, 640, 3) and s["image"].dtype == np.uint8
    assert s["mask"].shape == (480, 640) and s["mask"].dtype == bool
    np.testing.assert_allclose(s["R"] @ s["R"].T, np.eye(3), atol=1e-9)
    for oid in ds.obj_ids:
        assert ds.diameter(oid) == pytest.approx(linemod.DIAMETERS_BOP_MM[oid], rel=1e-5)
        assert ds.is_symmetric(oid) == (oid in linemod.SYMMETRIC_OBJECT_IDS)
        assert ds.keypoints(oid).shape == (9, 3)
    with_depth = BopDataset(tiny, split, obj_id=ds.obj_ids[0], load_depth=True, cache_keypoints=False)[0]
    visible = with_depth["mask"]
    assert np.all(with_depth["depth"][visible] > 0)
    assert np.all(np.abs(with_depth["depth"][visible] - with_depth["t"][2]) < ds.diameter(ds.obj_ids[0]))


def test_models_are_bop_plys(tiny):
    info = json.loads((tiny / "models" / "models_info.json").read_text())
    assert sorted(map(int, info)) == list(linemod.LMO_OBJECT_IDS)
    for oid in linemod.LMO_OBJECT_IDS:
        path = tiny / "models" / f"obj_{oid:06d}.ply"
        header = path.read_bytes()[:400].decode("ascii", "replace")
        assert "binary_little_endian" in header and "property uchar red" in header and "property float nx" in header
        v, f, c = writer.read_ply(path)
        entry = info[str(oid)]
        assert entry["min_x"] == pytest.approx(v[:, 0].min()) and entry["size_z"] == pytest.approx(np.ptp(v[:, 2]))
        assert ("symmetries_discrete" in entry) == (oid in linemod.SYMMETRIC_OBJECT_IDS)
        assert len(f) > 2000 and c.std() > 10


# --------------------------------------------------------------------------- annotations
@pytest.mark.parametrize("split", SPLITS)
def test_masks_agree_with_poses_and_counts(tiny, split):
    K = linemod.LINEMOD_K
    vertices = {oid: model_vertices(tiny, oid) for oid in linemod.LMO_OBJECT_IDS}
    checked = 0
    for scene_dir, im, k, g, info in instances(tiny, split):
        name = f"{im:06d}_{k:06d}.png"
        full, visib = read_mask(scene_dir / "mask" / name), read_mask(scene_dir / "mask_visib" / name)
        R, t = np.reshape(g["cam_R_m2c"], (3, 3)), np.asarray(g["cam_t_m2c"])
        # Pixel counts and bboxes as BOP defines them.
        assert info["px_count_visib"] == visib.sum() and not np.any(visib & ~full)
        assert info["visib_fract"] == pytest.approx(info["px_count_visib"] / info["px_count_all"])
        assert info["bbox_visib"] == bbox_of(visib)
        x, y, w, h = info["bbox_obj"]
        in_image = x >= 0 and y >= 0 and x + w <= 640 and y + h <= 480
        assert (info["px_count_all"] == full.sum()) if in_image else (info["px_count_all"] > full.sum())
        assert info["px_count_valid"] <= info["px_count_all"]
        # The model's origin (inside every object) projects inside the full mask.
        (u, v), = project_points(np.zeros((1, 3)), K, R, t)
        if 0 <= u < 640 and 0 <= v < 480:
            assert full[int(round(v)), int(round(u))] or full[int(v), int(u)]
        # The projected vertices lie on the silhouette (sampled at pixel centres, so a sharp tip
        # thinner than a pixel may end a little beyond it); the silhouette is theirs.
        uv = project_points(vertices[g["obj_id"]], K, R, t)
        inside = (uv[:, 0] >= 2) & (uv[:, 0] < 638) & (uv[:, 1] >= 2) & (uv[:, 1] < 478)
        rows, cols = np.round(uv[inside, 1]).astype(int), np.round(uv[inside, 0]).astype(int)
        near1 = cv2.dilate(full.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        near2 = cv2.dilate(full.view(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        assert near1[rows, cols].mean() > 0.999 and near2[rows, cols].all()
        if in_image:
            hull = cv2.convexHull(np.round(uv).astype(np.int32))
            hull_mask = cv2.fillConvexPoly(np.zeros((480, 640), np.uint8), hull, 1).astype(bool)
            assert full.sum() > 0.5 * hull_mask.sum()  # the silhouette fills a good part of its hull
            assert not np.any(full & ~cv2.dilate(hull_mask.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
        checked += 1
    assert checked > 0


def test_lm_and_lmo_are_what_they_claim(tiny):
    for scene_dir, im, k, g, info in instances(tiny, "test_lm"):
        assert k == 0 and g["obj_id"] == int(scene_dir.name)  # one annotated target, its scene's object
        assert info["visib_fract"] >= 0.8  # mild clutter
    lmo = list(instances(tiny, "test_lmo"))
    by_image = {}
    for _, im, _, g, info in lmo:
        by_image.setdefault(im, []).append((g["obj_id"], info["visib_fract"]))
    assert all(sorted(o for o, _ in v) == list(linemod.LMO_OBJECT_IDS) for v in by_image.values())
    assert sum(v < 0.7 for _, _, _, _, i in lmo for v in [i["visib_fract"]]) >= 2  # occluded instances
    train = list(instances(tiny, "train"))
    composites = [g for d, _, _, g, _ in train if d.name == "000000"]
    assert len(composites) >= 4 * 3 and len({g["obj_id"] for g in composites}) >= 5
    assert all(g["obj_id"] == int(d.name) for d, _, _, g, _ in train if d.name != "000000")


def test_rgb_shows_the_objects_on_textured_backgrounds(tiny):
    ds = BopDataset(tiny, "test_lmo", cache_keypoints=False)
    s = ds[0]
    background = ~np.any([ds[i]["mask"] for i in range(8)], axis=0)
    assert s["image"][background].std() > 5  # not a flat background
    rng = image_rng(0, "train", 1, 0)
    assert rng.random() != image_rng(0, "train", 1, 1).random()  # images have independent streams


# --------------------------------------------------------------------------- determinism, resume
def test_same_files_with_two_workers_and_after_resume(tiny, tmp_path):
    two = tmp_path / "two"
    summary = generate(two, "tiny", seed=0, workers=2, progress=False, log=quiet)
    reference = file_hashes(tiny)
    assert file_hashes(two) == reference
    assert summary["workers"] == 2
    # Interruption: remove the completion mark, some images, a mask, a scene file; leave a shard
    # and a half-written temporary behind.
    (two / ".complete").unlink()
    (two / "train" / "000005" / "rgb" / "000003.jpg").unlink()
    (two / "test_lmo" / "000002" / "mask_visib" / "000001_000004.png").unlink()
    (two / "test_lm" / "000009" / "scene_gt.json").unlink()
    shard_dir = two / "train" / "000000" / writer.SHARDS
    shard_dir.mkdir()
    (shard_dir / "000002.json").write_text(json.dumps(writer.read_scene(two / "train" / "000000")[2]))
    (two / "test_lm" / "000001" / "rgb" / ".000000.png.x.tmp").write_bytes(b"partial")
    messages = []
    summary = generate(two, "tiny", seed=0, workers=1, progress=False, log=messages.append)
    assert summary["generated_images"] == 4  # two damaged images, two of the scene that lost scene_gt.json
    assert file_hashes(two) == reference
    # A complete output is left alone (but for its lock, which names the last owner), and says so.
    mtimes = {p: p.stat().st_mtime_ns for p in two.rglob("*") if p.name != ".lock"}
    messages.clear()
    again = generate(two, "tiny", seed=0, workers=1, progress=False, log=messages.append)
    assert again["already_complete"] and "already complete" in messages[0]
    assert {p: p.stat().st_mtime_ns for p in two.rglob("*") if p.name != ".lock"} == mtimes
    with pytest.raises(ValueError, match="another preset or seed"):
        generate(two, "tiny", seed=1, progress=False, log=quiet)


def test_partial_output_of_another_seed_is_refused(tmp_path):
    out = tmp_path / "x"
    generate(out, SynthPreset("none", 0, 0, 0, 0), seed=3, progress=False, log=quiet)
    (out / ".complete").unlink()
    with pytest.raises(ValueError, match="choose another --out"):
        generate(out, SynthPreset("none", 0, 0, 0, 0), seed=4, progress=False, log=quiet)


def test_generation_without_gl_uses_numpy_and_warns_once(tmp_path, monkeypatch):
    def no_context():
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(render, "_make_gl_context", no_context)
    monkeypatch.setattr(render, "_warned_no_gl", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = generate(tmp_path / "np", MINI, seed=0, workers=1, progress=False, log=quiet)
    relevant = [w for w in caught if "no GL context" in str(w.message)]
    assert len(relevant) == 1 and "using the numpy renderer" in str(relevant[0].message)
    assert summary["backend"] == ["numpy"] and summary["splits"]["test_lmo"]["images"] == 1
    ds = BopDataset(tmp_path / "np", "test_lmo")
    assert len(ds) == 8 and ds[3]["mask"].any()


# --------------------------------------------------------------------------- parts
def test_background_sources_load_without_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network access attempted")

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    sources = backgrounds.load_sources()
    assert {"astronaut", "chelsea", "china", "flower"} <= set(sources) and len(sources) >= 15
    train, test = backgrounds.BackgroundBank(False, sources=sources), backgrounds.BackgroundBank(True, sources=sources)
    assert not set(train.names) & backgrounds.TEST_ONLY and backgrounds.TEST_ONLY <= set(test.names)
    a, b = train.sample(np.random.default_rng(5)), train.sample(np.random.default_rng(5))
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    assert not np.array_equal(a, train.sample(np.random.default_rng(6)))


def test_jitter_colors_matches_a_per_pixel_loop():
    rng = np.random.default_rng(7)
    img = rng.integers(0, 256, size=(6, 5, 3), dtype=np.uint8)
    out = backgrounds.jitter_colors(img, np.random.default_rng(8))
    r = np.random.default_rng(8)  # the same draws, applied step by step
    sat, con, bri = r.uniform(0.5, 1.4), r.uniform(0.7, 1.3), r.uniform(0.7, 1.3)
    gain = bri * r.uniform(0.85, 1.15, size=3)
    perm = r.permutation(3) if r.random() < 0.3 else np.arange(3)
    x = img.astype(np.float64)
    x1 = np.empty_like(x)
    for i in range(6):
        for j in range(5):
            gray = x[i, j].mean()
            x1[i, j] = gray + sat * (x[i, j] - gray)
    mean = x1.mean()
    expected = np.clip(np.round(((mean + con * (x1 - mean)) * gain)[..., perm]), 0, 255)
    assert np.abs(out.astype(int) - expected).max() <= 1


def test_presets_and_bad_inputs(tmp_path):
    assert synth_preset("cpu") is PRESETS["cpu"] and synth_preset(MINI) is MINI
    cpu = PRESETS["cpu"]
    assert 900 <= cpu.train_per_object + cpu.train_composites * 4.5 / 8 <= 1200  # ~1000 per object
    assert cpu.test_lm_per_object * 8 == 800 and cpu.test_lmo == 200  # 100 per object: recall in 1 % steps
    assert PRESETS["paper"].train_composites == 10000 and PRESETS["paper"].train_per_object == 10000
    half = PRESETS["tiny"].scaled(0.5)
    assert (half.train_per_object, half.train_composites, half.test_lmo) == (3, 2, 2)
    with pytest.raises(ValueError, match="unknown synthetic preset"):
        synth_preset("huge")
    with pytest.raises(ValueError, match="train_composites"):
        SynthPreset("bad", 1, -1, 1, 1)
    with pytest.raises(ValueError, match="workers"):
        generate(tmp_path / "w", MINI, workers=0, progress=False, log=quiet)


def test_keyed_json_is_sorted_numerically():
    text = writer.dumps_keyed({10: [1], 2: {"a": 1.5}})
    assert json.loads(text) == {"2": {"a": 1.5}, "10": [1]} and text.index('"2"') < text.index('"10"')


def test_command_line_and_benchmark(tiny, tmp_path, capsys):
    script = runpy.run_path(str(REPO / "data_scripts" / "make_synthetic.py"), run_name="make_synthetic")
    assert script["main"](["--preset", "tiny", "--out", str(tiny), "--workers", "1", "--no-progress"]) == 0
    assert "already complete" in capsys.readouterr().out
    from sspe.bench import data as bench_data

    out_json = tmp_path / "bench.json"
    assert bench_data.main(["--scale", "0.2", "--workers", "1", "--out", str(out_json)]) == 0
    result = json.loads(out_json.read_text())
    assert set(result["phases"]) == {"train/single", "train/composite", "test_lm/lm", "test_lmo/lmo"}
    assert all(p["images_per_second"] > 0 for p in result["phases"].values())
    assert "img/s" in capsys.readouterr().out


def test_worker_set_up_failure_is_reported(tmp_path, monkeypatch):
    def no_context():
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(render, "_make_gl_context", no_context)
    with pytest.raises(RuntimeError, match="backend='gl'"):
        generate(tmp_path / "gl", MINI, workers=1, backend="gl", progress=False, log=quiet)
    with pytest.raises(ValueError, match="backend"):
        generate(tmp_path / "bad", MINI, backend="opengl", progress=False, log=quiet)


# --------------------------------------------------------------------------- reliability (issue 13)
def _make_synthetic(argv) -> int:
    script = runpy.run_path(str(REPO / "data_scripts" / "make_synthetic.py"), run_name="make_synthetic")
    return script["main"](argv)


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("make_synthetic.py: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_complete_lists_every_file_with_size_and_sha256(tiny):
    files = json.loads((tiny / ".complete").read_text())["files"]
    on_disk = {p.relative_to(tiny).as_posix() for p in tiny.rglob("*")
               if p.is_file() and not p.name.startswith(".") and not p.name.startswith("keypoints_")}
    assert set(files) == on_disk and len(files) > 100
    for rel in ("models/obj_000005.ply", "test_lmo/000002/scene_gt.json", "train/000001/rgb/000000.jpg"):
        assert files[rel] == [(tiny / rel).stat().st_size, hashlib.sha256((tiny / rel).read_bytes()).hexdigest()]


def test_a_damaged_model_is_rewritten_on_resume_and_verify_repairs_a_complete_output(tiny, tmp_path):
    """Item 9: truncate models/obj_000005.ply and delete .complete: the rerun rewrites the model
    (byte-identical); on a complete output --verify finds a damaged image and makes it again."""
    import shutil

    out = Path(shutil.copytree(tiny, tmp_path / "copy"))
    reference = file_hashes(tiny)
    ply = out / "models" / "obj_000005.ply"
    ply.write_bytes(ply.read_bytes()[:1000])
    (out / ".complete").unlink()
    messages = []
    summary = generate(out, "tiny", seed=0, workers=1, progress=False, log=messages.append)
    assert "wrote models ['models/obj_000005.ply']" in messages[0] and summary["generated_images"] == 0
    assert file_hashes(out) == reference
    rgb = out / "train" / "000001" / "rgb" / "000000.jpg"
    mask = out / "test_lmo" / "000002" / "mask" / "000002_000003.png"
    rgb.write_bytes(rgb.read_bytes()[:500])
    mask.write_bytes(b"\0" * mask.stat().st_size)  # same size, other bytes
    messages.clear()
    again = generate(out, "tiny", seed=0, workers=1, progress=False, log=messages.append)
    assert again["already_complete"] and "--verify" in messages[0]  # without --verify: untouched
    messages.clear()
    assert _make_synthetic(["--preset", "tiny", "--out", str(out), "--workers", "1", "--no-progress", "--verify"]) == 0
    assert file_hashes(out) == reference
    checked = generate(out, "tiny", seed=0, workers=1, progress=False, log=messages.append, verify=True)
    assert checked["verified_files"] == len(checked["files"]) and "have their recorded size and sha256" in messages[0]


def test_bad_outputs_and_damaged_bookkeeping_are_one_line_exit_2(tiny, tmp_path, capsys):
    """Items 3 and 5: --out a file or not writable, a corrupt .complete or shard: exit 2 naming the
    file, no traceback."""
    import os
    import shutil

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    argv = ["--preset", "tiny", "--workers", "1", "--no-progress", "--out"]
    assert _make_synthetic([*argv, str(a_file)]) == 2
    assert f"{a_file} exists and is not a folder" in _error_line(capsys.readouterr().err)
    unwritable = Path("/sys") if os.geteuid() == 0 else tmp_path / "ro"
    if os.geteuid() != 0:
        unwritable.mkdir()
        unwritable.chmod(0o555)
    assert _make_synthetic([*argv, str(unwritable)]) == 2
    line = _error_line(capsys.readouterr().err)  # /sys holds files: refused as not the generator's, before the lock
    assert (f"cannot write in {unwritable}" if os.geteuid() != 0 else "files that the generator did not write") in line
    out = Path(shutil.copytree(tiny, tmp_path / "copy"))
    (out / ".complete").write_text('{"preset": ')
    assert _make_synthetic([*argv, str(out)]) == 2
    line = _error_line(capsys.readouterr().err)
    assert f"{out / '.complete'}: not valid JSON" in line and "delete it and rerun" in line
    (out / ".complete").write_bytes(b"\xff\xfe")
    assert _make_synthetic([*argv, str(out)]) == 2
    assert f"{out / '.complete'}: not UTF-8" in _error_line(capsys.readouterr().err)
    (out / ".complete").unlink()
    shard = out / "train" / "000001" / writer.SHARDS / "000000.json"
    shard.parent.mkdir()
    shard.write_text('{"gt": [')
    assert _make_synthetic([*argv, str(out)]) == 2
    assert f"{shard}: not valid JSON" in _error_line(capsys.readouterr().err)


def test_a_second_generator_on_the_same_output_is_refused(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", "import time; from sspe.rundir import lock_folder; "
                               f"lock = lock_folder({str(out)!r}); print('locked', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(ValueError, match=f"{out} is in use by process {holder.pid}"):
            generate(out, MINI, progress=False, log=quiet)
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing written
    finally:
        holder.kill()
        holder.wait()


def test_an_existing_folder_it_did_not_create_is_refused(tiny_bop_root, tmp_path, capsys):
    """Issue 26: --out pointed at any BOP folder (no .config.json) rewrote its models/ and camera.json."""
    import shutil

    other = Path(shutil.copytree(tiny_bop_root, tmp_path / "bop"))
    before = file_hashes(other)
    assert _make_synthetic(["--preset", "tiny", "--out", str(other), "--workers", "1", "--no-progress"]) == 2
    line = _error_line(capsys.readouterr().err)
    assert f"--out {other} already holds files that the generator did not write" in line and "models" in line
    assert file_hashes(other) == before and not (other / ".config.json").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    generate(empty, SynthPreset("none", 0, 0, 0, 0), seed=0, progress=False, log=quiet)  # an empty folder is fine


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _running(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads a process's children from /proc")
@pytest.mark.parametrize("how", ["SIGTERM", "ctrl-c", "SIGKILL"])
def test_a_signal_ends_the_generator_and_its_workers_quietly(tmp_path, how):
    """Issue 26: on SIGTERM make_synthetic.py died at once and its pool workers, left behind,
    printed BrokenPipeError tracebacks; Ctrl-C (SIGINT to the whole process group) printed a
    KeyboardInterrupt traceback per worker. Now: one line, exit 143 or 130, no worker left; after a
    SIGKILL of the generator its workers end too, without a traceback."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    # SIGINT as a terminal leaves it: a test run started in the background of a shell inherits it
    # ignored, and so would the generator (it then ran to the end and exited 0); the cpu preset's
    # thousands of images, so that the signal always comes while images are being written
    proc = subprocess.Popen([sys.executable, str(REPO / "data_scripts" / "make_synthetic.py"), "--preset", "cpu",
                             "--out", str(out), "--workers", "2", "--no-progress"], cwd=REPO, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("train/*/rgb/*.jpg")) and time.monotonic() < deadline:
            time.sleep(0.05)  # the workers are making images
        workers = _children(proc.pid)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)  # what the terminal does
        else:
            proc.send_signal(getattr(signal, how))
        err = proc.communicate(timeout=120)[1]  # its end: every writer of stderr (the workers too) closed it
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert len(workers) >= 2
    assert "Traceback" not in err and "Error" not in err, err
    expected = {"SIGTERM": (143, "make_synthetic.py: terminated (SIGTERM)"), "ctrl-c": (130, "make_synthetic.py: interrupted"),
                "SIGKILL": (-signal.SIGKILL, None)}[how]
    assert proc.returncode == expected[0], err
    if expected[1] is not None:
        assert err.strip() == expected[1]
    deadline = time.monotonic() + 10
    while any(_running(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_running(pid) for pid in workers)
