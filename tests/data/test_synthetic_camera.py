"""Tests of sspe.data.synthetic.camera and make_synthetic.py --camera: a tiny benchmark rendered with
another camera carries that K in its files, and its view distances follow the focal length."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

from sspe.data.bop import BopDataset
from sspe.data.bop_files import read_image
from sspe.data.linemod import LINEMOD_K
from sspe.data.synthetic.camera import LINEMOD_CAMERA, camera_K, camera_spec, focal_scale
from sspe.data.synthetic.generate import generate

REPO = Path(__file__).resolve().parents[2]
CAMERA = "300,310,165,118,320,240"  # fx, fy, cx, cy, W, H: half LINEMOD's size, a shorter lens
K = np.array([[300.0, 0.0, 165.0], [0.0, 310.0, 118.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def script():
    return runpy.run_path(str(REPO / "data_scripts" / "make_synthetic.py"), run_name="make_synthetic")["main"]


@pytest.fixture(scope="module")
def other(script, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camera") / "synth"
    assert script(["--preset", "tiny", "--out", str(out), "--workers", "1", "--no-progress", "--camera", CAMERA]) == 0
    return out


def test_camera_spec_reads_and_checks():
    assert camera_spec(CAMERA) == {"fx": 300.0, "fy": 310.0, "cx": 165.0, "cy": 118.0, "width": 320, "height": 240}
    assert camera_spec(None) is None and camera_spec(camera_spec(CAMERA)) == camera_spec(CAMERA)
    assert np.array_equal(camera_K(camera_spec(CAMERA)), K) and np.array_equal(camera_K(None), LINEMOD_K)
    assert focal_scale(None) == 1.0
    assert focal_scale(camera_spec(CAMERA)) == pytest.approx(610.0 / (LINEMOD_K[0, 0] + LINEMOD_K[1, 1]))
    for bad, what in [("300,310,165,118,320", "six numbers"), ("0,310,165,118,320,240", "focal"),
                      ("300,310,400,118,320,240", "principal point"), ("300,310,165,118,320.5,240", "whole"),
                      ("300,310,165,118,32,24", "whole"), ({"fx": 1.0}, "missing")]:
        with pytest.raises(ValueError, match=what) as err:
            camera_spec(bad)
        assert "--camera" in str(err.value)


def test_the_files_carry_the_camera(other):
    camera = json.loads((other / "camera.json").read_text())
    assert {k: camera[k] for k in ("fx", "fy", "cx", "cy", "width", "height")} == camera_spec(CAMERA)
    for split in ("train", "test_lm", "test_lmo"):
        scenes = sorted((other / split).iterdir())
        assert scenes
        for scene in scenes:
            entries = json.loads((scene / "scene_camera.json").read_text())
            assert entries and all(np.array_equal(np.reshape(e["cam_K"], (3, 3)), K) for e in entries.values())
            first = sorted((scene / "rgb").iterdir())[0]
            assert read_image(first).shape[:2] == (240, 320)
    ds = BopDataset(other, "test_lm")
    assert np.array_equal(ds[0]["K"], K) and ds[0]["mask"].shape == (240, 320) and ds[0]["mask"].any()
    summary = json.loads((other / ".complete").read_text())
    assert summary["camera"] == camera_spec(CAMERA)


def test_view_distances_follow_the_focal_length(other, synth_root):
    """A single-object training image draws its distance first, with the same random numbers
    whatever the camera: |t| scales by the focal length ratio exactly."""
    scale = focal_scale(camera_spec(CAMERA))
    for scene in ("000001", "000012"):
        new = json.loads((other / "train" / scene / "scene_gt.json").read_text())
        old = json.loads((synth_root / "train" / scene / "scene_gt.json").read_text())
        assert new.keys() == old.keys()
        for im in new:
            d_new, d_old = (np.linalg.norm(x[im][0]["cam_t_m2c"]) for x in (new, old))
            assert d_new == pytest.approx(d_old * scale, rel=1e-5)


def test_another_camera_on_the_same_output_is_refused(other, tmp_path, script, capsys):
    with pytest.raises(ValueError, match="camera"):
        generate(other, "tiny", workers=1, progress=False, log=lambda *a: None)  # LINEMOD's camera now
    assert script(["--preset", "tiny", "--out", str(other), "--no-progress", "--camera", CAMERA]) == 0  # the same
    assert "already complete" in capsys.readouterr().out
    (tmp_path / "camera.json").write_text(json.dumps({**LINEMOD_CAMERA, "fx": 0.0}))
    assert script(["--preset", "tiny", "--out", str(tmp_path / "x"), "--camera", str(tmp_path / "camera.json")]) == 2
    err = capsys.readouterr().err
    assert "--camera" in err and "focal" in err
    assert script(["--preset", "tiny", "--out", str(tmp_path / "y"), "--camera", "1,2,3"]) == 2
    assert "--camera" in capsys.readouterr().err
