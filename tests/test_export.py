"""Tests of sspe.export: the shipped model file (half precision, weights only), its record, bad input."""

import hashlib
import json
import subprocess
import sys

from pathlib import Path

import pytest
import torch

from sspe import checkpoint as ckpt_io
from sspe import export, train
from sspe.evaluate import load_model
from sspe.experiments.e2e_limits import ROWS
from sspe.learning_curve import ORACLE_KEYS

OBJECT = "holepuncher"


@pytest.fixture(scope="module")
def run(synth_root, tmp_path_factory):
    """A finished tiny run with a learning curve (2 points on 2 test_lm images)."""
    out = tmp_path_factory.mktemp("export") / "run"
    argv = ["--preset", "tiny", "--variant", "SSPE-ours", "--object", OBJECT, "--data", str(synth_root),
            "--out", str(out), "--threads", "1", "--set", "train.eval_every=4", "--set", "train.eval_images=2",
            "--set", 'train.eval_split="test_lm"']
    assert train.main(argv) == 0
    return out


def test_shipped_checkpoint_keeps_the_weights_in_half_precision(run):
    ckpt = ckpt_io.load_checkpoint(run / "last.pt")
    shipped = export.shipped_checkpoint(ckpt)
    assert set(shipped) == set(export.SHIPPED_KEYS) | {"shipped"}
    assert "optimizer" not in shipped and "rng" not in shipped
    assert shipped["shipped"] == {"dtype": "float16", "from_step": ckpt["step"], "settings": {}}
    for key, value in ckpt["model"].items():
        got = shipped["model"][key]
        if value.is_floating_point():
            assert got.dtype == torch.float16 and torch.equal(got, value.half()), key
        else:  # BatchNorm's num_batches_tracked
            assert got.dtype == value.dtype and torch.equal(got, value), key
    changed = export.shipped_checkpoint(ckpt, settings={"train.first_pass_size": (128, 96)})
    assert changed["config"]["train"]["first_pass_size"] == [128, 96]
    assert changed["shipped"]["settings"] == {"train.first_pass_size": [128, 96]}
    assert {k: v for k, v in changed["config"].items() if k != "train"} == {
        k: v for k, v in ckpt["config"].items() if k != "train"}
    with pytest.raises(ValueError, match="only the test-time settings"):
        export.shipped_checkpoint(ckpt, settings={"train.lr": 1.0})
    with pytest.raises(ValueError, match="first_pass_size"):
        export.shipped_checkpoint(ckpt, settings={"train.first_pass_size": (4, 4)})
    with pytest.raises(ValueError, match="floating-point dtype"):
        export.shipped_checkpoint(ckpt, torch.int8)
    with pytest.raises(ValueError, match="training checkpoint"):
        export.shipped_checkpoint({"format": "other"})


def test_export_writes_a_weights_only_file_and_its_record(run, synth_root, tmp_path):
    out = tmp_path / "models" / "m.pt"
    proc = subprocess.run([sys.executable, "-m", "sspe.export", "--checkpoint", str(run / "last.pt"), "--out", str(out),
                           "--data", str(synth_root), "--check-data", str(synth_root), "--threads", "1",
                           "--set", "train.first_pass_size=[96,96]"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    loaded = torch.load(out, weights_only=True)  # no code runs on loading
    assert loaded["format"] == ckpt_io.FORMAT and loaded["shipped"]["dtype"] == "float16"
    assert loaded["config"]["train"]["first_pass_size"] == [96, 96]
    record = json.loads(export.record_path(out).read_text())
    assert record["size_bytes"] == out.stat().st_size and record["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert record["training"]["provenance"]["command"].startswith("python -m sspe.train")
    assert record["provenance"]["command"].startswith("python -m sspe.export")
    assert [p["step"] for p in record["curve"]] == [0, 4]
    curve_images = record["metrics"]["curve_images"]
    assert curve_images["instances"] == record["training"]["curve"]["instances"]  # the curve's own images
    # the shipped weights measured again give the recorded numbers (up to the summation order of
    # another thread count: the export ran at 1 thread)
    again = export.measure(out, synth_root, "test_lm", len(curve_images["instances"]), seed=0)
    for key in ("angle_deg", "mask_iou", "kpt_err_px", "add_recall", "head_add_recall"):
        assert again[key] == pytest.approx(curve_images[key], rel=1e-5), key
    for split in export.CHECK_SPLITS:
        for prefix in ("all", "check"):
            assert record["metrics"][f"{prefix}_{split}"]["split"] == split
            assert set(record["metrics"][f"{prefix}_{split}"]["oracle_window"]) <= set(ORACLE_KEYS)
        limits = record["limits"][split]
        assert tuple(limits["rows"]) == ROWS and limits["data"] == str(synth_root)
        assert limits["rows"]["true_vectors"]["add_recall"] == 100.0  # exact vectors vote exact keypoints
    # the float32 network of the half-precision weights is the original's to half precision
    model, _, _ = load_model(out, torch.device("cpu"))
    original = ckpt_io.load_checkpoint(run / "last.pt")["model"]
    for key, value in model.state_dict().items():
        if value.is_floating_point():
            assert value.dtype == torch.float32
            assert torch.allclose(value, original[key], rtol=1e-3, atol=1e-4), key


def test_export_refuses_bad_runs(run, synth_root, tmp_path):
    args = dict(data=synth_root, check_data=synth_root)
    with pytest.raises(ValueError, match="over --max-mb"):
        export.export(run / "last.pt", tmp_path / "big.pt", max_mb=0.01, **args)
    assert not (tmp_path / "big.pt").exists()
    with pytest.raises(ValueError, match="a .pt file"):
        export.export(run / "last.pt", tmp_path / "m.onnx", **args)
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    ckpt = ckpt_io.load_checkpoint(run / "last.pt")
    ckpt_io.save_checkpoint(unfinished / "last.pt", {**ckpt, "finished": False})
    with pytest.raises(ValueError, match="has not finished"):
        export.export(unfinished / "last.pt", tmp_path / "u.pt", **args)
    with pytest.raises(FileNotFoundError, match="run.json"):  # allowed, but the run folder is incomplete
        export.export(unfinished / "last.pt", tmp_path / "u.pt", allow_unfinished=True, **args)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        export.export(tmp_path / "absent.pt", tmp_path / "x.pt", **args)


def test_bad_arguments_are_one_line_exit_2(run, synth_root, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:  # range-checked while parsing: argparse's one line
        export.main(["--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "m.pt"), "--data",
                     str(synth_root), "--check-data", str(synth_root), "--threads", "0"])
    assert exit_.value.code == 2 and "--threads" in capsys.readouterr().err


def test_read_record_checks_the_file_against_its_record(run, synth_root, tmp_path):
    out = tmp_path / "m.pt"
    export.export(run / "last.pt", out, synth_root, synth_root)
    model, cfg, ckpt, record = export.load_shipped(out)
    assert not model.training and cfg.variant == "SSPE-ours" == record["variant"] and ckpt["object"] == OBJECT
    other = tmp_path / "other.pt"
    shipped = torch.load(out, weights_only=True)
    shipped["step"] += 1
    torch.save(shipped, other)
    export.record_path(other).write_text(export.record_path(out).read_text())
    with pytest.raises(ValueError, match="not the file its record describes"):
        export.read_record(other)
    export.record_path(other).write_text(json.dumps({"kind": "study"}))
    with pytest.raises(ValueError, match="not a shipped-model record"):
        export.read_record(other)
    with pytest.raises(FileNotFoundError, match="make model"):
        export.read_record(tmp_path / "absent.pt")


# --------------------------------------------------------------------------- nothing destroyed (issue 26)


@pytest.fixture(scope="module")
def good_pair(run, synth_root, tmp_path_factory):
    """A shipped pair exported once; tests copy it (see :func:`_pair_at`)."""
    out = tmp_path_factory.mktemp("good") / "m.pt"
    export.export(run / "last.pt", out, synth_root, synth_root)
    return out


def _pair_at(good_pair, folder):
    out = folder / "m.pt"
    out.write_bytes(good_pair.read_bytes())
    export.record_path(out).write_bytes(export.record_path(good_pair).read_bytes())
    return out, (out.read_bytes(), export.record_path(out).read_bytes())


def _unchanged(out, before):
    assert (out.read_bytes(), export.record_path(out).read_bytes()) == before
    export.read_record(out)  # still a valid pair
    assert not list(out.parent.glob(".*.tmp")), "temporaries left behind"


def _argv(run, out, data, check_data, *extra):
    return ["--checkpoint", str(run / "last.pt"), "--out", str(out), "--data", str(data), "--check-data",
            str(check_data), "--threads", "1", *extra]


def test_a_failed_export_leaves_the_previous_pair_intact(run, synth_root, good_pair, tmp_path, capsys):
    """Defect 1: a misspelt --check-data (found after the model was written), a --max-mb too small
    (which unlinked the file) or an error during the measurements broke the shipped pair."""
    out, before = _pair_at(good_pair, tmp_path)
    assert export.main(_argv(run, out, synth_root, tmp_path / "misspelt")) == 2
    assert "--check-data" in capsys.readouterr().err
    _unchanged(out, before)
    assert export.main(_argv(run, out, synth_root, synth_root, "--max-mb", "0.01")) == 2
    assert "over --max-mb" in capsys.readouterr().err
    _unchanged(out, before)
    empty = tmp_path / "empty_split"  # a dataset folder whose test splits cannot be read: fails mid-measurement
    empty.mkdir()
    assert export.main(_argv(run, out, synth_root, empty)) == 2
    capsys.readouterr()
    _unchanged(out, before)
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit):
            export.main(_argv(run, out, synth_root, synth_root, "--max-mb", bad))
        assert "argument --max-mb" in capsys.readouterr().err
    _unchanged(out, before)


def test_a_killed_export_leaves_the_previous_pair_intact(run, synth_root, good_pair, tmp_path):
    out, before = _pair_at(good_pair, tmp_path)
    script = ("import sys, time; from sspe import export as E\n"
              "E.measure = lambda *a, **k: (print('measuring', flush=True), time.sleep(120))\n"
              f"E.main({_argv(run, out, synth_root, synth_root)!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "measuring"
        assert list(tmp_path.glob(".m.pt.*.tmp"))  # the new model is staged beside the old one
    finally:
        proc.kill()
        proc.wait()
    assert (out.read_bytes(), export.record_path(out).read_bytes()) == before
    export.read_record(out)
    export.export(run / "last.pt", out, synth_root, synth_root)  # the next export cleans the temporaries
    assert not list(tmp_path.glob(".*.tmp"))
    export.read_record(out)


def test_two_exports_into_one_out_cannot_both_run(run, synth_root, good_pair, tmp_path, capsys):
    """Defect 2: two exports into one --out both exited 0, the record possibly describing the other's model."""
    out, before = _pair_at(good_pair, tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import time; from sspe.rundir import lock_output; "
                               f"lock = lock_output({str(out)!r}); print('locked', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert export.main(_argv(run, out, synth_root, synth_root)) == 2
        assert f"is in use by process {holder.pid}" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    _unchanged(out, before)


def test_an_out_that_is_an_input_or_in_a_run_folder_is_refused(run, synth_root, tmp_path, capsys):
    """Defect 3: --out RUN/last.pt replaced the checkpoint (train --resume then died with KeyError)."""
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    for out, expected in ((run / "last.pt", "is the --checkpoint input"),
                          (run / "model.pt", "a training run"),
                          (synth_root / "m.pt", "lies inside the --data folder")):
        assert export.main(_argv(run, out, synth_root, synth_root)) == 2
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    assert not (run / "model.pt").exists() and not (synth_root / "m.pt").exists()


def test_a_full_disk_after_the_measurements_keeps_them_elsewhere(run, synth_root, good_pair, tmp_path, monkeypatch):
    """The record is written last, after minutes of measuring: a full disk there must not lose them,
    nor touch the previous pair."""
    import errno

    out, before = _pair_at(good_pair, tmp_path)
    real = export.atomic_write_json

    def full_at_the_record(path, payload, *a, **k):
        if Path(path).parent == out.parent:  # the staged record beside --out
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, payload, *a, **k)

    monkeypatch.setattr(export, "atomic_write_json", full_at_the_record)
    with pytest.raises(OSError, match="the measured model and its record was saved to") as info:
        export.export(run / "last.pt", out, synth_root, synth_root)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out)
    rescue = Path(info.value.strerror.split("saved to ")[1])
    monkeypatch.undo()
    _unchanged(out, before)
    rescued = export.read_record(rescue / out.name)  # a complete pair: the record vouches for the model
    good = json.loads(export.record_path(good_pair).read_text())
    assert rescued["sha256"] == good["sha256"] and set(rescued["metrics"]) == set(good["metrics"])
