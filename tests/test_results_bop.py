"""Tests of sspe.results.bop and sspe.evaluate's BOP measures: the CSV read back with the csv module,
one row per estimate, the poses and errors of the evaluation recomputed by hand."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sspe import evaluate as E
from sspe.data.bop import BopDataset
from sspe.results import BOP_COLUMNS, bop_rows, load_results

MODEL = Path(__file__).resolve().parents[1] / "book" / "models" / "holepuncher_SSPE-ours.pt"
SPLIT, OBJ_ID = "test_lmo", 12


@pytest.fixture(scope="module")
def evaluated(synth_root, tmp_path_factory):
    """The shipped model on the tiny benchmark's test_lmo, twice: {method: (results file, its BOP CSV)}."""
    out = tmp_path_factory.mktemp("bop")
    base = ["--checkpoint", str(MODEL), "--data", str(synth_root), "--split", SPLIT, "--threads", "1",
            "--device", "cpu", "--allow-other-model"]
    assert E.main(base + ["--out", str(out / "r.json"), "--bop-csv", str(out / "head.csv")]) == 0
    assert E.main(base + ["--out", str(out / "v.json"), "--bop-csv", str(out / "voting.csv"),
                          "--bop-method", "voting"]) == 0
    return {"SSPE-ours": (load_results(out / "r.json"), out / "head.csv"),
            "voting": (load_results(out / "v.json"), out / "voting.csv")}


def _read(path):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return reader.fieldnames, list(reader)


def test_the_csv_holds_one_row_per_estimate_with_the_evaluations_pose(evaluated):
    for name, (result, path) in evaluated.items():
        header, rows = _read(path)
        assert tuple(header) == BOP_COLUMNS == ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
        valid = [r for r in result.methods[name].per_image if r.valid]
        assert len(rows) == len(valid) > 0
        for row, record in zip(rows, valid):
            assert (int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"])) == (record.scene_id, record.im_id, OBJ_ID)
            R = np.array([float(v) for v in row["R"].split(" ")]).reshape(3, 3)
            t = np.array([float(v) for v in row["t"].split(" ")])
            assert np.array_equal(R.reshape(-1), record.R_est) and np.array_equal(t, record.t_est_mm)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and 0 < t[2] < 1e4  # a rotation, t in mm
            parts = record.extra
            key = "time_head_s" if name != "voting" else "time_voting_s"
            assert float(row["time"]) == pytest.approx(parts["time_prep_s"] + parts["time_network_s"] + parts[key])
            assert 0.0 <= float(row["score"]) <= 1.0 and float(row["score"]) == record.score


def test_the_recorded_bop_errors_and_recalls_by_hand(evaluated, synth_root):
    result, _ = evaluated["SSPE-ours"]
    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)
    points, d = ds.model_points(OBJ_ID), ds.diameter(OBJ_ID)
    assert not ds.is_symmetric(OBJ_ID)  # the identity is its only symmetry: MSSD is the largest point distance
    truth = {(ds[i]["scene_id"], ds[i]["im_id"]): ds[i] for i in range(len(ds))}
    for method in result.methods.values():
        for r in method.per_image:
            if not r.valid:
                assert r.mssd_mm is None and r.R_est is None
                continue
            s = truth[(r.scene_id, r.im_id)]
            R, t = np.reshape(r.R_est, (3, 3)), np.asarray(r.t_est_mm)
            est, gt = points @ R.T + t, points @ s["R"].T + s["t"]
            assert r.mssd_mm == pytest.approx(np.linalg.norm(est - gt, axis=1).max())
            uv = lambda X: (X @ s["K"].T)[:, :2] / (X @ s["K"].T)[:, 2:]  # noqa: E731
            assert r.mspd_px == pytest.approx(np.linalg.norm(uv(est) - uv(gt), axis=1).max())
        n = method.summary.n_images
        width = truth[next(iter(truth))]["image"].shape[1]
        mssd = [np.inf if r.mssd_mm is None else r.mssd_mm for r in method.per_image]
        mspd = [np.inf if r.mspd_px is None else r.mspd_px for r in method.per_image]
        ar_mssd = 100 * sum(e < k * 0.05 * d for k in range(1, 11) for e in mssd) / (10 * n)
        ar_mspd = 100 * sum(e < 5 * k * width / 640 for k in range(1, 11) for e in mspd) / (10 * n)
        assert method.summary.ar_mssd == pytest.approx(ar_mssd)
        assert method.summary.ar_mspd == pytest.approx(ar_mspd)
        assert method.summary.ar_mssd_mspd == pytest.approx((ar_mssd + ar_mspd) / 2)


def test_records_without_estimates_are_refused(evaluated):
    result, _ = evaluated["SSPE-ours"]
    name = "SSPE-ours"
    method = result.methods[name]
    old = [dataclasses.replace(r, R_est=None, t_est_mm=None) for r in method.per_image]  # a file from before
    stale = dataclasses.replace(result, methods={name: dataclasses.replace(method, per_image=tuple(old))})
    with pytest.raises(ValueError, match="no estimate"):
        bop_rows(stale)
    with pytest.raises(ValueError, match="--bop-method 'other'"):
        bop_rows(result, "other")


def test_a_misspelt_method_fails_before_the_evaluation(synth_root, tmp_path, capsys):
    argv = ["--checkpoint", str(MODEL), "--data", str(synth_root), "--split", SPLIT, "--out", str(tmp_path / "r.json"),
            "--bop-csv", str(tmp_path / "b.csv"), "--bop-method", "PVNet"]
    assert E.main(argv) == 2
    err = capsys.readouterr().err
    assert "--bop-method 'PVNet'" in err and not (tmp_path / "r.json").exists()
    argv[argv.index("--bop-csv") + 1] = str(tmp_path / "no" / "b.csv")
    assert E.main(argv[:-2]) == 2 and "--bop-csv" in capsys.readouterr().err
