"""Tests of sspe.rundir: one owner per run folder (across processes), temporaries, output checks."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sspe import rundir


def _holder(target: Path, kind: str = "folder"):
    """A process holding the lock of ``target`` until killed."""
    call = "lock_folder" if kind == "folder" else "lock_output"
    proc = subprocess.Popen([sys.executable, "-c", f"import time; from sspe.rundir import {call}; "
                             f"lock = {call}({str(target)!r}); print('locked', flush=True); time.sleep(60)"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_held_folder_is_refused_naming_the_holder_and_freed_when_it_dies(tmp_path):
    folder = tmp_path / "run"
    holder = _holder(folder)
    try:
        with pytest.raises(rundir.FolderBusy, match=f"{folder} is in use by process {holder.pid}"):
            rundir.lock_folder(folder)
    finally:
        holder.kill()  # SIGKILL: no clean-up, the kernel drops the lock
        holder.wait()
    with rundir.lock_folder(folder) as lock:
        assert lock.path.read_text() == f"{os.getpid()}\n"
        with pytest.raises(rundir.FolderBusy):  # a second open file in the same process is refused too
            rundir.lock_folder(folder)
    rundir.lock_folder(folder).release()


def test_an_output_file_lock_and_its_stale_temporaries(tmp_path):
    out = tmp_path / "res" / "r.json"
    holder = _holder(out, "output")
    try:
        with pytest.raises(rundir.FolderBusy, match=f"{out} is in use by process {holder.pid}"):
            rundir.lock_output(out)
    finally:
        holder.kill()
        holder.wait()
    stale = out.parent / ".r.json.x8k2.tmp"
    stale.write_text("{half")
    other = out.parent / ".s.json.x8k2.tmp"
    other.write_text("{half")
    with rundir.lock_output(out):
        assert not stale.exists() and other.exists()  # only this output's temporaries


def test_bad_folders_and_outputs_are_value_errors_naming_them(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match=f"{a_file} exists and is not a folder"):
        rundir.lock_folder(a_file)
    with pytest.raises(ValueError, match=f"{a_file} exists and is not a folder"):
        rundir.check_output_file(a_file / "r.json")
    with pytest.raises(ValueError, match=f"{tmp_path} is a folder"):
        rundir.check_output_file(tmp_path)
    unwritable = Path("/sys") if os.geteuid() == 0 else tmp_path / "ro"
    if os.geteuid() != 0:
        unwritable.mkdir()
        unwritable.chmod(0o555)
    with pytest.raises(ValueError, match=f"cannot write in {unwritable}"):
        rundir.lock_folder(unwritable)
    with pytest.raises(ValueError, match=f"cannot write {unwritable / 'r.json'}"):
        rundir.check_output_file(unwritable / "r.json")
    assert rundir.check_output_file(tmp_path / "new" / "r.json").parent.is_dir()
    assert list((tmp_path / "new").iterdir()) == []  # the probe left nothing


def test_clean_temporaries_leaves_other_owners_and_real_files(tmp_path):
    names = [".last.pt.k3j4.tmp", ".log.jsonl.tmp", ".obj.ply.extracting", ".ape_test_1f2e.npz.a8b.npz",
             "last.pt", "r.json", ".lock", ".config.json", "x.tmp"]
    for name in names:
        (tmp_path / name).write_text("x")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / ".a.json.1.tmp").write_text("x")
    owned = tmp_path / "train_run"
    owned.mkdir()
    (owned / rundir.LOCK_NAME).write_text("")
    (owned / ".last.pt.9.tmp").write_text("x")
    removed = rundir.clean_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted(names[:4] + [".a.json.1.tmp"])
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == sorted(names[4:])
    assert (owned / ".last.pt.9.tmp").exists()  # its own run cleans it


def test_an_output_that_is_an_input_or_in_anothers_folder_is_refused(tmp_path):
    """Issue 26: ``sspe.evaluate --out RUN/last.pt`` replaced the checkpoint with a JSON file."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"weights")
    data = tmp_path / "data"
    (data / "models").mkdir(parents=True)
    (data / "models" / "models_info.json").write_text("{}")
    loose = tmp_path / "loose"
    loose.mkdir()
    inputs = {"--checkpoint": run / "last.pt", "--data": loose}
    with pytest.raises(ValueError, match="--out .*last.pt is the --checkpoint input"):
        rundir.check_not_an_input(run / "last.pt", inputs)
    link = tmp_path / "link.pt"
    link.symlink_to(run / "last.pt")
    with pytest.raises(ValueError, match="is the --checkpoint input"):
        rundir.check_not_an_input(link, inputs)
    with pytest.raises(ValueError, match="lies inside the --data folder"):
        rundir.check_not_an_input(loose / "sub" / "r.json", inputs)
    with pytest.raises(ValueError, match=r"lies inside .*run, a training run \(it holds last.pt\)"):
        rundir.check_not_an_input(run / "eval" / "r.json", inputs)
    with pytest.raises(ValueError, match="a BOP dataset"):
        rundir.check_not_an_input(data / "r.json", {})
    assert rundir.check_not_an_input(tmp_path / "results" / "r.json", {**inputs, "--other": None}) == \
        tmp_path / "results" / "r.json"


def test_is_lock_names_the_lock_files_of_folders_and_outputs(tmp_path):
    from sspe.rundir import is_lock, lock_output

    with lock_output(tmp_path / "r.json"):
        pass
    (lock,) = [p for p in tmp_path.iterdir()]
    assert is_lock(lock) and is_lock(tmp_path / ".lock")
    assert not is_lock(tmp_path / "r.json") and not is_lock(tmp_path / "x.lock") and not is_lock(tmp_path / ".r.json.1.tmp")
