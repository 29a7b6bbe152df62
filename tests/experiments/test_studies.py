"""End-to-end tests of the studies' command line at the tiny scale on a generated tiny benchmark:
valid result files, resume, the table builders, the feature files, the worker pool."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sspe.data.synthetic.generate import generate
from sspe.experiments.__main__ import main
from sspe.experiments.runner import run_jobs
from sspe.experiments.study_c import clustering_metrics, load_features
from sspe.experiments.study_d import OPTIONS, study_d_table
from sspe.experiments.summary import error_claims, error_table
from sspe.results import claims, load_results, load_results_dir, table2

VARIANTS = ("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """The tiny synthetic benchmark and one ``all --quick`` run on it: (data, out, work, argv)."""
    base = tmp_path_factory.mktemp("studies")
    data = base / "synth_tiny"
    generate(data, "tiny", progress=False, log=lambda *_: None)
    out, work = base / "results", base / "work"
    argv = ["all", "--data", str(data), "--out", str(out), "--work", str(work), "--quick", "--no-progress"]
    assert main(argv) == 0
    return data, out, work, argv


def snapshot(folder):
    """Modification times of the files under folder, but for the locks (they name the last owner)."""
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file() and p.name != ".lock"}


def test_quick_run_writes_valid_results(quick):
    _, out, _, _ = quick
    a = sorted((out / "study_a" / "tiny" / "holepuncher").glob("*.json"))
    names = sorted(f"{v}_{s}_seed0.json" for v in (*VARIANTS, "reference") for s in ("test_lm", "test_lmo"))
    assert [p.name for p in a] == names
    refs = [load_results(p) for p in a if p.name.startswith("reference_")]
    for r in refs:
        assert set(r.methods) == {"keypoint head", "voting on the head's vectors", "voting"}
        assert r.config["model"]["m_vectors"] == 1 and r.experiment["reference_of"] == "SSPE-r"
    a = [p for p in a if not p.name.startswith("reference_")]
    for path in a:
        r = load_results(path)
        assert r.kind == "evaluation" and r.dataset == "synthetic-tiny-simulated"
        assert set(r.methods) == {r.variant, "voting"} and r.config["preset"] == "tiny"
        assert r.config["variant"] == r.variant and r.config["model"]["m_vectors"] == 16
        assert r.experiment["study"] == "study_a" and r.experiment["scale"] == "tiny"
        assert "--quick" in r.provenance.command and r.provenance.command.startswith("python -m")
        assert r.methods["voting"].summary.n_images == r.experiment["test_instances"] <= 4
    # every variant of a split was scored on the same instances, with the same voting baseline
    lmo = [load_results(p) for p in a if "test_lmo" in p.name]
    assert all(r.methods["voting"].per_image == lmo[0].methods["voting"].per_image for r in lmo)
    d = load_results_dir(out / "study_d")
    assert sorted(r.variant for r in d) == sorted(f"SSPE-ours [{o}]" for o in OPTIONS for _ in range(2))
    c, e2e = load_results_dir(out / "study_c")  # sorted: end_to_end/ first
    c, e2e = (c, e2e) if c.dataset.endswith("-simulated") else (e2e, c)
    assert c.study == "feature_clustering" and set(c.payload["silhouette"]) == {"SSPE-r", "SSPE-ours"}
    assert e2e.dataset == "synthetic-tiny" and "end-to-end" in e2e.payload["source"]
    assert set(e2e.payload["silhouette"]) == {"SSPE-r", "SSPE-ours"}


def test_study_b_scores_each_end_to_end_model_beside_voting_on_its_own_vectors(quick):
    _, out, work, _ = quick
    b = sorted((out / "study_b" / "tiny" / "holepuncher").glob("SSPE-*.json"))
    assert [p.name for p in b] == sorted(f"{v}_{s}{w}_seed0.json" for v in ("SSPE-r", "SSPE-ours")
                                         for s in ("test_lm", "test_lmo") for w in ("", "_window-gt"))
    for path in b:
        r = load_results(path)
        assert r.evaluation["window"] == ("gt" if "_window-gt" in path.name else "pred")
        assert r.kind == "evaluation" and r.dataset == "synthetic-tiny" and r.config["preset"] == "tiny"
        assert set(r.methods) == {r.variant, "voting"}
        assert r.experiment["study"] == "study_b" and r.experiment["training"]["status"] == "finished"
        assert r.experiment["training"]["final_step"] == r.config["train"]["max_steps"] == 4
        assert r.evaluation["finished"] and r.evaluation["max_images"] == 2
        assert "--quick" in r.provenance.command
        head, vote = (r.methods[k].per_image for k in (r.variant, "voting"))
        assert [(x.scene_id, x.im_id) for x in head] == [(x.scene_id, x.im_id) for x in vote]
        assert len(head) == 2
    curve = load_results(out / "study_b" / "tiny" / "holepuncher" / "training_SSPE-r_seed0.json")
    assert curve.study == "training_curve" and curve.payload["every"] == 10
    (run,) = [d for d in (work / "study_b" / "tiny" / "holepuncher").iterdir() if d.name.startswith("SSPE-r_")]
    logged = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert curve.payload["step"] == [logged[-1]["step"]]  # 4 steps: one (short) bin
    assert curve.payload["vector"] == [pytest.approx(np.mean([r["vector"] for r in logged]), abs=1e-6)]
    field = np.load(out / "study_b" / "tiny" / "holepuncher" / "field_SSPE-ours_seed0.npz")
    h, w = field["image"].shape[:2]
    assert field["predicted"].shape == field["simulated"].shape == (9, 2, h, w) and field["mask_gt"].any()
    norms = np.linalg.norm(field["simulated"].astype(np.float32), axis=1)[:, field["mask_gt"]]
    np.testing.assert_allclose(norms, 1.0, atol=2e-3)  # unit vectors on the true mask of the view
    assert not field["simulated"][:, :, ~field["mask_gt"]].any()
    runs = sorted(p.parent.name for p in (work / "study_b" / "tiny").rglob("run.json"))
    assert len(runs) == 2 and runs[0].startswith("SSPE-ours_seed0_") and runs[1].startswith("SSPE-r_seed0_")


def test_every_file_of_a_run_records_the_provenance_taken_at_its_start(quick, tmp_path, monkeypatch):
    # A long run spans later commits: its files must name the code that ran, taken once at start,
    # not the repository's state when each file is written.
    import sspe.experiments.__main__ as cli
    import sspe.provenance

    data, _, work, _ = quick
    calls, real = [], sspe.provenance.provenance
    monkeypatch.setattr(cli, "provenance", lambda command: calls.append(command) or {**real(command), "marker": 7})
    monkeypatch.setattr(sspe.provenance, "provenance", lambda *a, **k: pytest.fail("provenance taken at write time"))
    out = tmp_path / "results"
    argv = ["a", "--data", str(data), "--out", str(out), "--work", str(work), "--quick", "--no-progress"]
    assert main(argv) == 0 and len(calls) == 1
    files = sorted(out.rglob("*.json"))
    assert files and all(load_results(p).provenance.extra["marker"] == 7 for p in files)


def test_study_d_paper_row_is_study_a_ours_with_the_pixel_head(quick):
    from sspe.config import HEADS, flat_config, make_config
    from sspe.scale.studies import SCALES

    _, out, _, _ = quick
    a = load_results(out / "study_a" / "tiny" / "holepuncher" / "SSPE-ours_test_lmo_seed0.json")
    d = load_results(out / "study_d" / "tiny" / "holepuncher" / "paper_test_lmo_seed0.json")
    t = load_results(out / "triplet" / "tiny" / "holepuncher" / "SSPE-ours_default_test_lmo_seed0.json")
    overrides = SCALES["tiny"].config_overrides(0)
    assert a.config == make_config("SSPE-ours", "tiny", **overrides).to_dict()
    assert a.config["model"]["translation"] == "keypoints"  # Study A: the keypoint head
    pixel = make_config("SSPE-ours", "tiny", **{**overrides, **flat_config(HEADS["pixels"])}).to_dict()
    assert {**d.config, "variant": pixel["variant"]} == pixel  # the option studies: the pixel head
    # the option studies' SSPE-ours is one head: Study D's paper row and the triplet study's default
    assert t.methods["SSPE-ours [default]"].per_image == d.methods["SSPE-ours [paper]"].per_image


def test_rerun_resumes(quick):
    _, out, work, argv = quick
    before, heads = snapshot(out), snapshot(work / "heads")
    assert main(argv) == 0
    assert snapshot(out) == before  # every file was valid: nothing rewritten
    victims = [out / "study_a" / "tiny" / "holepuncher" / "SSPE-lc_test_lm_seed0.json",
               out / "study_d" / "tiny" / "holepuncher" / "schedule=code_test_lmo_seed0.json"]
    victims[0].unlink()
    victims[1].write_text("{not json")
    assert main(argv) == 0
    after = snapshot(out)
    changed = {p for p in after if after[p] != before.get(p)}
    assert changed == set(victims)
    load_results(victims[1])
    assert snapshot(work / "heads") == heads  # the heads came from the cache
    trained = snapshot(work / "study_b")
    victim = out / "study_b" / "tiny" / "holepuncher" / "SSPE-r_test_lmo_seed0.json"
    victim.unlink()
    assert main(argv) == 0 and victim.is_file()
    assert snapshot(work / "study_b") == trained  # re-evaluated, not retrained


def test_a_file_written_with_another_config_is_measured_again(quick):
    _, out, _, argv = quick
    victim = out / "study_a" / "tiny" / "holepuncher" / "SSPE-r_test_lm_seed0.json"
    other = out / "study_d" / "tiny" / "holepuncher" / "paper_test_lm_seed0.json"
    def measured(path):  # the file but for when it was written and how long it took
        d = {k: v for k, v in json.loads(path.read_text()).items() if k != "provenance"}
        for m in d["methods"].values():
            m["summary"].pop("time_per_image_s")
        return d

    originals = {p: measured(p) for p in (victim, other)}
    for path, (section, key, value) in ((victim, ("model", "translation", "size")),
                                        (other, ("loss", "mining", "hardest"))):
        payload = json.loads(path.read_text())
        payload["config"][section][key] = value  # as a file written before a default changed
        path.write_text(json.dumps(payload))
    before = snapshot(out)
    assert main(argv) == 0
    after = snapshot(out)
    assert {p for p in after if after[p] != before.get(p)} == {victim, other}
    for path, was in originals.items():  # measured again, as it was
        now = measured(path)
        assert sorted(now) == sorted(was)
        for key in was:
            assert now[key] == was[key], (path.name, key)


def test_tables_and_claims_build_from_quick_results(quick):
    _, out, _, _ = quick
    (t2,) = table2(out / "study_a")
    assert "ours: synthetic-tiny-simulated/test_lmo, preset tiny, 1 seeds" in t2.title
    row = t2.row("holepuncher (ours)")
    assert len(t2.columns) == 6 and all(row[c] is not None and 0 <= row[c].mean <= 100 for c in t2.columns[1:])
    assert "| holepuncher (ours) |" in t2.to_markdown()
    t = claims(out)
    settings = {r[0]: r[2] for r in t.rows}
    assert settings["pairs beat single vectors"] == "synthetic-tiny-simulated/test_lmo/tiny"
    assert settings["ours beats SSPE-r on LINEMOD"] == "synthetic-tiny-simulated/test_lm/tiny"
    cluster = [r for r in t.rows if r[0] == "pairwise features cluster better"]
    assert cluster[0][5] == "1 study" and cluster[0][4] is not None  # one seed: an effect, no interval
    d = study_d_table(out / "study_d")
    assert [r[0] for r in d.rows] == list(OPTIONS) and d.columns[2] == "holepuncher"
    assert d.rows[0][-2] is None and d.rows[1][2] is not None
    e = study_d_table(out / "study_d", split="test_lm", metric="median_error_pct")
    assert "median ADD(-S) error" in e.notes[0] and len(e.rows) == len(OPTIONS)
    with pytest.raises(ValueError, match="metric"):
        study_d_table(out / "study_d", metric="recall")
    errors = error_table(out / "study_a", "occluded")
    assert [c.split(" ")[0] for c in errors.columns[1:]] == [*VARIANTS, "voting"]
    assert {r[0] for r in error_claims(out / "study_a").rows} >= {"pairs beat single vectors"}


def test_triplet_study_records_study_cs_clustering_of_its_heads(quick):
    from sspe.experiments.head_design import TRIPLET_OPTIONS

    _, out, _, _ = quick
    folder = out / "triplet" / "tiny" / "holepuncher"
    names = sorted(f"{o.replace('/', '_')}_{s}_seed0.json" for o in TRIPLET_OPTIONS for s in ("test_lm", "test_lmo"))
    assert sorted(p.name for p in folder.glob("*.json")) == names
    for path in folder.glob("*.json"):
        r = load_results(path)
        assert ("feature_clustering" in r.experiment) == (r.split == "test_lm"), path.name
    # Study C's sample of the same fields (its SSPE-ours is Study A's keypoint head, the triplet study's
    # the pixel head, so only the sample is shared; tests/experiments/test_studies.py::
    # test_feature_files_reproduce_the_metrics recomputes the metrics themselves)
    default = load_results(folder / "SSPE-ours_default_test_lm_seed0.json").experiment["feature_clustering"]
    (c,) = [r for r in load_results_dir(out / "study_c" / "tiny") if r.dataset.endswith("-simulated")]
    assert default["n_features"] == c.payload["n_features"]["SSPE-ours"]
    assert -1 <= default["silhouette"] <= 1 and 0 <= default["knn_purity"] <= 1
    lam0 = load_results(folder / "SSPE-ours_lambda_t=0_test_lm_seed0.json")
    assert lam0.config["loss"]["lambda_t"] == 0.0 and lam0.variant == "SSPE-ours [lambda_t=0]"
    # the table recounts the files
    from sspe.experiments.head_design import triplet_table

    table = triplet_table(load_results_dir(folder.parent))
    assert len(table.rows) == len(TRIPLET_OPTIONS)
    row = table.row("lambda_t=0")
    lm = load_results(folder / "SSPE-ours_lambda_t=0_test_lm_seed0.json")
    lmo = load_results(folder / "SSPE-ours_lambda_t=0_test_lmo_seed0.json")
    assert row["ADD(-S) test_lm %"].mean == lm.methods["SSPE-ours [lambda_t=0]"].summary.add_recall
    assert row["ADD(-S) test_lmo %"].mean == lmo.methods["SSPE-ours [lambda_t=0]"].summary.add_recall
    assert row["separation, per image"].mean == lm.experiment["feature_clustering"]["cosine_separation_per_image"]
    assert row["final L_t / alpha"] is None  # no triplet term
    final = load_results(folder / "SSPE-ours_default_test_lm_seed0.json").experiment["training"]["final_loss"]
    assert table.row("default")["final L_t / alpha"].mean == pytest.approx(final["triplet"] / 0.1)
    with pytest.raises(ValueError, match="triplet study"):
        triplet_table([])


@pytest.mark.parametrize("sub", ["", "end_to_end"])
def test_feature_files_reproduce_the_metrics(quick, sub):
    _, out, _, _ = quick
    folder = out / "study_c" / "tiny" / sub
    (result,) = [r for r in load_results_dir(folder) if r.dataset.endswith("-simulated") == (sub == "")]
    payload = result.payload
    for variant, name in payload["features_files"].items():
        f = load_features(folder / name)
        assert f["features"].dtype == np.float16 and f["variant"] == variant and f["object"] == "holepuncher"
        assert len(f["features"]) == payload["n_features"][variant] == len(f["labels"]) == len(f["images"])
        assert np.bincount(f["labels"]).tolist() == [8] * 9  # balanced: feature_per_keypoint each
        assert f["ids"].shape == (f["images"].max() + 1, 3)
        m = clustering_metrics(f["features"], f["labels"].astype(np.int64), payload["k"], f["images"])
        assert m["silhouette"] == pytest.approx(payload["silhouette"][variant], abs=1e-12)
        for key in ("cosine_separation", "cosine_separation_per_image"):
            assert m[key] == pytest.approx(payload[key][variant], abs=1e-12), key
        assert m["knn_purity"] == pytest.approx(payload["knn_purity"][variant], abs=1e-12)
        assert (folder / name).stat().st_size < 2_000_000


def _job(value, position=0):
    return [f"{value}@{position > 0}"]


def test_run_jobs_in_worker_processes():
    jobs = [(_job, (i,)) for i in range(3)]
    assert sorted(run_jobs(jobs, workers=2, progress=False)) == ["0@True", "1@True", "2@True"]
    assert run_jobs(jobs, workers=1, progress=False) == ["0@True", "1@True", "2@True"]
    with pytest.raises(ValueError, match="workers"):
        run_jobs(jobs, workers=0)



def _slow_job(value, position=0):
    import time

    print("job", flush=True)
    time.sleep(60)
    return []


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads a process's children from /proc")
def test_a_signal_ends_a_study_and_its_workers_quietly(tmp_path, how="SIGTERM"):
    """Issue 26, the class of the generator's defect: the studies' worker pool ends with the command,
    one line, no traceback of a worker (Ctrl-C to the process group: the generator's test and
    tests/test_cli.py's of sspe.cli.worker_signals)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "study.py"
    script.write_text("import sys\nfrom sspe import cli\nfrom sspe.experiments.runner import run_jobs\n"
                      "from tests.experiments.test_studies import _slow_job\n"
                      "if __name__ == '__main__':\n"
                      "    sys.exit(cli.run('study', run_jobs, [(_slow_job, (i,)) for i in range(4)], 2, False))\n")
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, str(script)], cwd=repo, env={**os.environ, "PYTHONPATH": str(repo)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "job", proc.stderr.read()
        assert proc.stdout.readline().strip() == "job"  # both workers are in a job
        workers = [int(c) for c in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()]
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert (proc.returncode, err.strip()) == ((143, "study: terminated (SIGTERM)") if how == "SIGTERM"
                                              else (130, "study: interrupted")), err
    time.sleep(1)
    def running(pid):
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    assert len(workers) >= 2 and not any(running(w) for w in workers)

class NotAWeight:
    """A class that weights-only loading refuses to build (an arbitrary global in a pickle)."""


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("python -m sspe.experiments: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_cli_bad_inputs(quick, tmp_path, capsys):
    """Issue 13, item 3: every bad argument is exit 2 with one line naming it (no traceback)."""
    data = quick[0]
    assert main(["a", "--data", str(tmp_path / "missing"), "--quick"]) == 2
    assert "make_synthetic.py" in _error_line(capsys.readouterr().err)
    for code in (lambda: main(["a", "--data", str(tmp_path), "--quick", "--scale", "cpu"]),
                 lambda: main(["e", "--data", str(tmp_path)])):  # a contradiction, not a study
        with pytest.raises(SystemExit) as exit_:
            code()
        assert exit_.value.code == 2
    assert "contradicts" in capsys.readouterr().err
    base = ["a", "--data", str(data), "--out", str(tmp_path / "o"), "--work", str(tmp_path / "w"), "--quick",
            "--no-progress"]
    for extra, expected in ((["--objects", "banana"], "--objects: unknown LINEMOD object 'banana'"),
                            (["--variants", "SSPE-foo"], "--variants: unknown ['SSPE-foo'] for study a"),
                            (["--seeds", "x"], "--seeds: expected seeds as integers >= 0, got 'x'"),
                            (["--test-splits", "test_nope"], "has no split(s) ['test_nope']")):
        assert main([*base, *extra]) == 2
        assert expected in _error_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_a_second_run_on_the_same_folders_is_refused(quick, tmp_path, capsys):
    """Issue 13, item 1: --out (or --work) owned by a running process: exit 2 naming its pid."""
    import subprocess
    import sys

    data, out, work, argv = quick
    holder = subprocess.Popen([sys.executable, "-c", "import time; from sspe.rundir import lock_folder; "
                               f"lock = lock_folder({str(work)!r}); print('locked', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = snapshot(out)
        assert main(["a", "--data", str(data), "--out", str(tmp_path / "o"), "--work", str(work), "--quick",
                     "--no-progress"]) == 2
        assert f"{work} is in use by process {holder.pid}" in _error_line(capsys.readouterr().err)
        assert snapshot(out) == before
    finally:
        holder.kill()
        holder.wait()


def test_a_cached_head_refused_by_weights_only_loading_is_trained_again(quick, capsys):
    """Issue 13, item 6: a head file that weights-only loading refuses (UnpicklingError) is a
    stale cache entry: trained again, not a crash."""
    import torch

    data, out, work, argv = quick
    heads = {p: p.read_bytes() for p in (work / "heads" / "tiny" / "holepuncher").glob("SSPE-lc_seed0_*.pt")}
    for head in heads:  # Study A's and the option studies' SSPE-lc heads
        torch.save({"state_dict": NotAWeight(), "stats": "{}"}, head)  # not weights-only loadable
        with pytest.raises(Exception, match="Weights only load failed"):
            torch.load(head, weights_only=True)
    result = out / "study_a" / "tiny" / "holepuncher" / "SSPE-lc_test_lm_seed0.json"
    result.unlink()
    try:
        assert main(["a", *argv[1:]]) == 0
        loadable = []
        for head in heads:
            try:
                loadable.append("state_dict" in torch.load(head, weights_only=True))
            except Exception:  # noqa: BLE001 - the other studies' heads are still refused
                pass
        assert loadable == [True]  # Study A's SSPE-lc head was trained again and cached
        assert load_results(result).variant == "SSPE-lc"
    finally:
        for head, blob in heads.items():
            head.write_bytes(blob)


@pytest.mark.parametrize("name", ["tiny", "cpu", "cpu-e2e", "gpu"])
def test_study_b_configs_of_every_scale_are_valid(name, synth_root, tmp_path):
    from sspe.experiments.common import StudyContext
    from sspe.scale.studies import study_scale
    from sspe.experiments.study_b import _config, run_dir

    scale = study_scale(name)
    ctx = StudyContext(data=synth_root, out=tmp_path, work=tmp_path, scale=scale, command="test")
    for variant in scale.b_variants:
        cfg = _config(ctx, variant, 0)
        assert cfg.variant == variant and cfg.preset == scale.preset and cfg.train.seed == 0
        for key, value in scale.b_overrides.items():
            section, field = key.split(".")
            assert getattr(getattr(cfg, section), field) == value
    dirs = {run_dir(ctx, o, v, s) for o in scale.b_objects for v in scale.b_variants for s in (0, 1)}
    assert len(dirs) == 2 * len(scale.b_objects) * len(scale.b_variants)  # one folder per model



def test_study_b_trains_again_when_its_training_data_changed(synth_root, tmp_path):
    """Issue 26, item 5's class: Study B's trained networks (a --work cache) were keyed by the data's
    path, so a rerun after an edited pose, or on another benchmark at the same path, reused a
    network trained on the old data. Now the key holds the data's contents."""
    import shutil

    from sspe.experiments.common import StudyContext
    from sspe.experiments.study_b import run_dir
    from sspe.scale.studies import study_scale

    data = Path(shutil.copytree(synth_root, tmp_path / "data", ignore=shutil.ignore_patterns(".lock")))
    ctx = StudyContext(data=data, out=tmp_path / "out", work=tmp_path / "work", scale=study_scale("tiny"), command="t")
    first = run_dir(ctx, "holepuncher", "SSPE-ours", 0)
    assert run_dir(ctx, "holepuncher", "SSPE-ours", 0) == first
    gt = data / "train" / "000012" / "scene_gt.json"
    poses = json.loads(gt.read_text())
    poses["0"][0]["cam_t_m2c"][2] += 1.0  # mm
    gt.write_text(json.dumps(poses))
    edited = run_dir(ctx, "holepuncher", "SSPE-ours", 0)
    assert edited != first
    complete = data / ".complete"
    summary = json.loads(complete.read_text())
    summary["files"]["train/000012/rgb/000000.jpg"][1] = "0" * 64  # another benchmark's image
    complete.write_text(json.dumps(summary))
    assert run_dir(ctx, "holepuncher", "SSPE-ours", 0) not in (first, edited)


def test_study_b_on_a_dataset_without_a_file_list_keys_its_images_and_masks(synth_root, tmp_path):
    """Issue 26: a real dataset has no .complete listing its files, and an edited training image
    reused the network trained on the old one; now the instances' images and masks are hashed."""
    import shutil

    from PIL import Image

    from sspe.experiments.common import StudyContext
    from sspe.experiments.study_b import run_dir
    from sspe.scale.studies import study_scale

    data = Path(shutil.copytree(synth_root, tmp_path / "data", ignore=shutil.ignore_patterns(".lock")))
    (data / ".complete").unlink()
    (data / ".config.json").unlink(missing_ok=True)  # a BOP dataset as downloaded
    ctx = StudyContext(data=data, out=tmp_path / "out", work=tmp_path / "work", scale=study_scale("tiny"), command="t")
    first = run_dir(ctx, "holepuncher", "SSPE-ours", 0)
    assert run_dir(ctx, "holepuncher", "SSPE-ours", 0) == first
    image = sorted((data / "train" / "000012" / "rgb").glob("*"))[0]
    pixels = np.array(Image.open(image))
    pixels[0, 0] = 255 - pixels[0, 0]
    Image.fromarray(pixels).save(image, quality=100)
    after_image = run_dir(ctx, "holepuncher", "SSPE-ours", 0)
    assert after_image != first
    mask = sorted((data / "train" / "000012" / "mask_visib").glob("*.png"))[0]
    m = np.array(Image.open(mask))
    m[0, 0] = 255 - m[0, 0]
    Image.fromarray(m).save(mask)
    assert run_dir(ctx, "holepuncher", "SSPE-ours", 0) not in (first, after_image)


def test_check_reproduces_a_committed_cell_and_catches_an_edited_number(quick, tmp_path):
    import shutil

    from sspe.experiments.check import check_study, main as check_main

    _, out, _, _ = quick
    copy = tmp_path / "results"
    shutil.copytree(out, copy)
    lines = []
    assert check_study(copy, "study_a", log=lines.append), lines
    assert any("identical" in line for line in lines)
    assert check_study(copy, "study_c", log=lines.append), lines
    # files of two commits: one cell of each is rerun
    other = sorted((copy / "study_a").rglob("*.json"))[-1]
    payload = json.loads(other.read_text())
    payload["provenance"]["git"]["commit"] = "f" * 40
    other.write_text(json.dumps(payload))
    lines = []
    assert check_study(copy, "study_a", log=lines.append), lines
    reruns = [line for line in lines if "rerun" in line]
    assert len(reruns) == 2 and other.name in reruns[1], lines
    # edit one per-image error of the file that is rerun: the check must fail
    target = sorted((copy / "study_a").rglob("*.json"))[0]
    payload = json.loads(target.read_text())
    method = next(iter(payload["methods"].values()))
    record = next(r for r in method["per_image"] if r["valid"])
    record["add_error_mm"] += 1e-6
    target.write_text(json.dumps(payload))
    lines = []
    assert not check_study(copy, "study_a", log=lines.append)
    assert any("DIFFERENT" in line and "per-image records equal" in line for line in lines)
    assert check_main(["--results", str(copy), "--studies", "nope"]) == 2


def test_check_leaves_stale_folders_aside_and_checks_a_regeneration_in_next(quick, tmp_path, monkeypatch):
    import shutil

    from sspe.experiments import check

    _, out, _, _ = quick
    copy = tmp_path / "results"
    shutil.copytree(out / "study_a", copy / "next" / "study_a")  # a regeneration, cell by cell
    shutil.copytree(out / "study_a", copy / "study_a")
    cell = sorted((copy / "study_a" / "tiny").rglob("*.json"))[0]
    payload = json.loads(cell.read_text())
    payload["config"]["model"]["translation"] = "size"  # as written before the default changed
    next(iter(payload["methods"].values()))["per_image"][0]["add_error_mm"] = 1e9
    cell.write_text(json.dumps(payload))
    lines = []
    assert not check.check_study(copy, "study_a", log=lines.append)  # not listed: it fails
    monkeypatch.setitem(check.STALE, "study_a/tiny", "the old head; regenerated in next/study_a/tiny")
    lines = []
    assert check.check_study(copy, "study_a", log=lines.append), lines
    assert any("files not rerun: the old head" in line for line in lines) and not any("rerun " in l for l in lines)
    lines = []
    assert check.check_study(copy, "next/study_a", log=lines.append), lines
    assert any("identical" in line for line in lines)


def test_gap_table_recounts_the_files(quick):
    from sspe.experiments.summary import GAP_ROWS, gap_table, median_error_pct

    _, out, _, _ = quick
    table = gap_table(out / "study_a", "test_lmo")
    assert [r[0] for r in table.rows] == list(GAP_ROWS)
    files = {p.name: load_results(p) for p in (out / "study_a" / "tiny" / "holepuncher").glob("*_test_lmo_seed0.json")}
    ref = files["reference_test_lmo_seed0.json"].methods
    want = {"SSPE-lc": files["SSPE-lc_test_lmo_seed0.json"].methods["SSPE-lc"],
            "keypoint head": ref["keypoint head"], "voting": ref["voting"]}
    rows = {r[0]: r for r in table.rows}
    for name, method in want.items():
        assert rows[name][1].mean == pytest.approx(method.summary.add_recall)
        median = median_error_pct(method)
        assert (rows[name][2] is None) if not np.isfinite(median) else rows[name][2].mean == pytest.approx(median)
    other = dataclasses.replace(files["SSPE-lc_test_lmo_seed0.json"], dataset="other-simulated")
    with pytest.raises(ValueError, match="one setting"):
        gap_table([*load_results_dir(out / "study_a"), other], "test_lmo")


def test_every_study_has_one_run_signature():
    import inspect

    from sspe.experiments import STUDIES

    for name, (_, run) in STUDIES.items():
        params = inspect.signature(run).parameters
        assert list(params)[:2] == ["ctx", "workers"], name
        keyword = {k for k, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}
        assert {"objects", "seeds", "variants"} <= keyword, (name, keyword)


def test_study_c_leaves_itself_out_of_a_selection_without_its_object_or_variants(tmp_path):
    from sspe.experiments import study_c
    from sspe.experiments.common import StudyContext
    from sspe.scale.studies import study_scale

    ctx = StudyContext(data=tmp_path, out=tmp_path / "out", work=tmp_path / "work", scale=study_scale("tiny"),
                       command="python -m sspe.experiments c", progress=False)
    assert study_c.run(ctx, objects=["ape"] if ctx.scale.feature_object != "ape" else ["can"]) == []
    assert study_c.run(ctx, variants=["SSPE-r"]) == []
    assert not (tmp_path / "out").exists()  # nothing was computed or written


def test_studies_have_names_that_say_what_they_are_and_keep_their_letters():
    from sspe.experiments import STUDIES, STUDY_NAMES, study_key

    assert set(STUDY_NAMES.values()) == set(STUDIES)  # every study has a name
    assert study_key("heads") == study_key("a") == "a" and study_key("paper-vs-code") == "d"
    with pytest.raises(ValueError, match="unknown study 'e'"):
        study_key("e")


def test_e2e_features_clusters_given_end_to_end_models(quick, tmp_path, capsys):
    from sspe.experiments import e2e_features, study_c

    data, _, work, _ = quick
    runs = {p.parent.name.split("_seed")[0]: p for p in (work / "study_b" / "tiny" / "holepuncher").glob("*/last.pt")}
    assert set(runs) == set(study_c.VARIANTS)
    out = tmp_path / "results"
    base = ["--data", str(data), "--out", str(out), "--work", str(tmp_path / "work"), "--scale", "tiny"]
    argv = [*base, "--model", f"SSPE-r={runs['SSPE-r']}", "--model", f"SSPE-ours={runs['SSPE-ours']}"]
    assert e2e_features.main(argv) == 0
    (result,) = (out / "study_c" / "tiny" / study_c.END_TO_END).glob("*.json")
    r = load_results(result)
    assert r.study == "feature_clustering" and r.dataset == "synthetic-tiny"
    assert set(r.payload["silhouette"]) == {"SSPE-r", "SSPE-ours"}
    assert r.provenance.command.startswith("python -m sspe.experiments.e2e_features")
    assert {m["variant"] for m in r.config["models"].values()} == {"SSPE-r", "SSPE-ours"}
    # bad input: one line naming the argument, exit status 2
    capsys.readouterr()
    assert e2e_features.main([*base, "--model", f"SSPE-r={runs['SSPE-r']}"]) == 2
    assert "expected one model each of" in capsys.readouterr().err
    assert e2e_features.main([*base, "--model", f"SSPE-r={runs['SSPE-ours']}",
                              "--model", f"SSPE-ours={runs['SSPE-ours']}"]) == 2
    assert "holds a SSPE-ours model" in capsys.readouterr().err
    assert e2e_features.main([*base, "--model", "SSPE-r", "--model", "SSPE-ours=x"]) == 2
    assert "expected VARIANT=PATH" in capsys.readouterr().err


def test_a_field_level_scale_trains_and_tests_on_its_simulator(synth_root, tmp_path):
    """The sweep's scales: Study A's heads and voting read the level's simulator, which the files
    record; clean fields give voting exact keypoints."""
    import dataclasses

    from sspe.experiments import study_a
    from sspe.experiments.common import StudyContext
    from sspe.results import VOTING, load_results
    from sspe.scale.studies import study_scale
    from sspe.simulate import SIMULATORS

    scale = dataclasses.replace(study_scale("tiny"), name="tiny-clean", field_level=0.0, references=False)
    ctx = StudyContext(data=synth_root, out=tmp_path / "out", work=tmp_path / "work", scale=scale, command="t")
    files = study_a.run(ctx, objects=["holepuncher"], seeds=[0], variants=["SSPE-r"])
    assert files and all("/study_a/tiny-clean/" in f for f in files)
    for f in files:
        r = load_results(f)
        assert r.experiment["simulator"] == SIMULATORS["clean"].to_dict()
        assert r.methods[VOTING].summary.add_recall == 100.0  # exact vectors: exact keypoints
