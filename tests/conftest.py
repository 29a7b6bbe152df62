"""Shared test fixtures.

``tiny_bop_root`` (session scope) builds a tiny BOP dataset once and returns its root ``Path``. Treat it
as read-only; a test that writes into it (e.g. the keypoint cache) takes ``tiny_bop_copy`` instead, a
fresh copy per test. Contents (all ids are BOP ids, lengths in mm):

* ``models/obj_000001.ply``: box 60 x 40 x 30 centred at the origin; ``models/obj_000005.ply``: box
  40 x 40 x 70, listed in ``models_info.json`` with a 180-degree ``symmetries_discrete`` about z (so it
  reads as symmetric). ``models_info.json`` holds the exact diameters (box diagonals), min/size.
* split ``test``, images 80 x 60, ``K = TINY_K`` (fx = fy = 100, cx = 40, cy = 30), depth_scale 0.1:
  - scene 1 (LINEMOD style, ``rgb/*.jpg``): images 0 and 1, one instance of object 1 each;
  - scene 2 (Occlusion LINEMOD style, ``rgb/*.png``): image 2 with objects 1 and 5 side by side; image 7
    with object 5 in front (gt 0), object 1 partly behind it (gt 1) and a second object 1 hidden
    entirely behind it (gt 2, visib_fract 0).
  So split ``test`` has 7 instances: 5 of object 1, 2 of object 5.
* per scene: ``scene_gt.json``, ``scene_camera.json``, ``scene_gt_info.json`` (BOP's fields, string
  keys), ``mask/`` and ``mask_visib/`` pngs from the projected convex hull of each box with painter's
  occlusion (nearer centre first), ``depth/`` uint16 pngs (depth of the visible surface's centre).
* ``test_targets_bop19.json`` listing (scene 1, im 0, obj 1) and (scene 2, im 7, obj 5).

``synth_root`` (session scope) is the tiny synthetic benchmark of ``data_scripts/make_synthetic.py``
(``--preset tiny``), generated once per session into the session's temporary folder.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from PIL import Image

from sspe.data.synthetic import generate

#: The tests that take more than a few seconds each on 2 cores (a book build, a training run, a
#: study's grid, a subprocess per case), by module and by test: ``make test-fast`` (``pytest -m "not
#: slow"``) leaves them out; ``make test``, which CI runs, runs every test. ``--durations=40`` on a
#: full run shows what belongs here.
SLOW_MODULES = ("tests/book/", "tests/test_scripts.py", "tests/test_export.py", "tests/test_train.py",
                "tests/test_evaluate.py", "tests/test_commands.py", "tests/experiments/test_studies.py",
                "tests/experiments/test_field_stats.py", "tests/data/test_synthetic_scenes.py",
                "tests/data/test_custom.py", "tests/data/test_synthetic_camera.py")
SLOW_TESTS = ("tests/experiments/test_head_training.py::test_learning_curve_and_gradient_probes",
              "tests/nn/test_model.py::test_few_steps_reduce_total_loss",
              "tests/data/test_pipeline.py::test_loader_is_deterministic_with_workers",
              "tests/test_bench_model.py::test_quick_run_writes_complete_json",
              "tests/experiments/test_batch_sampler.py::test_statistics_match_the_numpy_sampler",
              "tests/experiments/test_head_training.py::test_shared_batches_equal_separate_training")
_ROOT = Path(__file__).resolve().parent.parent


def pytest_collection_modifyitems(config, items):
    """Mark :data:`SLOW_MODULES` and :data:`SLOW_TESTS` ``slow``."""
    for item in items:
        node = item.nodeid.split("[")[0]
        if node.startswith(SLOW_MODULES) or node in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)

TINY_W, TINY_H = 80, 60
TINY_K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
TINY_DEPTH_SCALE = 0.1
TINY_BOX_EXTENTS = {1: (60.0, 40.0, 30.0), 5: (40.0, 40.0, 70.0)}
_COLOURS = {1: (200, 40, 40), 5: (40, 190, 60)}


def _rotation(axis, angle_deg: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis) * np.deg2rad(angle_deg))
    return R


# scene id -> (rgb suffix, {im_id: [(obj_id, R, t_mm), ...]})
_SCENES = {
    1: (".jpg", {
        0: [(1, _rotation([1, 0, 0], 20), [0.0, 0.0, 400.0])],
        1: [(1, _rotation([0.3, 1, 0.2], 55), [10.0, -5.0, 420.0])],
    }),
    2: (".png", {
        2: [
            (1, _rotation([0, 0, 1], 10), [-60.0, 0.0, 450.0]),
            (5, _rotation([1, 1, 0], 25), [70.0, 5.0, 450.0]),
        ],
        7: [
            (5, _rotation([0, 1, 0], 15), [0.0, 0.0, 350.0]),
            (1, _rotation([1, 0, 1], 30), [45.0, 10.0, 500.0]),
            (1, np.eye(3), [0.0, 0.0, 1500.0]),
        ],
    }),
}


def _silhouette(extents, R, t) -> np.ndarray:
    """(H, W) bool: filled convex hull of the projected box corners."""
    corners = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in extents], indexing="ij")).reshape(3, -1).T
    cam = corners @ R.T + np.asarray(t)  # (8, 3) camera frame, mm
    uv = (cam @ TINY_K.T)[:, :2] / cam[:, 2:3]  # (8, 2) pixels
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    mask = np.zeros((TINY_H, TINY_W), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def _write_models(models: Path) -> None:
    models.mkdir(parents=True)
    info = {}
    for oid, extents in TINY_BOX_EXTENTS.items():
        trimesh.creation.box(extents=extents).export(models / f"obj_{oid:06d}.ply")
        entry = {
            "diameter": float(np.linalg.norm(extents)),
            "min_x": -extents[0] / 2, "min_y": -extents[1] / 2, "min_z": -extents[2] / 2,
            "size_x": extents[0], "size_y": extents[1], "size_z": extents[2],
        }
        if oid == 5:
            entry["symmetries_discrete"] = [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]
        info[str(oid)] = entry
    (models / "models_info.json").write_text(json.dumps(info, indent=1))


def _write_scene(scene_dir: Path, suffix: str, images: dict, rng: np.random.Generator) -> None:
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene_dir / sub).mkdir(parents=True)
    scene_gt, scene_camera, scene_info = {}, {}, {}
    for im_id, instances in images.items():
        rgb = rng.integers(90, 140, size=(TINY_H, TINY_W, 3)).astype(np.uint8)
        depth = np.zeros((TINY_H, TINY_W), np.uint16)
        occupied = np.zeros((TINY_H, TINY_W), bool)
        masks = {}
        for gt_id in sorted(range(len(instances)), key=lambda g: instances[g][2][2]):  # near first
            oid, R, t = instances[gt_id]
            full = _silhouette(TINY_BOX_EXTENTS[oid], R, t)
            visible = full & ~occupied
            occupied |= full
            rgb[visible] = _COLOURS[oid]
            depth[visible] = int(round(t[2] / TINY_DEPTH_SCALE))
            masks[gt_id] = (full, visible)
        scene_gt[str(im_id)], scene_info[str(im_id)] = [], []
        for gt_id, (oid, R, t) in enumerate(instances):
            full, visible = masks[gt_id]
            for sub, m in (("mask", full), ("mask_visib", visible)):
                png = scene_dir / sub / f"{im_id:06d}_{gt_id:06d}.png"
                Image.fromarray(m.astype(np.uint8) * 255).save(png)
            scene_gt[str(im_id)].append({
                "cam_R_m2c": np.asarray(R).reshape(-1).tolist(), "cam_t_m2c": list(map(float, t)),
                "obj_id": oid,
            })
            n_all, n_visib = int(full.sum()), int(visible.sum())
            scene_info[str(im_id)].append({
                "bbox_obj": _bbox(full), "bbox_visib": _bbox(visible), "px_count_all": n_all,
                "px_count_valid": n_all, "px_count_visib": n_visib, "visib_fract": n_visib / n_all,
            })
        scene_camera[str(im_id)] = {"cam_K": TINY_K.reshape(-1).tolist(), "depth_scale": TINY_DEPTH_SCALE}
        Image.fromarray(rgb).save(scene_dir / "rgb" / f"{im_id:06d}{suffix}")
        Image.fromarray(depth).save(scene_dir / "depth" / f"{im_id:06d}.png")
    for name, data in (("scene_gt", scene_gt), ("scene_camera", scene_camera), ("scene_gt_info", scene_info)):
        (scene_dir / f"{name}.json").write_text(json.dumps(data, indent=1))


@pytest.fixture(scope="session")
def tiny_bop_root(tmp_path_factory) -> Path:
    """Root of the tiny BOP dataset described in this module's docstring (read-only by convention)."""
    root = tmp_path_factory.mktemp("tiny_bop") / "tiny"
    rng = np.random.default_rng(0)
    _write_models(root / "models")
    for scene_id, (suffix, images) in _SCENES.items():
        _write_scene(root / "test" / f"{scene_id:06d}", suffix, images, rng)
    targets = [
        {"im_id": 0, "inst_count": 1, "obj_id": 1, "scene_id": 1},
        {"im_id": 7, "inst_count": 1, "obj_id": 5, "scene_id": 2},
    ]
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    (root / "camera.json").write_text(json.dumps({
        "cx": 40.0, "cy": 30.0, "fx": 100.0, "fy": 100.0, "depth_scale": TINY_DEPTH_SCALE,
        "width": TINY_W, "height": TINY_H,
    }))
    return root


@pytest.fixture
def tiny_bop_copy(tiny_bop_root, tmp_path) -> Path:
    """A fresh, writable copy of ``tiny_bop_root`` for tests that modify the dataset."""
    return Path(shutil.copytree(tiny_bop_root, tmp_path / "tiny"))


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """The tiny synthetic benchmark, generated once per session (a no-op when already complete)."""
    root = tmp_path_factory.getbasetemp() / "synth_tiny"
    generate(root, "tiny", seed=0, workers=1, progress=False, log=lambda *a: None)
    return root
