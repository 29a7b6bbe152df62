"""Tests of sspe.evaluate on the tiny synthetic benchmark: results files, metrics, failures, bad input."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sspe import evaluate as E
from sspe import metrics, train
from sspe.data.bop import BopDataset
from sspe.data.linemod import DIAMETERS_PVNET_CM
from sspe.results import load_results, validate_results

OBJECT, OBJ_ID, SPLIT = "holepuncher", 12, "test_lmo"


def _train(root, out, variant="SSPE-ours"):
    argv = ["--preset", "tiny", "--variant", variant, "--object", OBJECT, "--data", str(root), "--out", str(out),
            "--threads", "1"]
    assert train.main(argv) == 0
    return out / "last.pt"


@pytest.fixture(scope="module")
def checkpoint(synth_root, tmp_path_factory):
    return _train(synth_root, tmp_path_factory.mktemp("eval_run"))


def test_cli_writes_a_valid_results_file(synth_root, checkpoint, tmp_path):
    out = tmp_path / "res" / "r.json"
    cmd = [sys.executable, "-m", "sspe.evaluate", "--checkpoint", str(checkpoint), "--data", str(synth_root),
           "--split", SPLIT, "--out", str(out), "--threads", "1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    r = load_results(out)  # validates against sspe.results' schema
    assert set(r.methods) == {"SSPE-ours", "voting"}
    assert (r.variant, r.object, r.obj_id, r.split, r.dataset) == (
        "SSPE-ours", OBJECT, OBJ_ID, SPLIT, "synthetic-tiny")
    n = len(BopDataset(synth_root, SPLIT, obj_id=OBJ_ID))
    assert r.provenance.command.startswith("python -m sspe.evaluate --checkpoint")
    assert r.provenance.wall_time_s > 0 and r.config["preset"] == "tiny"
    for name, method in r.methods.items():
        s = method.summary
        assert s.n_images == n == len(method.per_image) and s.metric == "ADD"
        assert s.diameter_source == "models_info" and s.time_per_image_s > 0
        assert s.extra["time_breakdown_s"]["network"] > 0
    pairs = zip(r.methods["SSPE-ours"].per_image, r.methods["voting"].per_image)
    for a, b in pairs:  # the same images, the same network pass
        assert (a.scene_id, a.im_id, a.gt_id) == (b.scene_id, b.im_id, b.gt_id)
        assert a.extra["time_network_s"] == b.extra["time_network_s"]
    assert "SSPE-ours" in proc.stdout and "voting" in proc.stdout


def test_recall_agrees_with_the_per_image_errors(synth_root, checkpoint):
    r = E.evaluate(checkpoint, synth_root, SPLIT)
    d = BopDataset(synth_root, SPLIT).diameter(OBJ_ID)
    for method in r.methods.values():
        errors = [np.inf if x.add_error_mm is None else x.add_error_mm for x in method.per_image]
        correct = [e < 0.1 * d for e in errors]  # independent of sspe.metrics.recall_summary
        assert method.summary.add_recall == pytest.approx(100.0 * np.mean(correct))
        assert method.summary.n_invalid == sum(not x.valid for x in method.per_image)


def test_recorded_errors_match_the_metrics(synth_root, checkpoint, monkeypatch):
    """Re-score one image from the poses predict() returns, with sspe.metrics called directly."""
    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)
    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    s = ds[0]
    seed = cfg.train.seed * 1_000_003
    gens = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    pred = E.predict(model, cfg, s["image"], s["K"], ckpt["kpts_3d"].double().numpy(), torch.device("cpu"), *gens)
    r = E.evaluate(checkpoint, synth_root, SPLIT, max_images=1)
    points = ds.model_points(OBJ_ID)
    for key, name in (("head", "SSPE-ours"), ("voting", "voting")):
        R, t, valid = pred["methods"][key]
        record = r.methods[name].per_image[0]
        assert record.valid == valid
        if valid:
            assert record.add_error_mm == pytest.approx(metrics.add(points, R, t, s["R"], s["t"]))
            assert record.rot_err_deg == pytest.approx(metrics.rotation_error_deg(R, s["R"]))
    if "features" in pred:  # the head's local features of this prediction (Study B's Figure 2 input)
        n, h = cfg.model.n_keypoints, cfg.model.m_vectors // 2  # SSPE-ours: pairs
        assert pred["features"].shape[:2] == (n, h) and pred["features"].dtype == np.float32
    else:
        assert not pred["methods"]["head"][2]  # only an empty predicted mask gives none


def test_empty_predicted_mask_is_a_counted_failure(synth_root, checkpoint, monkeypatch, tmp_path):
    real = E.load_model

    def background_only(path, device):
        model, cfg, ckpt = real(path, device)
        forward = model.pvnet.forward

        def no_object(images):
            out = forward(images)
            out["seg"] = torch.stack([torch.ones_like(out["seg"][:, 0]), -torch.ones_like(out["seg"][:, 1])], 1)
            return out

        model.pvnet.forward = no_object
        return model, cfg, ckpt

    monkeypatch.setattr(E, "load_model", background_only)
    r = E.evaluate(checkpoint, synth_root, SPLIT, command=["python", "-m", "sspe.evaluate"])
    validate_results(json.loads(json.dumps(r.to_json())))
    n = len(BopDataset(synth_root, SPLIT, obj_id=OBJ_ID))
    for method in r.methods.values():
        s = method.summary
        assert s.n_images == n and s.n_invalid == n and s.add_recall == 0.0
        assert s.mean_rot_err_deg is None
        assert all(not x.valid and x.add_error_mm is None for x in method.per_image)


def test_symmetric_objects_use_add_s(synth_root, checkpoint, monkeypatch):
    plain = E.evaluate(checkpoint, synth_root, SPLIT, max_images=2)
    monkeypatch.setattr(BopDataset, "is_symmetric", lambda self, obj: True)
    sym = E.evaluate(checkpoint, synth_root, SPLIT, max_images=2)
    assert sym.evaluation["symmetric"] and not plain.evaluation["symmetric"]
    for name in ("SSPE-ours", "voting"):
        assert plain.methods[name].summary.metric == "ADD"
        assert sym.methods[name].summary.metric == "ADD-S"
        for a, b in zip(plain.methods[name].per_image, sym.methods[name].per_image):
            assert a.rot_err_deg == b.rot_err_deg  # the same poses (seeded draws) ...
            if a.valid:  # ... scored by the nearest point: ADD-S <= ADD
                assert b.add_error_mm <= a.add_error_mm + 1e-9


def test_options_diameter_source_and_max_images(synth_root, checkpoint):
    r = E.evaluate(checkpoint, synth_root, SPLIT, diameter_source="pvnet", max_images=2)
    s = r.methods["SSPE-ours"].summary
    assert s.diameter_source == "pvnet" and s.diameter_mm == pytest.approx(10 * DIAMETERS_PVNET_CM[OBJ_ID])
    assert s.n_images == 2 and r.evaluation["max_images"] == 2
    ims = [(x.scene_id, x.im_id, x.gt_id) for x in r.methods["voting"].per_image]
    ds = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)
    first, last = ds.samples[0], ds.samples[-1]  # evenly spaced: the first and the last instance
    assert ims == [(first.scene_id, first.im_id, first.gt_id), (last.scene_id, last.im_id, last.gt_id)]


def test_pvnet_variant_is_scored_by_voting_only(synth_root, tmp_path):
    ckpt = _train(synth_root, tmp_path / "pvnet", variant="PVNet")
    r = E.evaluate(ckpt, synth_root, "test_lm")
    assert r.variant == "PVNet" and set(r.methods) == {"voting"}
    assert r.methods["voting"].summary.n_images == len(BopDataset(synth_root, "test_lm", obj_id=OBJ_ID))


def test_bad_input_messages(synth_root, checkpoint, tmp_path, capsys):
    base = ["--data", str(synth_root), "--split", SPLIT, "--out", str(tmp_path / "r.json")]
    assert E.main(["--checkpoint", str(tmp_path / "none.pt"), *base]) == 2
    assert "does not exist" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    junk.write_text("junk")
    assert E.main(["--checkpoint", str(junk), *base]) == 2
    assert "not a readable sspe checkpoint" in capsys.readouterr().err
    torch.save({"model": {}}, junk)
    assert E.main(["--checkpoint", str(junk), *base]) == 2
    assert "not an sspe training checkpoint" in capsys.readouterr().err
    assert E.main(["--checkpoint", str(checkpoint), *base[:1], str(tmp_path / "nodata"), *base[2:]]) == 2
    assert "make_synthetic.py" in capsys.readouterr().err
    assert E.main(["--checkpoint", str(checkpoint), *base[:3], "test_nope", *base[4:]]) == 2
    assert "splits present" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # range-checked while parsing
        E.main(["--checkpoint", str(checkpoint), *base, "--max-images", "0"])
    assert exit_.value.code == 2 and "--max-images" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


def test_the_test_window_comes_from_the_first_pass_prediction(synth_root, checkpoint, monkeypatch):
    """The object window at test time is found from the network's own mask of the whole image."""
    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    assert cfg.train.crop == "object"
    s = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)[0]
    seen = []
    real = E.mask_window
    monkeypatch.setattr(E, "mask_window", lambda mask, margin, near=None: seen.append(mask.copy()) or real(mask, margin, near))
    E.predict(model, cfg, s["image"], s["K"], ckpt["kpts_3d"].double().numpy(), torch.device("cpu"))
    blank = {"image": s["image"], "mask": np.zeros(s["mask"].shape, bool), "K": s["K"], "R": np.eye(3),
             "t": np.array([0.0, 0.0, 1.0])}
    view = E.letterbox(blank, cfg.train.input_size)
    with torch.inference_mode():
        expected = (model.pvnet(E._network_input(view, torch.device("cpu")))["seg"][0].argmax(0) == 1).numpy()
    assert len(seen) == 1 and np.array_equal(seen[0], expected)


def test_the_first_pass_runs_at_its_own_size(synth_root, checkpoint, monkeypatch):
    """``train.first_pass_size`` sets the first pass's letterbox; the second pass keeps ``input_size``."""
    import dataclasses

    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    s = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)[0]
    sizes = []
    real = model.pvnet.forward
    monkeypatch.setattr(model.pvnet, "forward", lambda x: sizes.append(tuple(x.shape[2:])) or real(x))
    for first in (None, (96, 80)):
        sizes.clear()
        run_cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, first_pass_size=first))
        pred = E.predict(model, run_cfg, s["image"], s["K"], ckpt["kpts_3d"].double().numpy(), torch.device("cpu"))
        expected_first = cfg.train.input_size if first is None else first
        assert sizes[0] == tuple(expected_first)
        if pred["methods"]["voting"][2] or len(sizes) > 1:  # a window was found: its pass at input_size
            assert sizes[1] == tuple(cfg.train.input_size)


def test_candidate_windows_keep_the_most_confident_second_pass(synth_root, checkpoint, monkeypatch):
    """``train.first_pass_candidates``: each candidate window gets a second pass, the surest is kept."""
    import dataclasses

    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    s = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)[0]
    kpts = ckpt["kpts_3d"].double().numpy()
    two = [((30.0, 30.0), 40.0), ((50.0, 40.0), 30.0)]  # two windows in the first pass's pixels
    monkeypatch.setattr(E, "candidate_windows", lambda mask, margin, near, k: two[:k])
    monkeypatch.setattr(E, "mask_window", lambda mask, margin, near=None: two[0])
    scores = iter([0.2, 0.9])  # the second candidate is surer
    monkeypatch.setattr(E, "_confidence", lambda seg: next(scores, 0.5))  # then any: a single pass's score
    k3 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, first_pass_near=0.5, first_pass_candidates=3))
    got = E.predict(model, k3, s["image"], s["K"], kpts, torch.device("cpu"), keep_field=True)
    one = E.predict(model, dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, first_pass_near=0.5)),
                    s["image"], s["K"], kpts, torch.device("cpu"), keep_field=True)
    assert not np.allclose(got["field"]["K"], one["field"]["K"])  # k = 1: the first window's view
    scores = iter([0.9, 0.2])  # now the first is surer: the same view as k = 1
    again = E.predict(model, k3, s["image"], s["K"], kpts, torch.device("cpu"), keep_field=True)
    assert np.allclose(again["field"]["K"], one["field"]["K"])
    seg = torch.tensor([[[[0.0, 5.0]], [[1.0, 0.0]]]])  # two pixels: one foreground at p = 1/(1+e^-1)
    monkeypatch.undo()
    assert E._confidence(seg) == pytest.approx(1 / (1 + np.exp(-1.0)), rel=1e-6)
    assert E._confidence(torch.zeros(1, 2, 2, 2) + torch.tensor([1.0, 0.0])[None, :, None, None]) == 0.0
    with pytest.raises(ValueError, match="first_pass_candidates"):
        dataclasses.replace(cfg.train, first_pass_candidates=2)  # needs first_pass_near


def test_the_oracle_window_is_cut_around_the_true_mask(synth_root, checkpoint, monkeypatch, tmp_path):
    """``window="gt"``: no first pass; the second pass's view is object_window of the true mask's window."""
    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    s = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)[0]
    kpts = ckpt["kpts_3d"].double().numpy()
    sizes = []
    real = model.pvnet.forward
    monkeypatch.setattr(model.pvnet, "forward", lambda x: sizes.append(tuple(x.shape[2:])) or real(x))
    pred = E.predict(model, cfg, s["image"], s["K"], kpts, torch.device("cpu"), oracle_mask=s["mask"],
                     keep_field=True, window="gt")
    assert sizes == [tuple(cfg.train.input_size)]  # one pass, the window's
    blank = {"image": s["image"], "mask": s["mask"], "K": s["K"], "R": np.eye(3), "t": np.array([0.0, 0.0, 1.0])}
    view = E.object_window(blank, cfg.train.input_size, *E.mask_window(s["mask"], cfg.train.crop_margin))
    assert np.array_equal(pred["field"]["image"], view["image"]) and np.allclose(pred["field"]["K"], view["K"])
    with pytest.raises(ValueError, match="needs oracle_mask"):
        E.predict(model, cfg, s["image"], s["K"], kpts, torch.device("cpu"), window="gt")
    with pytest.raises(ValueError, match="window one of"):
        E.predict(model, cfg, s["image"], s["K"], kpts, torch.device("cpu"), window="true")
    monkeypatch.undo()
    out = tmp_path / "oracle.json"
    assert E.main(["--checkpoint", str(checkpoint), "--data", str(synth_root), "--split", SPLIT, "--out", str(out),
                   "--max-images", "2", "--window", "gt"]) == 0
    assert load_results(out).evaluation["window"] == "gt"


def test_a_full_disk_keeps_the_finished_evaluation(synth_root, checkpoint, tmp_path, capsys, monkeypatch):
    """Issue 26 (a full disk lost the finished evaluation): the write fails naming --out, the
    evaluation is saved to a rescue folder that the one-line error names, and --out is untouched."""
    import errno
    import re
    import shutil

    import sspe.evaluate as E
    from sspe.results import load_results

    out = tmp_path / "full" / "r.json"
    out.parent.mkdir()
    out.write_text("previous")
    real = E.write_results

    def full_disk(path, result):
        if Path(path).parent == out.parent:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, result)

    monkeypatch.setattr(E, "write_results", full_disk)
    argv = ["--checkpoint", str(checkpoint), "--data", str(synth_root), "--split", SPLIT, "--out", str(out),
            "--max-images", "2"]
    assert E.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "No space left on device" in err[0], err
    rescue = Path(re.search(r"the finished evaluation was saved to (\S+)", err[0]).group(1))
    saved = load_results(rescue / "r.json")
    shutil.rmtree(rescue)
    assert saved.split == SPLIT and len(next(iter(saved.methods.values())).per_image) == 2
    assert out.read_text() == "previous" and not list(out.parent.glob("*.tmp"))  # no temporary left


def test_e2e_limits_rows(synth_root, checkpoint, tmp_path):
    """The limits table: true vectors on the oracle window vote the keypoints exactly; the file has its rows."""
    from sspe.experiments import e2e_limits

    out = tmp_path / "limits.json"
    assert e2e_limits.main(["--model", str(checkpoint), "--data", str(synth_root), "--split", SPLIT,
                            "--out", str(out), "--max-images", "3"]) == 0
    payload = json.loads(out.read_text())
    rows = payload["rows"]
    assert tuple(rows) == e2e_limits.ROWS and payload["n_images"] == 3
    assert rows["true_vectors"]["kpt_err_px"] < 1e-3 and rows["true_vectors"]["add_recall"] == 100.0
    assert rows["true_vectors"]["angle_deg"] is None and rows["oracle_window_mask"]["mask_iou"] is None
    for name in ("pipeline", "oracle_window"):
        assert 0.0 <= rows[name]["mask_iou"] <= 1.0
    assert payload["provenance"]["command"].startswith("python -m sspe.experiments.e2e_limits")
    tol = payload["keypoint_tolerance"]
    assert [t["median_px"] for t in tol] == list(e2e_limits.TOLERANCE_PX)
    assert tol[0]["kpt_err_px"] == 0.0 and tol[0]["add_recall"] == 100.0  # exact keypoints: exact poses
    assert all(t["kpt_err_px"] > 0 for t in tol[1:])
    assert e2e_limits.main(["--model", str(tmp_path / "missing.pt"), "--data", str(synth_root),
                            "--out", str(tmp_path / "x.json")]) == 2
    assert payload["settings"] == {} and payload["input_size"] == list(torch.load(
        checkpoint, weights_only=True)["config"]["train"]["input_size"])


def test_field_stats_command(synth_root, checkpoint, tmp_path, capsys):
    """The network's field statistics beside the simulators' on the same masks; the fitted simulator
    drawn from the per-image fits; the pvnet-like simulator's own fits read back its ranges."""
    from sspe.experiments import field_stats
    from sspe.simulate import SimulatorConfig

    out = tmp_path / "fields.json"
    assert field_stats.main(["--model", str(checkpoint), "--data", str(synth_root), "--splits", "test_lm,test_lmo",
                             "--out", str(out), "--max-images", "3", "--threads", "1"]) == 0
    payload = json.loads(out.read_text())
    assert payload["kind"] == "field-stats" and payload["splits"] == ["test_lm", "test_lmo"]
    assert payload["n_images"] == 5 and payload["n_measured"] == 5  # the tiny test_lm holds 2 instances
    fitted = SimulatorConfig(**payload["fitted"])  # a valid simulator
    assert payload["simulators"]["fitted"] == fitted.to_dict()
    assert payload["simulators"]["pvnet-like"] == SimulatorConfig().to_dict()
    for rec in payload["records"]:
        net, sim = rec["network"], rec["pvnet-like"]
        assert 0 <= net["mask_iou"] <= 1 and 0 <= net["false_positive"] <= 1 and "mask_iou" not in sim
        assert len(net["correlation"]) == len(field_stats.LAGS)
        lo, hi = SimulatorConfig().noise_deg
        assert lo - 0.5 < sim["fit"]["noise_deg"] < hi + 0.5  # the simulator's fields fit to its own range
    summary = payload["summary"]["all"]["all"]
    assert summary["network"]["n"] == 5 and set(summary) == {"network", "pvnet-like", "fitted"}
    assert payload["provenance"]["command"].startswith("python -m sspe.experiments.field_stats")
    assert field_stats.main(["--model", str(checkpoint), "--data", str(synth_root), "--splits", "test_lm,test_lm",
                             "--out", str(tmp_path / "x.json")]) == 2
    assert "--splits" in capsys.readouterr().err


def test_check_fields_reproduces_a_field_stats_file_and_catches_an_edited_number(synth_root, checkpoint, tmp_path):
    from sspe.experiments import field_stats
    from sspe.experiments.check import check_fields

    repo = tmp_path / "repo"
    out = repo / "book" / "results" / "field_stats" / "f.json"
    out.parent.mkdir(parents=True)
    assert field_stats.main(["--model", str(checkpoint), "--data", str(synth_root), "--splits", "test_lmo",
                             "--out", str(out), "--max-images", "2", "--threads", "1"]) == 0
    logs = []
    assert check_fields(repo, logs.append) and logs == ["  f.json: identical"]
    payload = json.loads(out.read_text())
    payload["records"][0]["network"]["angle_median_deg"] += 0.1
    out.write_text(json.dumps(payload))
    logs.clear()
    assert not check_fields(repo, logs.append) and logs == ["  f.json: DIFFERENT: records"]


def test_e2e_limits_test_time_settings(synth_root, checkpoint, tmp_path, capsys, monkeypatch):
    """--set changes the window size the second pass sees (recorded, and used by the prediction);
    a setting that would change training is refused with a one-line message."""
    from sspe import evaluate
    from sspe.experiments import e2e_limits

    seen = []
    predict = evaluate.predict

    def spy(model, cfg, *args, **kwargs):
        seen.append(tuple(cfg.train.input_size))
        return predict(model, cfg, *args, **kwargs)

    monkeypatch.setattr(evaluate, "predict", spy)
    out = tmp_path / "limits.json"
    base = ["--model", str(checkpoint), "--data", str(synth_root), "--split", SPLIT, "--out", str(out),
            "--max-images", "1"]
    assert e2e_limits.main([*base, "--set", "train.input_size=[40,40]"]) == 0
    payload = json.loads(out.read_text())
    assert payload["settings"] == {"train.input_size": [40, 40]} and payload["input_size"] == [40, 40]
    assert seen and set(seen) == {(40, 40)}
    assert "train.input_size=[40,40]" in payload["provenance"]["command"]
    capsys.readouterr()
    assert e2e_limits.main([*base, "--set", "train.lr=0.1"]) == 2
    err = capsys.readouterr().err
    assert "--set train.lr: only the test-time settings" in err and "Traceback" not in err


def test_keypoint_noise_has_the_stated_median_distance():
    """The tolerance levels' noise: its median distance is the level (against a large sample), isotropic,
    independent per level and keypoint; bad levels are refused."""
    from sspe.experiments.e2e_limits import keypoint_noise

    kpts = np.array([[10.0, 20.0], [30.0, 5.0]])
    levels = [0.0, 1.0, 4.0]
    draws = np.stack([keypoint_noise(kpts, levels, np.random.default_rng(i)) for i in range(4000)])  # (S, L, n, 2)
    assert draws.shape == (4000, 3, 2, 2)
    assert np.array_equal(draws[:, 0], np.broadcast_to(kpts, (4000, 2, 2)))  # level 0 moves nothing
    dist = np.linalg.norm(draws - kpts, axis=-1)  # (S, L, n)
    for level, r in enumerate(levels[1:], 1):
        assert abs(np.median(dist[:, level]) - r) < 0.05 * r
        e = (draws[:, level] - kpts).reshape(-1, 2)
        assert abs(e[:, 0].std() / e[:, 1].std() - 1) < 0.05 and abs(np.corrcoef(e.T)[0, 1]) < 0.05
    assert abs(np.corrcoef(dist[:, 1, 0], dist[:, 2, 0])[0, 1]) < 0.05
    with pytest.raises(ValueError, match="median_px"):
        keypoint_noise(kpts, [-1.0], np.random.default_rng(0))
    with pytest.raises(ValueError, match="kpts_2d"):
        keypoint_noise(kpts[0], [1.0], np.random.default_rng(0))


# --------------------------------------------------------------------------- reliability (issue 13)
def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("python -m sspe.evaluate: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_dataset_with_another_model_of_the_object_is_refused(synth_root, checkpoint, tmp_path, capsys):
    """Item 10: the holepuncher mesh scaled 3x; the checkpoint's keypoints are no longer the
    dataset's, so the evaluation is refused unless --allow-other-model, which is recorded."""
    import trimesh

    data = Path(shutil.copytree(synth_root, tmp_path / "scaled"))
    ply = data / "models" / f"obj_{OBJ_ID:06d}.ply"
    mesh = trimesh.load(ply, force="mesh", process=False)
    mesh.vertices = mesh.vertices * 3.0
    ply.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    out = tmp_path / "r.json"
    base = ["--checkpoint", str(checkpoint), "--data", str(data), "--split", SPLIT, "--out", str(out),
            "--max-images", "1"]
    assert E.main(base) == 2
    line = _error_line(capsys.readouterr().err)
    assert "trained on another model of object 12" in line and "keypoints differ" in line and "sha256" in line
    assert not out.exists()
    assert E.main([*base, "--allow-other-model"]) == 0
    check = load_results(out).evaluation["model_check"]
    assert not check["matches"] and check["allowed"] and check["model_sha256_matches"] is False
    assert check["keypoints_max_diff_mm"] > 10
    assert "another object model" in capsys.readouterr().err
    same = E.evaluate(checkpoint, synth_root, SPLIT, max_images=1).evaluation["model_check"]
    assert same["matches"] and same["model_sha256_matches"] is True and same["keypoints_max_diff_mm"] == 0


def test_an_unwritable_out_fails_before_the_evaluation(synth_root, checkpoint, tmp_path, capsys, monkeypatch):
    """Items 1 and 3: --out a folder, under a file, not writable, or being written by another
    process: exit 2 naming it, before any image is evaluated."""
    from sspe.rundir import lock_output

    monkeypatch.setattr(E, "evaluate", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    unwritable = Path("/sys") if os.geteuid() == 0 else tmp_path / "ro"
    if os.geteuid() != 0:
        unwritable.mkdir()
        unwritable.chmod(0o555)
    busy = tmp_path / "busy.json"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from sspe.rundir import lock_output; "
                               f"lock = lock_output({str(busy)!r}); print('locked', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        for out, expected in ((tmp_path, f"{tmp_path} is a folder"),
                              (a_file / "r.json", f"{a_file} exists and is not a folder"),
                              (unwritable / "r.json", f"cannot write {unwritable / 'r.json'}"),
                              (busy, f"{busy} is in use by process {holder.pid}")):
            argv = ["--checkpoint", str(checkpoint), "--data", str(synth_root), "--split", SPLIT, "--out", str(out)]
            assert E.main(argv) == 2
            assert expected in _error_line(capsys.readouterr().err)
    finally:
        holder.kill()
        holder.wait()
    with lock_output(busy):  # the lock went with its process
        pass


def test_a_truncated_test_image_is_one_line_exit_2(synth_root, checkpoint, tmp_path, capsys):
    """Items 3 and 5: PIL's "image file is truncated" named no file and ended in a traceback."""
    data = Path(shutil.copytree(synth_root, tmp_path / "data"))
    ds = BopDataset(data, SPLIT, obj_id=OBJ_ID)
    rgb = ds.image_path(ds.samples[0].scene_id, ds.samples[0].im_id)
    rgb.write_bytes(rgb.read_bytes()[: rgb.stat().st_size // 3])
    argv = ["--checkpoint", str(checkpoint), "--data", str(data), "--split", SPLIT, "--out",
            str(tmp_path / "r.json"), "--max-images", "1"]
    assert E.main(argv) == 2
    assert f"{rgb}: not a readable image" in _error_line(capsys.readouterr().err)


# --------------------------------------------------------------------------- what the learning curve reads


def test_image_indices_are_evenly_spaced():
    assert E.image_indices(5) == [0, 1, 2, 3, 4] and E.image_indices(5, 9) == [0, 1, 2, 3, 4]
    assert E.image_indices(10, 3) == [0, 4, 9] and E.image_indices(10, 1) == [0]
    with pytest.raises(ValueError, match="positive number, got 0"):
        E.image_indices(10, 0)


def test_the_kept_field_holds_the_voted_keypoints(synth_root, checkpoint, monkeypatch):
    model, cfg, ckpt = E.load_model(checkpoint, torch.device("cpu"))
    s = BopDataset(synth_root, SPLIT, obj_id=OBJ_ID)[0]
    seen = []
    real = E.voting_pnp
    monkeypatch.setattr(E, "voting_pnp", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    kpts_3d = ckpt["kpts_3d"].double().numpy()
    pred = E.predict(model, cfg, s["image"], s["K"], kpts_3d, torch.device("cpu"), keep_field=True)
    if "kpts_2d_voted" not in pred["field"]:  # an untrained network may find no object in the window
        assert not pred["field"]["mask_pred"].any()
        pytest.skip("the tiny network's mask is empty on this image")
    assert len(seen) == 1 and np.array_equal(pred["field"]["kpts_2d_voted"], seen[0][3][0], equal_nan=True)
    R, t, valid = seen[0][:3]
    assert np.array_equal(pred["methods"]["voting"][0], R[0] if valid[0] else np.full((3, 3), np.nan), equal_nan=True)


def test_an_out_that_is_an_input_or_in_a_run_folder_is_refused(synth_root, checkpoint, tmp_path, capsys, monkeypatch):
    """Issue 26: ``--out RUN/last.pt`` exited 0 and replaced the checkpoint with a JSON file."""
    monkeypatch.setattr(E, "evaluate", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    before = checkpoint.read_bytes()
    for out, expected in ((checkpoint, "is the --checkpoint input"),
                          (checkpoint.parent / "eval.json", "a training run (it holds"),
                          (synth_root / "r.json", "lies inside the --data folder")):
        argv = ["--checkpoint", str(checkpoint), "--data", str(synth_root), "--split", SPLIT, "--out", str(out)]
        assert E.main(argv) == 2
        assert expected in _error_line(capsys.readouterr().err)
    assert checkpoint.read_bytes() == before and not (checkpoint.parent / "eval.json").exists()
    with pytest.raises(SystemExit) as exit_:  # a seed out of range: argparse's one line, before anything runs
        E.main(["--checkpoint", str(checkpoint), "--data", str(synth_root), "--split", SPLIT,
                "--out", str(tmp_path / "r.json"), "--seed", "100000000000000000000"])
    assert exit_.value.code == 2 and "argument --seed: expected an integer in [0, 4294967295]" in capsys.readouterr().err
