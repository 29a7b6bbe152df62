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


def test_an_unnamed_os_error_of_the_writing_names_the_target(tmp_path):
    """Issue 26: a full disk gave ``OSError: [Errno 28]`` naming no file (a traceback, not one line)."""
    import errno

    from sspe.errors import is_user_error

    path = tmp_path / "r.json"
    path.write_text("old")
    with pytest.raises(OSError) as info:
        with atomic_open(path, "w") as f:
            f.write("new")
            raise OSError(errno.ENOSPC, "No space left on device")  # as a write on a full disk
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert is_user_error(info.value) and path.read_text() == "old" and not _temporaries(tmp_path)


def test_staged_files_replace_all_targets_or_none(tmp_path):
    from sspe.atomic import staged_files

    a, b = tmp_path / "m.pt", tmp_path / "m.json"
    a.write_text("old a")
    b.write_text("old b")
    with pytest.raises(RuntimeError, match="measuring failed"):
        with staged_files(a, b) as (ta, tb):
            assert ta.parent == tmp_path and TEMPORARY.match(ta.name) and TEMPORARY.match(tb.name)
            ta.write_text("new a")
            tb.write_text("new b")
            raise RuntimeError("measuring failed")
    assert (a.read_text(), b.read_text()) == ("old a", "old b") and not _temporaries(tmp_path)
    with staged_files(a, b) as (ta, tb):
        ta.write_text("new a")
        tb.write_text("new b")
        assert (a.read_text(), b.read_text()) == ("old a", "old b")  # nothing in place before the end
    assert (a.read_text(), b.read_text()) == ("new a", "new b") and not _temporaries(tmp_path)
    assert stat.S_IMODE(a.stat().st_mode) == 0o666 & ~_umask()
    with pytest.raises(ValueError, match="distinct paths"):
        with staged_files(a, a):
            pass
    with pytest.raises(FileNotFoundError, match="does not exist"):
        with staged_files(tmp_path / "absent" / "x"):
            pass


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_write_or_rescue_saves_elsewhere_when_the_target_fails(tmp_path, monkeypatch):
    import errno
    import shutil
    import tempfile

    from sspe.atomic import write_or_rescue

    target = tmp_path / "a.json"
    calls = []

    def write(paths):
        calls.append(paths)
        if paths[0].parent == tmp_path:
            raise OSError(errno.ENOSPC, "No space left on device")
        paths[0].write_text("done")

    with pytest.raises(OSError, match="the work was saved to") as info:
        write_or_rescue([target], write, "the work")
    assert info.value.filename == str(target) and info.value.errno == errno.ENOSPC
    rescued = calls[1][0]
    assert rescued.read_text() == "done" and not target.exists()
    shutil.rmtree(rescued.parent)
    rescue_dir = tmp_path / "rescue"
    rescue_dir.mkdir()
    monkeypatch.setattr(tempfile, "mkdtemp", lambda prefix: str(rescue_dir))

    def always_full(paths):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="could not be saved elsewhere either"):
        write_or_rescue([target], always_full)
    write_or_rescue([target], lambda paths: paths[0].write_text("ok"))  # the normal path
    assert target.read_text() == "ok"
