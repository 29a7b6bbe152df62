"""Tests of sspe.predict: the shipped model on images of the tiny benchmark gives the evaluation's
poses; folders, the overlay (checked against a hand projection), cameras, and bad input (exit 2)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sspe import evaluate as E
from sspe import predict as P
from sspe.data.bop import BopDataset
from sspe.data.bop_files import read_image

MODEL = Path(__file__).resolve().parents[1] / "book" / "models" / "holepuncher_SSPE-ours.pt"
SPLIT, OBJ_ID = "test_lmo", 12


@pytest.fixture(scope="module")
def first(synth_root):
    """The split's first instance of the object: its image file, scene camera file and im_id."""
    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)
    s = ds.samples[0]
    return ds.image_path(s.scene_id, s.im_id), ds.split_dir / f"{s.scene_id:06d}" / "scene_camera.json", s.im_id


def _run(argv, capsys):
    code = P.main([str(a) for a in argv] + ["--threads", "1", "--device", "cpu", "--no-progress"])
    return code, capsys.readouterr()


def test_the_pose_is_the_evaluations(synth_root, first, tmp_path, capsys):
    image, camera, im_id = first
    out, overlay = tmp_path / "pose.json", tmp_path / "overlay.png"
    code, io = _run(["--checkpoint", MODEL, "--image", image, "--camera", camera, "--out", out, "--overlay", overlay,
                     "--object", "holepuncher"], capsys)
    assert code == 0, io.err
    payload = json.loads(out.read_text())
    (entry,) = payload["images"]
    assert (payload["object"], payload["obj_id"], payload["variant"]) == ("holepuncher", OBJ_ID, "SSPE-ours")
    with open(camera) as f:
        assert np.array_equal(entry["K"], np.reshape(json.load(f)[str(im_id)]["cam_K"], (3, 3)))
    ev = E.evaluate(MODEL, synth_root, SPLIT, max_images=1, device="cpu", allow_other_model=True)
    assert set(entry["methods"]) == set(ev.methods) == {"SSPE-ours", "voting"}
    for name, method in ev.methods.items():
        (record,) = method.per_image
        mine = entry["methods"][name]
        assert mine["valid"] == record.valid
        if record.valid:
            assert np.allclose(np.reshape(record.R_est, (3, 3)), mine["R"], atol=1e-6)
            assert np.allclose(record.t_est_mm, mine["t_mm"], atol=1e-4)
        assert entry["score"] == pytest.approx(record.score, abs=1e-6)
    rgb, drawn = read_image(image, "RGB"), read_image(overlay, "RGB")
    assert drawn.shape == rgb.shape and (drawn != rgb).any(axis=2).sum() > 100
    assert "SSPE-ours" in io.out and "voting" in io.out


def test_a_folder_gives_each_image_its_own_pose(synth_root, first, tmp_path, capsys):
    image, _, _ = first
    ds = BopDataset(synth_root, "test_lm", obj_id=OBJ_ID)
    folder = tmp_path / "images"
    folder.mkdir()
    shutil.copy(image, folder / "a.png")
    shutil.copy(ds.image_path(ds.samples[0].scene_id, ds.samples[0].im_id), folder / "b.png")
    (folder / "notes.txt").write_text("not an image")
    K = "572.4114,573.57043,325.2611,242.04899"
    code, io = _run(["--checkpoint", MODEL, "--image", folder, "--K", K, "--out", tmp_path / "all.json",
                     "--overlay", tmp_path / "drawn"], capsys)
    assert code == 0, io.err
    entries = json.loads((tmp_path / "all.json").read_text())["images"]
    assert [Path(e["image"]).name for e in entries] == ["a.png", "b.png"]
    assert sorted(p.name for p in (tmp_path / "drawn").iterdir()) == [".lock", "a.png", "b.png"]  # its owner's lock
    code, _ = _run(["--checkpoint", MODEL, "--image", folder / "b.png", "--K", K, "--out", tmp_path / "b.json"], capsys)
    alone = json.loads((tmp_path / "b.json").read_text())["images"][0]
    assert alone["methods"]["SSPE-ours"]["R"] == entries[1]["methods"]["SSPE-ours"]["R"]  # independent of the folder


def test_the_overlay_draws_the_projected_box_and_keypoints():
    fx, cx, cy = 400.0, 200.0, 150.0  # the box lands right of the legend
    K = np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])
    corners = np.array([[x, y, z] for x in (-10.0, 10.0) for y in (-8.0, 8.0) for z in (-5.0, 5.0)])
    kpts = np.array([[0.0, 0.0, 0.0]])
    R, t = np.eye(3), np.array([0.0, 0.0, 200.0])
    image = np.zeros((240, 320, 3), np.uint8)
    out = P.draw_overlay(image, K, corners, kpts, {"a": (R, t), "b": None})
    assert out.shape == image.shape and not image.any()  # a new array

    def pixel(p):  # by hand: u = fx x / z + cx
        return out[int(round(fx * p[1] / (p[2] + t[2]) + cy)), int(round(fx * p[0] / (p[2] + t[2]) + cx))]

    for c in corners:
        r, g, b = pixel(c)  # the first method's colour, magenta (anti-aliased)
        assert r > 128 and b > 128 and g < 64, (c, r, g, b)
    assert (out[150, 200] == [255, 0, 255]).all()  # the keypoint at the principal point, filled
    r, g, b = pixel((corners[0] + corners[4]) / 2)  # the edge from corner 0 to 4 (along x) passes its midpoint
    assert r > 128 and b > 128 and g < 64
    assert not out[100:200, 240:].any()  # nothing beyond the box


def test_cameras(tmp_path):
    assert np.array_equal(P.parse_K("1,2,3,4"), [[1, 0, 3], [0, 2, 4], [0, 0, 1]])
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 500.0, "fy": 501.0, "cx": 320.0, "cy": 240.0}))
    assert P.read_camera(tmp_path / "camera.json")[1, 1] == 501.0
    scene = {"3": {"cam_K": [500, 0, 320, 0, 500, 240, 0, 0, 1]}, "4": {"cam_K": [600, 0, 320, 0, 600, 240, 0, 0, 1]}}
    (tmp_path / "scene_camera.json").write_text(json.dumps(scene))
    assert P.read_camera(tmp_path / "scene_camera.json", image=tmp_path / "000004.png")[0, 0] == 600
    assert P.read_camera(tmp_path / "scene_camera.json", im_id=3, image=tmp_path / "000004.png")[0, 0] == 500
    with pytest.raises(ValueError, match="--im-id"):
        P.read_camera(tmp_path / "scene_camera.json", image=tmp_path / "x.png")
    with pytest.raises(ValueError, match="--im-id 9"):
        P.read_camera(tmp_path / "scene_camera.json", im_id=9)
    with pytest.raises(ValueError, match="principal point"):
        P.check_K(P.parse_K("500,500,700,240"), (480, 640), "--K")


def test_bad_input_is_one_line_and_exit_2(first, tmp_path, capsys):
    image, camera, _ = first
    K = "572.4,573.6,325.3,242.0"
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG not really")
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [
        (["--image", broken, "--K", K], str(broken)),
        (["--image", image, "--K", "0,573.6,325.3,242.0"], "--K"),
        (["--image", image, "--K", "1,2,3"], "--K"),
        (["--image", image, "--K", K, "--object", "ape"], "--object ape"),
        (["--image", tmp_path / "missing.png", "--K", K], "missing.png"),
        (["--image", empty, "--K", K, "--object", "12"], "without image files"),
        (["--image", image, "--camera", camera, "--im-id", "99999"], "--im-id 99999"),
        (["--image", image, "--K", K, "--out", tmp_path / "no" / "such" / "p.json"], "--out"),
    ]
    for argv, named in cases:
        code, io = _run(["--checkpoint", MODEL, *argv], capsys)
        assert code == 2, (argv, io.err)
        assert io.err.startswith("python -m sspe.predict: error:") and named in io.err, io.err
        assert len(io.err.strip().splitlines()) == 1
    code, io = _run(["--checkpoint", tmp_path / "none.pt", "--image", image, "--K", K], capsys)
    assert code == 2 and "none.pt" in io.err
    with pytest.raises(SystemExit) as exit_:  # the camera twice: argparse's error
        P.main(["--checkpoint", str(MODEL), "--image", str(image), "--K", K, "--camera", str(camera)])
    assert exit_.value.code == 2
