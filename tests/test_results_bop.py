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


def test_the_recorded_vsd_and_ar_vsd_by_hand(evaluated, synth_root):
    """Each valid record's VSD errors are those of the model rendered at its estimate and at the
    ground truth against the test depth; AR_VSD is the recall over taus and thresholds, in [0, 100]."""
    from sspe.data.depth import render_depth
    from sspe.metrics import VSD_TAUS, VSD_THRESHOLDS, vsd

    result, _ = evaluated["SSPE-ours"]
    assert result.evaluation["vsd"] is True
    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID, load_depth=True)
    mesh, d = ds.model_mesh(OBJ_ID), ds.diameter(OBJ_ID)
    truth = {(ds[i]["scene_id"], ds[i]["im_id"]): ds[i] for i in range(len(ds))}
    taus = [f * d for f in VSD_TAUS]
    for method in result.methods.values():
        checked = 0
        for r in method.per_image:
            if not r.valid:
                assert r.vsd is None
                continue
            if checked < 2:  # two renders each: keep it short
                s = truth[(r.scene_id, r.im_id)]
                R, t = np.reshape(r.R_est, (3, 3)), np.asarray(r.t_est_mm)
                d_est = render_depth(mesh.vertices, mesh.faces, s["K"], R, t, s["depth"].shape)
                d_gt = render_depth(mesh.vertices, mesh.faces, s["K"], s["R"], s["t"], s["depth"].shape)
                assert r.vsd == pytest.approx(vsd(s["depth"], d_est, d_gt, taus, K=s["K"]).tolist())
                checked += 1
            assert len(r.vsd) == 10 and all(0.0 <= e <= 1.0 for e in r.vsd)
        n = method.summary.n_images
        hits = sum(r.vsd is not None and e < th for r in method.per_image for e in r.vsd or [] for th in VSD_THRESHOLDS)
        assert method.summary.ar_vsd == pytest.approx(100 * hits / (n * 10 * 10))
        assert 0.0 <= method.summary.ar_vsd <= 100.0
        s = method.summary
        assert s.ar_bop == pytest.approx((s.ar_vsd + s.ar_mssd + s.ar_mspd) / 3)


def test_ground_truth_poses_have_ar_vsd_100(synth_root):
    """The summary of records whose VSD comes from the ground-truth pose: every instance with a
    visible pixel has VSD 0 at every tau, so AR_VSD is 100 %."""
    from sspe.data.depth import render_depth
    from sspe.metrics import VSD_TAUS, bop_summary, vsd

    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID, load_depth=True, min_visib_fract=0.1)
    mesh, d = ds.model_mesh(OBJ_ID), ds.diameter(OBJ_ID)
    records = []
    for i in range(min(4, len(ds))):
        s = ds[i]
        d_gt = render_depth(mesh.vertices, mesh.faces, s["K"], s["R"], s["t"], s["depth"].shape)
        records.append({"mssd_mm": 0.0, "mspd_px": 0.0,
                        "vsd": vsd(s["depth"], d_gt, d_gt, [f * d for f in VSD_TAUS], K=s["K"]).tolist()})
    assert records
    summary = bop_summary(records, d, ds[0]["image"].shape[1], with_vsd=True)
    assert summary["ar_vsd"] == 100.0 and summary["ar_bop"] == 100.0


def test_no_vsd_and_a_split_without_depth_report_no_ar_vsd(synth_root, tmp_path):
    plain = E.evaluate(MODEL, synth_root, SPLIT, max_images=2, device="cpu", allow_other_model=True, vsd=False)
    assert plain.evaluation["vsd"] is False
    for method in plain.methods.values():
        assert method.summary.ar_vsd is None and method.summary.ar_bop is None
        assert method.summary.ar_mssd is not None and all(r.vsd is None for r in method.per_image)
    assert not E.split_has_depth(tmp_path, SPLIT)
