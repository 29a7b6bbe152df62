"""Tests of sspe.train on the tiny synthetic benchmark: CLI run, resume, DDP, signals, bad input."""

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from sspe import train, trainer
from sspe.config import make_config
from sspe.data.bop import BopDataset
from sspe.nn import build_model
from sspe.schedule import lr_factor

OBJECT = "holepuncher"


def _args(root, out, *extra):
    return ["--preset", "tiny", "--variant", "SSPE-ours", "--object", OBJECT, "--data", str(root),
            "--out", str(out), "--threads", "1", *extra]


def _env():
    return {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}


def _log(out):
    return [json.loads(line) for line in (Path(out) / "log.jsonl").read_text().splitlines()]


def _state(out):
    return torch.load(Path(out) / "last.pt", weights_only=True)


def test_cli_tiny_run(synth_root, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "sspe.train", *_args(synth_root, out)], capture_output=True,
                          text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    cfg = make_config("SSPE-ours", "tiny")
    assert json.loads((out / "config.json").read_text()) == cfg.to_dict()
    log = _log(out)
    assert [r["step"] for r in log] == list(range(1, cfg.train.max_steps + 1))
    for r in log:
        for term in ("total", "seg", "vector", "pose", "triplet", "lr", "images_per_s"):
            assert math.isfinite(r[term]), (term, r)
        assert r["total"] == pytest.approx(r["seg"] + r["vector"] + 0.01 * r["pose"] + 0.1 * r["triplet"], rel=1e-4)
    assert [r["lr"] for r in log] == pytest.approx([1e-3, 1e-4, 1e-5, 1e-6])  # /10 after 50, 75, 90 %
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "finished" and run["world_size"] == 1 and run["device"] == "cpu"
    assert run["provenance"]["command"].startswith("python -m sspe.train") and run["provenance"]["versions"]["torch"]
    ckpt = _state(out)
    assert ckpt["step"] == 4 and ckpt["finished"] and ckpt["object"] == OBJECT and ckpt["obj_id"] == 12
    assert ckpt["kpts_3d"].shape == (9, 3) and "triplet" not in proc.stdout  # the bar goes to stderr
    # k of the "size" translation: the training split's median of t_z x RMS radius of the visible
    # pixels in normalised camera coordinates, computed here from the files
    bop = BopDataset(synth_root, "train", obj_id=12, min_visib_fract=cfg.train.min_visib_fract)
    values = []
    for i in range(len(bop)):
        s = bop[i]
        ys, xs = np.nonzero(s["mask"])
        if len(xs) < 2:
            continue
        K = s["K"]
        p = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]], axis=1)
        values.append(s["t"][2] * np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()))
    k = float(np.median(values))
    assert k != pytest.approx(cfg.model.size_prior_mm)  # not the config's placeholder
    assert ckpt["size_prior_mm"] == pytest.approx(k, rel=1e-6) and run["size_prior_mm"] == ckpt["size_prior_mm"]
    assert float(ckpt["model"]["head.size_prior_mm"]) == pytest.approx(k, rel=1e-6)  # with the weights


def test_warm_up_and_two_phases_in_a_run(synth_root, tmp_path):
    out = tmp_path / "run"
    extra = ("--set", "train.warmup_steps=3", "--set", "train.pose_after_steps=2", "--set", "train.ckpt_every=10")
    assert train.main(_args(synth_root, out, *extra, "--stop-after-steps", "2")) == 0
    torch.manual_seed(0)  # the run's initial weights (train.seed 0)
    initial = build_model(make_config("SSPE-ours", "tiny")).state_dict()
    after_phase_one = _state(out)["model"]
    head = [k for k in initial if k.startswith("head.phi")]
    assert head and all(torch.equal(after_phase_one[k], initial[k]) for k in head)  # no pose gradient yet
    assert not torch.equal(after_phase_one["pvnet.backbone.conv1.weight"], initial["pvnet.backbone.conv1.weight"])
    assert train.main(_args(synth_root, out, *extra, "--resume")) == 0
    final = _state(out)["model"]
    assert any(not torch.equal(final[k], initial[k]) for k in head)  # the pose terms joined
    log = _log(out)
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    # the rate after step s (that of step s + 1): min(1, (s + 1) / 3) x 0.1 per milestone (steps 2, 3, 4)
    assert [r["lr"] for r in log] == pytest.approx([1e-3 * 2 / 3, 1e-4, 1e-5, 1e-6])
    for r in log[:2]:
        assert "pose" not in r and "triplet" not in r and r["total"] == pytest.approx(r["seg"] + r["vector"], rel=1e-5)
    for r in log[2:]:
        assert r["total"] == pytest.approx(r["seg"] + r["vector"] + 0.01 * r["pose"] + 0.1 * r["triplet"], rel=1e-4)


def test_resume_gives_the_same_weights(synth_root, tmp_path):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    extra = ("--set", "train.max_steps=5", "--set", "train.ckpt_every=10")
    assert train.main(_args(synth_root, whole, *extra)) == 0
    assert train.main(_args(synth_root, parts, *extra, "--stop-after-steps", "2")) == 0
    assert _state(parts)["step"] == 2 and not _state(parts)["finished"]
    assert train.main(_args(synth_root, parts, *extra, "--resume")) == 0
    a, b = _state(whole), _state(parts)
    assert a["step"] == b["step"] == 5 and b["finished"]
    assert a["model"].keys() == b["model"].keys()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"] == 5
    la, lb = _log(whole), _log(parts)
    assert [r["step"] for r in lb] == [1, 2, 3, 4, 5]
    assert [r["total"] for r in la] == [r["total"] for r in lb]
    assert json.loads((parts / "run.json").read_text())["resumed_from"] == 2


def test_resume_truncates_the_log_to_the_checkpoint(synth_root, tmp_path, monkeypatch):
    out = tmp_path / "run"
    monkeypatch.setenv(train.STOP_ENV, "3")  # the environment's way to simulate an interruption
    assert train.main(_args(synth_root, out, "--set", "train.ckpt_every=10")) == 0
    monkeypatch.delenv(train.STOP_ENV)
    assert _state(out)["step"] == 3
    with open(out / "log.jsonl", "a") as f:  # a step logged after the checkpoint, then a crash
        f.write(json.dumps({"step": 4, "total": 0.0}) + "\n")
    assert train.main(_args(synth_root, out, "--resume")) == 0
    assert [r["step"] for r in _log(out)] == [1, 2, 3, 4] and "seg" in _log(out)[-1]


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(synth_root, tmp_path, monkeypatch, capsys):
    calls = {"n": 0}
    real = trainer.total_loss

    def poisoned(outputs, batch, config, generator=None):
        loss, terms = real(outputs, batch, config, generator=generator)
        calls["n"] += 1
        if calls["n"] == 3:
            terms["pose"] = torch.tensor(float("nan"))
            loss = loss * float("nan")
        return loss, terms

    monkeypatch.setattr(trainer, "total_loss", poisoned)
    out = tmp_path / "run"
    assert train.main(_args(synth_root, out, "--set", "train.ckpt_every=2")) == 3
    err = capsys.readouterr().err
    assert "non-finite loss at step 3" in err and "pose = nan" in err and "step 2" in err
    assert _state(out)["step"] == 2
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed" and "pose" in run["error"]
    assert [r["step"] for r in _log(out)] == [1, 2]


def test_refuses_a_mismatched_checkpoint(synth_root, tmp_path, capsys):
    out = tmp_path / "run"
    assert train.main(_args(synth_root, out, "--stop-after-steps", "1")) == 0
    capsys.readouterr()
    assert train.main(_args(synth_root, out)) == 2  # no silent overwrite
    assert "pass --resume" in capsys.readouterr().err
    args = _args(synth_root, out, "--resume")
    other_variant = [a if a != "SSPE-ours" else "SSPE-r" for a in args]
    assert train.main(other_variant) == 2
    assert "variant 'SSPE-ours' (checkpoint) vs 'SSPE-r'" in capsys.readouterr().err
    other_object = [a if a != OBJECT else "can" for a in args]
    assert train.main(other_object) == 2
    assert "object id 12 (checkpoint) vs 5" in capsys.readouterr().err
    assert train.main(args + ["--set", "model.n_keypoints=8"]) == 2
    assert "keypoint count 9 (checkpoint) vs 8" in capsys.readouterr().err
    (out / "last.pt").write_bytes(b"garbage")
    assert train.main(args) == 2
    assert "not a readable sspe checkpoint" in capsys.readouterr().err


def test_bad_input_messages(synth_root, tmp_path, capsys):
    assert train.main(_args(synth_root, tmp_path / "a", "--object", "teapot")) == 2
    err = capsys.readouterr().err
    assert "teapot" in err and "holepuncher" in err  # lists the valid names
    assert train.main(_args(tmp_path / "missing", tmp_path / "b")) == 2
    assert "make_synthetic.py" in capsys.readouterr().err  # says how to get data
    assert train.main(_args(synth_root, tmp_path / "c", "--set", "train.batchsize=4")) == 2
    assert "valid fields" in capsys.readouterr().err
    assert train.main(_args(synth_root, tmp_path / "d", "--set", "oops")) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main(_args(synth_root, tmp_path / "e", "--variant", "SSPE-x"))
    assert "SSPE-ours" in capsys.readouterr().err  # argparse lists the variants
    assert train.parse_overrides(["train.input_size=[96, 96]", "model.pretrained=/w.pth"]) == {
        "train.input_size": (96, 96), "model.pretrained": "/w.pth"}  # parsed against the field types
    from sspe.config import parse_overrides

    assert parse_overrides is train.parse_overrides  # one parser, in sspe.config
    allowed = ("train.first_pass_size",)
    assert parse_overrides(["train.first_pass_size=[256,256]"], allowed) == {"train.first_pass_size": (256, 256)}
    with pytest.raises(ValueError, match=r"--set train.lr: only the test-time settings \['train.first_pass_size'\]"):
        parse_overrides(["train.lr=0.1"], allowed)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["=3"], allowed)


def test_sigterm_saves_a_checkpoint_and_exits(synth_root, tmp_path):
    out = tmp_path / "run"
    args = _args(synth_root, out, "--set", "train.max_steps=100000", "--set", "train.ckpt_every=100000")
    proc = subprocess.Popen([sys.executable, "-m", "sspe.train", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=_env())
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            log = out / "log.jsonl"
            if log.is_file() and len(log.read_text().splitlines()) >= 3:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM" in err and "Traceback" not in err
    ckpt = _state(out)
    assert ckpt["step"] >= 3 and ckpt["step"] == _log(out)[-1]["step"] and not ckpt["finished"]
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_with_gloo_agree(synth_root, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "sspe.train",
           *_args(synth_root, out, "--device", "cpu", "--set", "train.batch_size=4")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["world_size"] == 2 and run["status"] == "finished"
    assert len(run["parameter_digests"]) == 2 and run["ranks_agree"]  # same final weights on both ranks
    assert run["provenance"]["command"].startswith("torchrun --nproc_per_node 2 -m sspe.train")
    assert [r["step"] for r in _log(out)] == [1, 2, 3, 4]  # only rank 0 writes
    assert _state(out)["data"]["world_size"] == 2


def test_distributed_environment_and_digest(monkeypatch):
    from sspe import distributed

    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "LOCAL_WORLD_SIZE"):
        monkeypatch.delenv(name, raising=False)
    assert distributed.from_env() == distributed.DistInfo()  # a plain process: rank 0 of 1
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("RANK", "3")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "2")
    info = distributed.from_env()
    assert (info.rank, info.local_rank, info.world_size, info.active, info.is_main) == (3, 1, 4, True, False)
    monkeypatch.setenv("RANK", "4")
    with pytest.raises(ValueError, match="inconsistent torchrun environment"):
        distributed.from_env()
    monkeypatch.setenv("RANK", "x")
    with pytest.raises(ValueError, match="RANK an integer"):
        distributed.from_env()
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    assert distributed.parameter_digest(a) == distributed.parameter_digest(b)
    with torch.no_grad():
        b.bias[0] += 1e-7
    assert distributed.parameter_digest(a) != distributed.parameter_digest(b)


def test_main_leaves_the_thread_count_as_it_was(synth_root, tmp_path):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        train.main(_args(synth_root, tmp_path / "run", "--object", "teapot"))  # fails after --threads 1 is read
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


# --------------------------------------------------------------------------- reliability (issue 13)
def _unwritable(tmp_path) -> Path:
    """An existing folder this process cannot write in (root ignores permissions: /sys then)."""
    if os.geteuid() == 0:
        return Path("/sys")
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    return folder


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("python -m sspe.train: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_second_run_into_the_same_folder_is_refused(synth_root, tmp_path, capsys):
    """Item 1: two runs into one --out; the second exits 2 naming the first's pid, touching nothing."""
    out = tmp_path / "run"
    args = _args(synth_root, out, "--seed", "0", "--set", "train.max_steps=100000", "--set",
                 "train.ckpt_every=100000")
    first = subprocess.Popen([sys.executable, "-m", "sspe.train", *args], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=_env())
    try:
        deadline = time.time() + 240
        while time.time() < deadline and first.poll() is None and not (
                (out / "log.jsonl").is_file() and (out / "log.jsonl").read_text().count("\n") >= 1):
            time.sleep(0.2)
        assert first.poll() is None, first.stderr.read()
        before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "log.jsonl"}
        second = _args(synth_root, out, "--seed", "7", "--set", "train.max_steps=6")
        assert train.main(second) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert f"in use by process {first.pid}" in line and str(out) in line
        assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != "log.jsonl"} == before
        assert json.loads((out / "config.json").read_text())["train"]["seed"] == 0
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 128 + signal.SIGTERM
    step = _state(out)["step"]  # the lock died with its process: the run continues
    assert train.main([*args, "--resume", "--stop-after-steps", str(step + 1)]) == 0
    assert _state(out)["step"] == step + 1


def test_resume_refuses_other_settings_and_other_data(synth_root, tmp_path, capsys):
    """Item 2: --resume with another lr or dataset is refused, listing the differences;
    --new-settings continues with them, honestly (the optimiser's rate) and on the record."""
    out, extra = tmp_path / "run", ("--set", "train.max_steps=5", "--set", "train.ckpt_every=10")
    assert train.main(_args(synth_root, out, *extra, "--stop-after-steps", "2")) == 0
    config = (out / "config.json").read_text()
    capsys.readouterr()
    assert train.main(_args(synth_root, out, *extra, "--set", "train.lr=0.5", "--resume")) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "train.lr 0.001 (checkpoint) vs 0.5 (this run)" in line and "--new-settings" in line
    assert train.main(_args(synth_root, out, "--set", "train.max_steps=20", "--resume")) == 2
    assert "train.max_steps 5 (checkpoint) vs 20" in capsys.readouterr().err
    assert (out / "config.json").read_text() == config  # the refusals left the record alone
    other = Path(shutil.copytree(synth_root, tmp_path / "other"))
    gt_path = other / "train" / "000012" / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_t_m2c"][2] += 5.0
    gt_path.write_text(json.dumps(gt))
    assert train.main(_args(other, out, *extra, "--resume")) == 2
    assert "--data" in _one_error_line(capsys.readouterr().err)
    assert train.main(_args(synth_root, out, *extra, "--set", "train.lr=0.5", "--new-settings")) == 2
    assert "needs --resume" in capsys.readouterr().err
    assert train.main(_args(synth_root, out, *extra, "--set", "train.lr=0.5", "--resume", "--new-settings")) == 0
    assert "train.lr 0.001 (checkpoint) vs 0.5" in capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["resumed_with_changes"] == ["train.lr 0.001 (checkpoint) vs 0.5 (this run)"]
    assert json.loads((out / "config.json").read_text())["train"]["lr"] == 0.5
    log = _log(out)
    for r in log[2:]:  # the rate the optimiser used after the resume is the new one
        assert r["lr"] == pytest.approx(0.5 * lr_factor(r["step"], 5, (0.5, 0.75, 0.9), 0.1))
    assert _state(out)["config"]["train"]["lr"] == 0.5


def test_resume_accepts_the_same_data_under_another_path(synth_root, tmp_path):
    out, extra = tmp_path / "run", ("--set", "train.max_steps=3", "--set", "train.ckpt_every=10")
    assert train.main(_args(synth_root, out, *extra, "--stop-after-steps", "1")) == 0
    copy = Path(shutil.copytree(synth_root, tmp_path / "copy"))
    assert train.main(_args(copy, out, *extra, "--resume", "--set", "train.log_every=5")) == 0  # untracked


def test_a_crash_mid_training_marks_the_run_failed(synth_root, tmp_path, capsys, monkeypatch):
    """Item 4: a mask that disappears mid-run: exit 2 naming it, run.json "failed" with the error."""
    data = Path(shutil.copytree(synth_root, tmp_path / "data"))
    out = tmp_path / "run"
    real = trainer.BopDataset.__getitem__
    calls = {"n": 0}

    def vanishing(self, index):
        calls["n"] += 1
        if calls["n"] == 5:  # during the third step: the masks of the training split go away
            for scene in (data / "train").iterdir():
                shutil.rmtree(scene / "mask_visib", ignore_errors=True)
        return real(self, index)

    monkeypatch.setattr(trainer.BopDataset, "__getitem__", vanishing)
    monkeypatch.setattr(trainer, "size_prior", lambda *args: 40.0)  # its reads would move the count
    assert train.main(_args(data, out)) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "missing mask" in line and "mask_visib" in line
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed" and "missing mask" in run["error"] and run["final_step"] == 2


def test_bad_set_values_and_outputs_are_one_line_exit_2(synth_root, tmp_path, capsys):
    """Items 3 and 7: --set values are parsed against the field types before anything is written;
    an --out that is a file or cannot be written is named."""
    for item, expected in (("train.batch_size=true", "expected train.batch_size an int, got True"),
                           ('train.amp="no"', "expected train.amp true or false, got 'no'"),
                           ("train.lr=Infinity", "expected train.lr a finite number, got inf"),
                           ("train.lr=abc", "expected train.lr a finite number, got 'abc'")):
        out = tmp_path / item.split("=")[0]
        assert train.main(_args(synth_root, out, "--set", item)) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert expected in line and f"--set {item}" in line
        assert not out.exists()  # refused before the run folder exists
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert train.main(_args(synth_root, a_file)) == 2
    assert f"{a_file} exists and is not a folder" in _one_error_line(capsys.readouterr().err)
    locked = _unwritable(tmp_path)
    assert train.main(_args(synth_root, locked)) == 2
    assert f"cannot write in {locked}" in _one_error_line(capsys.readouterr().err)


def test_cli_reports_a_bad_file_in_one_line(synth_root, tmp_path):
    out = tmp_path / "run"
    (out).mkdir()
    (out / "last.pt").write_bytes(b"")
    proc = subprocess.run([sys.executable, "-m", "sspe.train", *_args(synth_root, out, "--resume")],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 2 and "last.pt is not a readable sspe checkpoint" in _one_error_line(proc.stderr)


def test_temporaries_of_a_killed_save_and_a_torn_log_line_are_cleaned(synth_root, tmp_path, capsys):
    """Items 8 and 5: a SIGKILL mid-save leaves .last.pt.*.tmp, mid-log a torn last line; the
    next start removes the one and drops the other."""
    out, extra = tmp_path / "run", ("--set", "train.max_steps=4", "--set", "train.ckpt_every=10")
    assert train.main(_args(synth_root, out, *extra, "--stop-after-steps", "2")) == 0
    stale = [out / ".last.pt.k3j4_x.tmp", out / ".run.json.a1b2c3.tmp"]
    for path in stale:
        path.write_bytes(b"half a file")
    with open(out / "log.jsonl", "a") as f:
        f.write('{"step": 3, "epoch": 0, "lr": 0.00')
    assert train.main(_args(synth_root, out, *extra, "--resume")) == 0
    assert "removed 2 temporary file(s)" in capsys.readouterr().err
    assert not any(p.exists() for p in stale)
    assert [r["step"] for r in _log(out)] == [1, 2, 3, 4]
    with open(out / "log.jsonl", "r+") as f:  # a bad line that is not the last is an error naming it
        lines = f.read().splitlines()
        f.seek(0)
        f.write("\n".join([lines[0], "{oops", *lines[1:]]) + "\n")
    (out / "last.pt").unlink()
    assert train.main(_args(synth_root, out, *extra, "--resume")) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{out / 'log.jsonl'}: line 2 is not a JSON record" in line


CLOCKS = ("train_wall_s", "train_cpu_s", "eval_s")


def test_learning_curve_points_resume_and_weights(synth_root, tmp_path, capsys):
    from sspe.learning_curve import read_curve

    base = ("--set", "train.max_steps=5", "--set", "train.ckpt_every=2")
    curve = ("--set", "train.eval_every=2", "--set", "train.eval_images=2")
    whole, parts, plain = tmp_path / "whole", tmp_path / "parts", tmp_path / "plain"
    assert train.main(_args(synth_root, whole, *base, *curve)) == 0
    points = read_curve(whole)
    assert [p["step"] for p in points] == [0, 2, 4, 5]  # step 0, every 2 steps, the last step
    assert [p["images"] for p in points] == [0, 4, 8, 10]  # batch 2
    for p in points:
        assert p["n_images"] == 2 and p["split"] == "test_lm" and p["metric"] in ("ADD", "ADD-S")
        assert 0 <= p["mask_iou"] <= 1 and 0 <= p["add_recall"] <= 100 and 0 <= p["head_add_recall"] <= 100
        assert p["angle_deg"] is None or 0 <= p["angle_deg"] <= 180
        assert len(p["angle_deg_per_keypoint"]) == len(p["kpt_err_px_per_keypoint"]) == 9
    assert [p["train_wall_s"] for p in points] == sorted(p["train_wall_s"] for p in points)
    assert points[0]["train_wall_s"] == 0 and points[-1]["train_cpu_s"] > 0
    run = json.loads((whole / "run.json").read_text())
    assert run["curve"]["file"] == "curve.jsonl" and len(run["curve"]["instances"]) == 2

    # interrupted after step 3 (checkpoint at 3); then, as if killed later, a point past the
    # checkpoint and a torn line: the resumed run drops both and measures them again
    assert train.main(_args(synth_root, parts, *base, *curve, "--stop-after-steps", "3")) == 0
    assert [p["step"] for p in read_curve(parts)] == [0, 2]
    with open(parts / "curve.jsonl", "a") as f:
        f.write(json.dumps({"step": 4, "angle_deg": -1.0}) + "\n" + '{"step": 5, "ang')
    assert train.main(_args(synth_root, parts, *base, *curve, "--resume")) == 0
    resumed = read_curve(parts)
    assert [p["step"] for p in resumed] == [0, 2, 4, 5]
    for a, b in zip(points, resumed):
        assert {k: v for k, v in a.items() if k not in CLOCKS} == {k: v for k, v in b.items() if k not in CLOCKS}
    assert resumed[2]["train_wall_s"] >= resumed[1]["train_wall_s"]  # the clock came with the checkpoint

    # measuring the curve changes nothing the run computes
    assert train.main(_args(synth_root, plain, *base)) == 0
    assert not (plain / "curve.jsonl").exists()
    for other in (parts, plain):
        a, b = _state(whole)["model"], _state(other)["model"]
        assert all(torch.equal(a[k], b[k]) for k in a), other

    capsys.readouterr()
    assert train.main(_args(synth_root, tmp_path / "bad", *base, *curve, "--set", "train.eval_split=test_none")) == 2
    assert "test_none" in capsys.readouterr().err


def test_read_curve_refuses_a_damaged_line(tmp_path):
    from sspe.learning_curve import append_point, read_curve

    path = tmp_path / "curve.jsonl"
    with pytest.raises(ValueError, match="no learning curve"):
        read_curve(tmp_path)
    append_point(path, {"step": 2, "angle_deg": 40.0})
    append_point(path, {"step": 0, "angle_deg": 50.0})
    assert [p["step"] for p in read_curve(tmp_path)] == [0, 2]  # in step order
    with open(path, "a") as f:
        f.write("not json\n" + json.dumps({"step": 4}) + "\n")
    with pytest.raises(ValueError, match="line 3 is not a JSON record"):
        read_curve(path)


# --------------------------------------------------------------------------- the public function


def test_train_function_matches_the_command_line_and_records_an_equivalent_command(synth_root, tmp_path):
    """train() is what main() calls: the same weights as the command line's run, a RunSummary, and
    a run.json command that parses back to the same settings."""
    cfg = make_config("SSPE-ours", "tiny", **{"train.lr": 2e-3})
    first = train.train(cfg, synth_root, OBJECT, tmp_path / "fn", threads=1, stop_after_steps=2)
    assert (first.status, first.step, first.exit_code, first.resumed_from) == ("stopped", 2, 0, None)
    assert first.checkpoint == tmp_path / "fn" / "last.pt" and first.checkpoint.is_file()
    rest = train.train(cfg, synth_root, OBJECT, tmp_path / "fn", threads=1, resume=True)
    assert (rest.status, rest.step, rest.total_steps, rest.resumed_from) == ("finished", 4, 4, 2)
    assert rest.run["status"] == "finished" and rest.run == json.loads((tmp_path / "fn" / "run.json").read_text())
    assert first.run["history"] == []  # the steps 0-2 of the first call stay on record after the resume
    (earlier,) = rest.run["history"]
    assert (earlier["from_step"], earlier["to_step"], earlier["status"]) == (0, 2, "stopped")
    assert earlier["command"] == first.run["command"] and earlier["git"] == first.run["provenance"]["git"]
    command = rest.run["command"].split()
    assert command[:3] == ["python", "-m", "sspe.train"] and "--set=train.lr=0.002" in command
    args = train.build_parser().parse_args(command[3:])
    again = make_config(args.variant, args.preset, **train.parse_overrides(args.overrides))
    assert again == cfg and args.resume and args.threads == 1  # the command regenerates these settings
    assert train.main(_args(synth_root, tmp_path / "cli", "--set", "train.lr=0.002")) == 0
    a, b = _state(tmp_path / "fn")["model"], _state(tmp_path / "cli")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # interrupted + resumed in-process == one CLI run


def test_train_function_bad_input(synth_root, tmp_path):
    cfg = make_config("SSPE-ours", "tiny")
    with pytest.raises(ValueError, match="sspe.config.Config"):
        train.train(cfg.to_dict(), synth_root, OBJECT, tmp_path / "a")
    with pytest.raises(ValueError, match="positive number"):
        train.train(cfg, synth_root, OBJECT, tmp_path / "a", threads=0)
    with pytest.raises(ValueError, match="stop_after_steps >= 1"):
        train.train(cfg, synth_root, OBJECT, tmp_path / "a", stop_after_steps=0)
    with pytest.raises(ValueError, match="needs --resume"):
        train.train(cfg, synth_root, OBJECT, tmp_path / "a", new_settings=True)
    with pytest.raises(ValueError, match="holepunch"):
        train.train(cfg, synth_root, "holepunch", tmp_path / "a")
    assert not (tmp_path / "a").exists()  # nothing written


def test_a_keypoint_translation_run_carries_the_objects_keypoints(synth_root, tmp_path):
    """model.translation=keypoints end to end: the head's keypoints_mm buffer is the object's kpts_3d,
    set at the start and saved with the weights, and every loss term stays finite."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "sspe.train", *_args(synth_root, out, "--set",
                                                                      "model.translation=keypoints")],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    ckpt = _state(out)
    torch.testing.assert_close(ckpt["model"]["head.keypoints_mm"], ckpt["kpts_3d"].float())
    assert float(ckpt["kpts_3d"].abs().sum()) > 0
    assert all(math.isfinite(r["pose"]) and math.isfinite(r["total"]) for r in _log(out))
