"""Tests of sspe.provenance."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import socket
import stat
import subprocess

import numpy as np
import pytest

from sspe import provenance as prov

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git not installed")


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                   env={**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
                        "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"})


def test_provenance_fields_and_types():
    p = prov.provenance(["python", "-m", "sspe.evaluate", "--object", "hole puncher"])
    assert p["command"] == "python -m sspe.evaluate --object 'hole puncher'"
    assert set(p) == {"command", "git", "versions", "hardware", "date"}
    assert set(p["versions"]) >= {"python", "torch", "numpy", "sspe", "cv2"}
    assert p["versions"]["numpy"] == np.__version__
    import sspe

    assert p["versions"]["sspe"] == sspe.__version__
    hw = p["hardware"]
    assert hw["cpu_count"] == os.cpu_count() and isinstance(hw["cuda_devices"], list)
    assert isinstance(hw["torch_threads"], int) and hw["torch_threads"] >= 1
    date = dt.datetime.fromisoformat(p["date"])
    assert date.utcoffset() == dt.timedelta(0)
    assert abs((dt.datetime.now(dt.timezone.utc) - date).total_seconds()) < 60
    json.dumps(p, allow_nan=False)  # serialisable as is


def test_provenance_default_command_and_string_command():
    p = prov.provenance()
    assert p["command"].startswith("python ")
    assert prov.provenance("make book")["command"] == "make book"
    with pytest.raises(ValueError, match="expected command as a str or a list of str"):
        prov.provenance(["python", 3])
    with pytest.raises(ValueError, match="expected command"):
        prov.provenance(42)


def test_provenance_is_hostname_free():
    p = prov.provenance("x")
    keys = json.dumps(list(_all_keys(p))).lower()
    assert "host" not in keys and "node" not in keys
    host = socket.gethostname()
    if len(host) >= 4 and host not in ("localhost",):
        assert host not in json.dumps(p)


def _all_keys(d):
    for k, v in d.items():
        yield k
        if isinstance(v, dict):
            yield from _all_keys(v)


@needs_git
def test_git_state_clean_dirty_and_not_a_checkout(tmp_path):
    assert prov.git_state(tmp_path) is None
    assert prov.provenance("x", repo_dir=tmp_path)["git"] is None
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("1\n")
    _git(repo, "add", "a.txt")
    _git(repo, "commit", "-q", "-m", "first")
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    assert prov.git_state(repo) == {"commit": head, "dirty": False}
    (repo / "new_result.json").write_text("{}")  # untracked files do not make the tree dirty
    assert prov.git_state(repo)["dirty"] is False
    (repo / "a.txt").write_text("2\n")
    assert prov.git_state(repo) == {"commit": head, "dirty": True}


def test_atomic_write_json_roundtrip_numpy_and_mode(tmp_path):
    path = tmp_path / "r.json"
    obj = {"a": np.float64(1.5), "b": np.arange(3), "c": np.int64(7), "d": np.bool_(True),
           "e": [None, "x"], "f": tmp_path / "p"}
    assert prov.atomic_write_json(path, obj) == path
    back = json.loads(path.read_text())
    assert back == {"a": 1.5, "b": [0, 1, 2], "c": 7, "d": True, "e": [None, "x"], "f": str(tmp_path / "p")}
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    prov.atomic_write_json(path, {"a": 2})  # replaces an existing file
    assert json.loads(path.read_text()) == {"a": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temp file left


def test_atomic_write_json_rejects_bad_values_and_keeps_old_file(tmp_path):
    path = tmp_path / "r.json"
    prov.atomic_write_json(path, {"ok": 1})
    with pytest.raises(ValueError, match=r"cannot write .*r\.json as JSON"):
        prov.atomic_write_json(path, {"x": float("nan")})
    with pytest.raises(ValueError, match="not JSON serialisable"):
        prov.atomic_write_json(path, {"x": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        prov.atomic_write_json(tmp_path / "missing" / "r.json", {})


def test_atomic_write_json_failure_during_write_leaves_target(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    prov.atomic_write_json(path, {"ok": 1})

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(prov.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        prov.atomic_write_json(path, {"new": 2})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_sha256_file_matches_hashlib_across_blocks(tmp_path):
    import hashlib

    from sspe.provenance import sha256_file

    data = bytes(range(256)) * 9000  # > 1 MiB: several read blocks
    path = tmp_path / "blob.bin"
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()


def test_read_json_names_the_missing_file_and_bad_json(tmp_path):
    path = tmp_path / "r.json"
    with pytest.raises(FileNotFoundError, match="write it with make x"):
        prov.read_json(path, "r.json is missing; write it with make x")
    path.write_text("{not json")
    with pytest.raises(ValueError, match="r.json: not valid JSON"):
        prov.read_json(path, "missing")
    path.write_text('{"a": [1, 2]}')
    assert prov.read_json(path, "missing") == {"a": [1, 2]}


def test_read_json_names_a_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "r.json"
    path.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(ValueError, match=r"r.json: not UTF-8 text \(byte 7"):
        prov.read_json(path, "missing")


@needs_git
def test_git_state_takes_no_index_lock(tmp_path):
    """Issue 13, item 11: ``git status`` refreshes the index (taking .git/index.lock, which makes a
    concurrent ``git commit`` fail); git_state runs it with --no-optional-locks, so the index is
    not rewritten."""
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("1\n")
    _git(repo, "add", "a.txt")
    _git(repo, "commit", "-q", "-m", "first")
    index = repo / ".git" / "index"
    st = (repo / "a.txt").stat()
    os.utime(repo / "a.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 5 * 10**9))  # stale stat data
    before = index.stat().st_mtime_ns, index.read_bytes()
    assert prov.git_state(repo)["dirty"] is False
    assert (index.stat().st_mtime_ns, index.read_bytes()) == before
    subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True, check=True)
    assert index.read_bytes() != before[1]  # plain git status would have rewritten it
