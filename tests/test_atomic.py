"""sspe.atomic: the one atomic-write helper."""

import os
import stat

import numpy as np
import pytest
import torch

from sspe.atomic import atomic_open, atomic_write_bytes, atomic_write_text
from sspe.rundir import TEMPORARY


def _temporaries(folder):
    return [p.name for p in folder.iterdir() if TEMPORARY.match(p.name)]


def test_writes_replace_the_target_with_the_usual_permissions(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    assert atomic_write_text(path, "new é") == path
    assert path.read_text(encoding="utf-8") == "new é"
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    atomic_write_bytes(path, b"\x00\x01", durable=False)
    assert path.read_bytes() == b"\x00\x01"
    assert _temporaries(tmp_path) == []


def test_file_object_writers_round_trip(tmp_path):
    with atomic_open(tmp_path / "t.pt") as f:
        torch.save({"x": torch.arange(3)}, f)
    assert torch.equal(torch.load(tmp_path / "t.pt", weights_only=True)["x"], torch.arange(3))
    with atomic_open(tmp_path / "a.npz") as f:
        np.savez_compressed(f, a=np.eye(2))
    assert np.array_equal(np.load(tmp_path / "a.npz")["a"], np.eye(2))


def test_an_error_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "keep.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_open(path, "w") as f:
            f.write("half")
            assert _temporaries(tmp_path), "the data go to a temporary first"
            raise RuntimeError("boom")
    assert path.read_text() == "old"
    assert _temporaries(tmp_path) == []


def test_folders_and_modes(tmp_path):
    with pytest.raises(FileNotFoundError, match="folder .*missing.* does not exist"):
        atomic_write_text(tmp_path / "missing" / "a.txt", "x")
    atomic_write_text(tmp_path / "made" / "deep" / "a.txt", "x", parents=True)
    assert (tmp_path / "made" / "deep" / "a.txt").read_text() == "x"
    with pytest.raises(ValueError, match="mode must be one of"):
        with atomic_open(tmp_path / "a", "a"):
            pass
