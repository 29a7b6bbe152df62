"""Tests of a user's own object: mesh files written here (OBJ with a texture, PLY with vertex colours and
a loose part, STL in metres) through loading, benchmark generation, the BOP reader, a few training
steps and an evaluation; bad meshes; names and symmetries."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from sspe.data.bop import BopDataset
from sspe.data.bop_files import object_names, read_mask, resolve_object
from sspe.data.synthetic import raster
from sspe.data.synthetic.custom import DISTRACTOR_ID_OFFSET, custom_spec, load_custom_object, symmetry_entry
from sspe.data.synthetic.generate import generate
from sspe.data.synthetic.writer import read_ply
from tests.data import mesh_files

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("meshes")
    return {"obj": mesh_files.textured_obj(folder / "obj"), "ply": mesh_files.coloured_ply(folder / "ply"),
            "stl": mesh_files.stl_in_metres(folder / "stl")}


# --------------------------------------------------------------------------- loading
def test_a_textured_obj_keeps_its_texture_as_vertex_colours(meshes):
    obj = load_custom_object(meshes["obj"])
    assert obj.name == "box" and obj.obj_id == 1
    assert obj.diameter == pytest.approx(np.sqrt(120**2 + 80**2 + 60**2), rel=1e-6)  # the box's diagonal
    assert np.allclose(obj.vertices.min(0), [-60, -40, -30]) and np.allclose(obj.vertices.max(0), [60, 40, 30])
    # each face shows its own texture colour: a vertex inside face k (not on an edge) has FACE_COLOURS[k]
    for k, (axis, sign) in enumerate(mesh_files._BOX_FACES):
        half = np.array([60.0, 40, 30])
        on_face = np.isclose(obj.vertices[:, axis], sign * half[axis])
        others = [a for a in range(3) if a != axis]
        inner = on_face & np.all(np.abs(obj.vertices[:, others]) < 0.9 * half[others], axis=1)
        assert inner.sum() > 10
        assert np.all(obj.colors[inner] == mesh_files.FACE_COLOURS[k]), k
    longest = np.linalg.norm(obj.vertices[obj.faces] - np.roll(obj.vertices[obj.faces], 1, axis=1), axis=2).max()
    assert longest <= 0.02 * obj.diameter + 1e-6  # split finely enough to carry the texture


def test_a_ply_with_a_loose_part_and_unused_vertices(meshes):
    obj = load_custom_object(meshes["ply"])
    assert len(obj.vertices) == 24 * 2 + 2 + 4  # the cylinder's and the flap's; the two unused ones dropped
    assert len(obj.faces) == 4 * 24 + 2 + 1  # sides and caps, the flap, the duplicate: every face kept
    pts = obj.vertices
    brute = max(np.linalg.norm(p - q) for p in pts for q in pts)
    assert obj.diameter == pytest.approx(brute, rel=1e-9) and obj.diameter < 200  # not the unused vertices' 1700
    colours = {tuple(c) for c in obj.colors}
    assert colours == {(220, 30, 30), (30, 30, 220), (200, 200, 200)}


def test_units_and_diameter_scale_an_stl(meshes):
    metres = load_custom_object(meshes["stl"], units="m")
    assert 150.0 < metres.diameter < 250.0 and {tuple(c) for c in metres.colors} == {(180, 180, 180)}
    scaled = load_custom_object(meshes["stl"], diameter_mm=120.0)
    assert scaled.diameter == pytest.approx(120.0, rel=1e-5)
    with pytest.raises(ValueError, match=r"bracket\.stl: a diameter of 0\.196.* --mesh-units"):
        load_custom_object(meshes["stl"])  # read as mm it is 0.2 mm across


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("case,match", [
    ("empty", "is empty"),
    ("garbage", "cannot read a mesh|no faces|no triangle mesh"),
    ("points", "no faces|no triangle mesh"),
    ("line", "degenerate extent"),
    ("missing", "no such mesh file"),
])
def test_bad_meshes_are_refused_naming_the_file(tmp_path, case, match):
    files = {
        "empty": lambda: _write(tmp_path / "empty.ply", ""),
        "garbage": lambda: _write(tmp_path / "garbage.obj", "this is not a mesh\n\x00\x01"),
        "points": lambda: _write(tmp_path / "points.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                 "property float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"),
        "line": lambda: _write(tmp_path / "line.obj", "v 0 0 0\nv 50 0 0\nv 100 0 0\nf 1 2 3\n"),
        "missing": lambda: tmp_path / "missing.stl",
    }
    path = files[case]()
    with pytest.raises(ValueError, match=match) as err:
        load_custom_object(path)
    assert str(path) in str(err.value)


def test_the_command_line_gives_exit_2_naming_a_bad_mesh(tmp_path):
    bad = _write(tmp_path / "broken.ply", "ply\nformat ascii 1.0\nelement vertex 2\nend_header\n")
    out = subprocess.run([sys.executable, str(ROOT / "data_scripts" / "make_synthetic.py"), "--preset", "tiny",
                          "--mesh", str(bad), "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert out.returncode == 2 and str(bad) in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "out").exists()  # refused before anything is written
    big = _write(tmp_path / "big.obj", "v 0 0 0\nv 5 0 0\nv 0 5 0\nv 0 0 5\nf 1 2 3\nf 1 2 4\n")
    out = subprocess.run([sys.executable, str(ROOT / "data_scripts" / "make_synthetic.py"), "--preset", "tiny",
                          "--mesh", str(big), "--mesh-units", "m", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "big.obj" in out.stderr and "--diameter-mm" in out.stderr


def test_declared_symmetries_are_written_as_bop_does():
    half = np.array(symmetry_entry("half-turn-z")["symmetries_discrete"][0]).reshape(4, 4)
    assert np.allclose(half, np.diag([-1.0, -1.0, 1.0, 1.0]))
    assert symmetry_entry("continuous-z") == {"symmetries_continuous": [{"axis": [0.0, 0.0, 1.0],
                                                                         "offset": [0.0, 0.0, 0.0]}]}
    assert symmetry_entry("none") == {}
    with pytest.raises(ValueError, match="symmetry"):
        symmetry_entry("spherical")


# --------------------------------------------------------------------------- the benchmark
@pytest.fixture(scope="module")
def benchmarks(meshes, tmp_path_factory):
    """The tiny benchmark of each mesh (the STL in metres, declared symmetric about z)."""
    out = {}
    options = {"obj": {}, "ply": {"name": "Flask", "obj_id": 7}, "stl": {"units": "m", "symmetry": "half-turn-z"}}
    for key, path in meshes.items():
        root = tmp_path_factory.mktemp(f"bench_{key}")
        generate(root, "tiny", workers=1, progress=False, log=lambda *_: None,
                 custom=custom_spec(path, **options[key]))
        out[key] = root
    return out


@pytest.mark.parametrize("key,name,oid", [("obj", "box", 1), ("ply", "Flask", 7), ("stl", "bracket", 1)])
def test_the_benchmark_reads_with_bop_conventions(benchmarks, key, name, oid):
    root = benchmarks[key]
    assert object_names(root) == {oid: name} and resolve_object(root, name.lower()) == (oid, name)
    info = json.loads((root / "models" / "models_info.json").read_text())
    assert list(info) == [str(oid)]  # only the object is a BOP model; the stand-ins are distractors
    v, _, _ = read_ply(root / "models" / f"obj_{oid:06d}.ply")
    hull = v[ConvexHull(v).vertices]
    brute = np.max(np.linalg.norm(hull[:, None] - hull[None], axis=2))  # max vertex distance, mm
    assert info[str(oid)]["diameter"] == pytest.approx(brute, rel=1e-9)
    assert np.allclose((v.min(0) + v.max(0)) / 2, 0, atol=1e-3)  # bounding-box centred
    assert len(list((root / "distractors").glob("obj_*.ply"))) == 8
    for split in ("train", "test_lm", "test_lmo"):
        ds = BopDataset(root, split, obj_id=name)
        assert len(ds) > 0 and ds.annotated_obj_ids == (oid,)
        for scene in (root / split).iterdir():
            gt = json.loads((scene / "scene_gt.json").read_text())
            assert all(len(g) == 1 and g[0]["obj_id"] == oid for g in gt.values())  # one annotated instance
    faces = np.asarray(trimesh.load(root / "models" / f"obj_{oid:06d}.ply", process=False).faces)
    ds = BopDataset(root, "test_lm", obj_id=oid)
    for i in range(len(ds)):
        s = ds[i]
        cam = v @ s["R"].T + s["t"]  # both windings: an open part is seen from either side
        sil = raster.coverage(cam, faces, s["K"], 640, 480) | raster.coverage(cam, faces[:, ::-1], s["K"], 640, 480)
        scene = root / "test_lm" / f"{s['scene_id']:06d}"
        full = read_mask(scene / "mask" / f"{s['im_id']:06d}_{s['gt_id']:06d}.png")
        visible = read_mask(scene / "mask_visib" / f"{s['im_id']:06d}_{s['gt_id']:06d}.png")
        assert np.array_equal(visible, s["mask"]) and not (visible & ~full).any()
        assert (full & sil).sum() / (full | sil).sum() > 0.95, (key, i)  # the silhouette under the GT pose
    symmetric = BopDataset(root, "test_lm").is_symmetric(oid)
    assert symmetric == (key == "stl")


@pytest.mark.parametrize("key,given,name,oid", [("obj", "box", "box", 1), ("ply", "flask", "Flask", 7),
                                                 ("stl", "1", "bracket", 1)])
def test_train_and_evaluate_on_a_custom_benchmark(benchmarks, tmp_path, key, given, name, oid):
    from sspe import evaluate, train
    from sspe.results import load_results

    root = benchmarks[key]
    run = tmp_path / "run"
    assert train.main(["--preset", "tiny", "--variant", "SSPE-ours", "--object", given, "--data", str(root),
                       "--out", str(run), "--threads", "1"]) == 0
    record = json.loads((run / "run.json").read_text())
    assert record["object"] == name and record["obj_id"] == oid
    out = tmp_path / "eval.json"
    assert evaluate.main(["--checkpoint", str(run / "last.pt"), "--data", str(root), "--split", "test_lmo",
                          "--out", str(out), "--threads", "1"]) == 0
    results = load_results(out)
    assert results.object == name and results.obj_id == oid
    assert results.methods["voting"].summary.metric == ("ADD-S" if key == "stl" else "ADD")
    assert train.main(["--preset", "tiny", "--variant", "SSPE-ours", "--object", "ape", "--data", str(root),
                       "--out", str(tmp_path / "other")]) == 2  # no LINEMOD names in a named dataset


def test_the_default_benchmark_has_no_distractor_and_linemod_names(tiny_bop_root):
    names = object_names(tiny_bop_root)
    assert names.get(1) == "ape" and resolve_object(tiny_bop_root, "ape") == (1, "ape")
    with pytest.raises(ValueError, match="unknown object 'teapot'"):
        resolve_object(tiny_bop_root, "teapot")
    assert DISTRACTOR_ID_OFFSET > 30  # above every BOP dataset's object ids


def test_a_bop_dataset_with_other_ids_goes_by_id(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    (models / "models_info.json").write_text(json.dumps({"5": {"diameter": 100.0}, "27": {"diameter": 80.0}}))
    assert object_names(tmp_path) == {}  # T-LESS-like ids: LINEMOD's names would be wrong
    assert resolve_object(tmp_path, "27") == (27, "27") and resolve_object(tmp_path, 5) == (5, "5")
    with pytest.raises(ValueError, match="give the object's id"):
        resolve_object(tmp_path, "can")
    (models / "names.json").write_text(json.dumps({"27": "bracket"}))
    assert resolve_object(tmp_path, "Bracket") == (27, "bracket")
    (models / "names.json").write_text(json.dumps({"27": "12"}))
    with pytest.raises(ValueError, match="names.json: object 27"):
        object_names(tmp_path)
