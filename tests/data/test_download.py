"""Tests of sspe.data.download against a local HTTP server on 127.0.0.1 (never the network)."""

from __future__ import annotations

import hashlib
import http.server
import io
import socket
import stat
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import pytest

from sspe.data import download
from sspe.data.download import Archive, DownloadError

REPO = Path(__file__).resolve().parents[2]


def _zip(members: dict) -> bytes:
    """Zip bytes; a value of ("symlink", target) makes a symlink member."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members.items():
            if isinstance(data, tuple):
                info = zipfile.ZipInfo(name)
                info.external_attr = (stat.S_IFLNK | 0o777) << 16
                zf.writestr(info, data[1])
            else:
                zf.writestr(name, data)
    return buf.getvalue()


class _Handler(http.server.BaseHTTPRequestHandler):
    files: dict[str, bytes] = {}
    truncate: dict[str, int] = {}  # path -> number of responses still cut at half
    ignore_range = False
    log: list[tuple[str, str | None]] = []

    def log_message(self, *args):  # keep pytest output clean
        pass

    def do_GET(self):
        self.log.append((self.path, self.headers.get("Range")))
        data = self.files.get(self.path)
        if data is None:
            self.send_error(404, "Not Found")
            return
        start = 0
        rng = self.headers.get("Range")
        if rng and not self.ignore_range:
            start = int(rng.removeprefix("bytes=").split("-")[0])
            if start >= len(data):
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(data)}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        else:
            self.send_response(200)
        body = data[start:]
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.truncate.get(self.path, 0) > 0:
            self.truncate[self.path] -= 1
            body = body[: len(body) // 2]  # promise everything, send half, hang up
            self.close_connection = True
        self.wfile.write(body)


@pytest.fixture
def server():
    _Handler.files, _Handler.truncate, _Handler.log, _Handler.ignore_range = {}, {}, [], False
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.01}, daemon=True)
    thread.start()
    yield _Handler, f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


@pytest.fixture
def closed_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return port  # nothing listens here any more: connections are refused


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _install_lm(monkeypatch, handler, members_by_name: dict, checks=True) -> dict[str, bytes]:
    """Serve fake lm archives under /lm/<name> and point download.ARCHIVES['lm'] at them."""
    blobs, table = {}, []
    for i, (name, members) in enumerate(members_by_name.items()):
        blobs[name] = _zip(members)
        handler.files[f"/lm/{name}"] = blobs[name]
        size, digest = (len(blobs[name]), _sha(blobs[name])) if checks else (None, None)
        table.append(Archive(name, name.split(".")[0].removeprefix("lm_"), True, f"part {i}", size, digest))
    monkeypatch.setitem(download.ARCHIVES, "lm", tuple(table))
    return blobs


GOOD = {
    "lm_base.zip": {"lm/camera.json": b'{"fx": 1}', "lm/dataset_info.md": b"info"},
    "lm_models.zip": {"models/": b"", "models/models_info.json": b"{}", "models/obj_000001.ply": b"ply"},
    "lm_test_all.zip": {"test/000001/scene_gt.json": b"{}"},
}


def test_good_archives_are_downloaded_checked_and_extracted(server, monkeypatch, tmp_path):
    handler, url = server
    _install_lm(monkeypatch, handler, GOOD)
    root = download.fetch_dataset("lm", tmp_path / "data", mirror=f"{url}/{{dataset}}", progress=False)
    assert root == tmp_path / "data" / "lm"
    assert (root / "camera.json").read_bytes() == b'{"fx": 1}'  # base.zip carries the lm/ folder
    assert (root / "models" / "obj_000001.ply").read_bytes() == b"ply"  # the others land inside lm/
    assert (root / "test" / "000001" / "scene_gt.json").is_file()
    archives = tmp_path / "data" / "archives"
    assert sorted(p.name for p in archives.iterdir() if p.suffix != ".lock") == sorted(GOOD)  # no .part left
    assert sorted(p.name for p in archives.glob(".*.lock")) == sorted(f".{name}.lock" for name in GOOD)  # one lock each
    assert not list(root.rglob(".*.tmp"))
    # a second run finds everything in place: no request, no re-extraction
    n_requests = len(handler.log)
    (root / "camera.json").write_bytes(b"edited")
    download.fetch_dataset("lm", tmp_path / "data", mirror=f"{url}/{{dataset}}", progress=False)
    assert len(handler.log) == n_requests and (root / "camera.json").read_bytes() == b"edited"


def test_from_dir_extracts_without_network(server, monkeypatch, tmp_path):
    handler, _ = server
    blobs = _install_lm(monkeypatch, handler, GOOD)
    src = tmp_path / "downloads"
    src.mkdir()
    for name, data in blobs.items():
        (src / name).write_bytes(data)
    assert download.main(["lm", "--out", str(tmp_path / "out"), "--from-dir", str(src)]) == 0
    assert (tmp_path / "out" / "lm" / "models" / "models_info.json").is_file()
    assert handler.log == []
    (src / "lm_models.zip").unlink()
    with pytest.raises(DownloadError, match=r"--from-dir .*missing \['lm_models.zip'\]"):
        download.fetch_dataset("lm", tmp_path / "out2", from_dir=src)


@pytest.mark.parametrize(
    "member, reason",
    [
        ("../evil.txt", "'..'"),
        ("lm/../../evil.txt", "'..'"),
        ("/tmp/evil.txt", "absolute path"),
        ("C:/evil.txt", "absolute path"),
        ("\\evil.txt", "absolute path"),
    ],
)
def test_malicious_member_is_refused_and_nothing_extracted(tmp_path, member, reason):
    archive = tmp_path / "bad.zip"
    archive.write_bytes(_zip({"models/ok.txt": b"fine", member: b"evil"}))
    out = tmp_path / "deep" / "out"
    with pytest.raises(DownloadError, match=f"refusing member with .*{reason}"):
        download.safe_extract_zip(archive, out, "lm")
    assert not out.exists()  # every member is checked before any is written
    assert not list(tmp_path.rglob("evil.txt"))


def test_symlink_member_is_refused(tmp_path):
    archive = tmp_path / "link.zip"
    archive.write_bytes(_zip({"models/ok.txt": b"fine", "models/link": ("symlink", "/etc/passwd")}))
    with pytest.raises(DownloadError, match="refusing symlink member 'models/link'"):
        download.safe_extract_zip(archive, tmp_path / "out", "lm")
    assert not (tmp_path / "out").exists()


def test_not_a_zip(tmp_path):
    archive = tmp_path / "lm_base.zip"
    archive.write_bytes(b"<html>rate limited</html>")
    with pytest.raises(DownloadError, match="not a valid zip archive"):
        download.safe_extract_zip(archive, tmp_path / "out", "lm")


def test_truncated_transfer_is_resumed_with_range(server, tmp_path):
    handler, url = server
    data = bytes(range(256)) * 400
    handler.files["/blob.bin"] = data
    handler.truncate["/blob.bin"] = 1
    dest = download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", size=len(data), sha256=_sha(data),
                                  progress=False)
    assert dest.read_bytes() == data
    assert handler.log == [("/blob.bin", None), ("/blob.bin", f"bytes={len(data) // 2}-")]
    assert not (tmp_path / "blob.bin.part").exists()


def test_persistent_truncation_is_reported_and_a_rerun_resumes(server, tmp_path):
    handler, url = server
    data = b"x" * 10000 + b"y" * 10000
    handler.files["/blob.bin"] = data
    handler.truncate["/blob.bin"] = 3
    pattern = r"incomplete after 2 attempts \(15000 of 20000 bytes\); rerun to resume"
    with pytest.raises(DownloadError, match=pattern):
        download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", retries=1, progress=False)
    part = tmp_path / "blob.bin.part"
    assert part.read_bytes() == data[:15000] and not (tmp_path / "blob.bin").exists()
    download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", sha256=_sha(data), progress=False)
    assert (tmp_path / "blob.bin").read_bytes() == data
    assert handler.log[-1] == ("/blob.bin", "bytes=17500-")


def test_server_ignoring_range_restarts_from_scratch(server, tmp_path):
    handler, url = server
    data = b"abcdefgh" * 1000
    handler.files["/blob.bin"] = data
    handler.ignore_range = True
    (tmp_path / "blob.bin.part").write_bytes(b"junk")
    download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", progress=False)
    assert (tmp_path / "blob.bin").read_bytes() == data


def test_complete_part_file_is_finished_on_416(server, tmp_path):
    handler, url = server
    data = b"complete" * 100
    handler.files["/blob.bin"] = data
    (tmp_path / "blob.bin.part").write_bytes(data)
    download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", progress=False)
    assert (tmp_path / "blob.bin").read_bytes() == data
    assert handler.log == [("/blob.bin", f"bytes={len(data)}-")]


def test_size_mismatch_is_rejected(server, tmp_path):
    handler, url = server
    handler.files["/blob.bin"] = b"z" * 500
    with pytest.raises(DownloadError, match="size mismatch, expected 400 bytes, server has 500"):
        download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", size=400, progress=False)
    assert not (tmp_path / "blob.bin").exists() and not (tmp_path / "blob.bin.part").exists()


def test_wrong_sha256_is_rejected(server, tmp_path):
    handler, url = server
    handler.files["/blob.bin"] = b"payload"
    wrong = _sha(b"other payload")
    with pytest.raises(DownloadError, match=f"sha256 mismatch, expected {wrong}, got {_sha(b'payload')}"):
        download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", size=7, sha256=wrong, progress=False)
    assert not (tmp_path / "blob.bin").exists() and not (tmp_path / "blob.bin.part").exists()


def test_existing_file_is_checked_not_redownloaded(server, tmp_path):
    handler, url = server
    handler.files["/blob.bin"] = b"good"
    (tmp_path / "blob.bin").write_bytes(b"good")
    download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", size=4, sha256=_sha(b"good"),
                           progress=False)
    assert handler.log == []
    with pytest.raises(DownloadError, match="size mismatch, expected 5 bytes, got 4; delete .*blob.bin"):
        download.download_file(f"{url}/blob.bin", tmp_path / "blob.bin", size=5, progress=False)


def test_http_error_names_url_and_status(server, monkeypatch, tmp_path):
    handler, url = server
    _install_lm(monkeypatch, handler, GOOD)
    with pytest.raises(DownloadError, match=r"/elsewhere/lm_base.zip: HTTP 404.*\n.*download these archives"):
        download.fetch_dataset("lm", tmp_path, mirror=f"{url}/elsewhere", progress=False)


def test_offline_failure_names_archives_source_and_destination(closed_port, tmp_path):
    mirror = f"http://127.0.0.1:{closed_port}/bop/{{dataset}}"
    with pytest.raises(DownloadError) as err:
        download.fetch_dataset("lmo", tmp_path / "data", mirror=mirror, timeout=5, progress=False)
    msg = str(err.value)
    assert f"could not reach http://127.0.0.1:{closed_port}/bop/lmo/lmo_base.zip" in msg
    for name in ("lmo_base.zip", "lmo_models.zip", "lmo_test_all.zip"):
        assert f"http://127.0.0.1:{closed_port}/bop/lmo/{name}" in msg
    assert "lmo_test_bop19.zip" not in msg  # optional, not asked for
    assert f"put them in {tmp_path / 'data' / 'archives'}" in msg
    assert f"--from-dir {tmp_path / 'data' / 'archives'}" in msg
    assert str(tmp_path / "data" / "lmo") in msg


def test_connection_timeout(tmp_path):
    with socket.socket() as listener:  # accepts connections, never answers
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        url = f"http://127.0.0.1:{listener.getsockname()[1]}/lm_base.zip"
        with pytest.raises(DownloadError, match=f"could not reach {url}: .*timed out"):
            download.download_file(url, tmp_path / "lm_base.zip", timeout=0.2, progress=False)


def test_cli_script_fails_at_once_offline(closed_port, tmp_path):
    cmd = [sys.executable, str(REPO / "data_scripts" / "download_bop.py"), "lm", "--out", str(tmp_path),
           "--mirror", f"http://127.0.0.1:{closed_port}", "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    for name in ("lm_base.zip", "lm_models.zip", "lm_test_all.zip"):
        assert f"http://127.0.0.1:{closed_port}/{name}" in proc.stderr
    assert "--from-dir" in proc.stderr


def test_archive_table_and_urls():
    assert download.archive_url("lm", "lm_base.zip") == (
        "https://huggingface.co/datasets/bop-benchmark/lm/resolve/main/lm_base.zip"
    )
    assert download.archive_url("lmo", "lmo_models.zip", "https://example.org/bop/") == (
        "https://example.org/bop/lmo_models.zip"
    )
    names = [a.name for a in download.select_archives("lmo")]
    assert names == ["lmo_base.zip", "lmo_models.zip", "lmo_test_all.zip"]
    assert [a.name for a in download.select_archives("lm", ["train_pbr"])] == ["lm_train_pbr.zip"]
    for archives in download.ARCHIVES.values():
        for a in archives:
            assert a.sha256 is None or len(a.sha256) == 64


def test_bad_dataset_and_parts():
    with pytest.raises(ValueError, match=r"dataset: expected one of \['lm', 'lmo'\], got 'ycbv'"):
        download.select_archives("ycbv")
    with pytest.raises(ValueError, match=r"parts: unknown \['train'\] for 'lmo'; valid parts: \['base', "):
        download.select_archives("lmo", ["base", "train"])


# --------------------------------------------------------------------------- reliability (issue 13)
def _crc_bad(members: dict, victim: str) -> bytes:
    """Zip bytes (stored, uncompressed) whose member ``victim`` has one byte changed: its CRC-32 fails."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    blob = bytearray(buf.getvalue())
    at = bytes(blob).index(members[victim]) + len(members[victim]) // 2
    blob[at] ^= 0xFF
    return bytes(blob)


BIG = {"lm_base.zip": {"lm/camera.json": b'{"fx": 1}'},
       "lm_models.zip": {"models/models_info.json": b"{}", "models/obj_000001.ply": b"ply " * 5000}}


def test_a_crc_bad_archive_is_deleted_and_a_rerun_from_another_mirror_succeeds(server, monkeypatch, tmp_path):
    """Items 3 and 12: a damaged member is BadArchive naming archive and member (not zipfile's
    BadZipFile), leaves no temporary file, and the downloaded archive is deleted, so that the rerun
    downloads it again (here from a good mirror)."""
    handler, url = server
    _install_lm(monkeypatch, handler, BIG, checks=False)  # as the real table: no sizes, no sha256
    handler.files["/bad/lm_models.zip"] = _crc_bad(BIG["lm_models.zip"], "models/obj_000001.ply")
    handler.files["/bad/lm_base.zip"] = handler.files["/lm/lm_base.zip"]
    monkeypatch.setitem(download.ARCHIVES, "lm", download.ARCHIVES["lm"][:2])
    out = tmp_path / "data"
    with pytest.raises(download.BadArchive, match=r"lm_models.zip: member 'models/obj_000001.ply' is damaged "
                                                  r"\(Bad CRC-32.*deleted it: a rerun downloads it again"):
        download.fetch_dataset("lm", out, mirror=f"{url}/bad", progress=False)
    assert not (out / "archives" / "lm_models.zip").exists()
    assert not list(out.rglob(".*.tmp")) and not (out / "lm" / "models" / "obj_000001.ply").exists()
    root = download.fetch_dataset("lm", out, mirror=f"{url}/{{dataset}}", progress=False)
    assert (root / "models" / "obj_000001.ply").read_bytes() == BIG["lm_models.zip"]["models/obj_000001.ply"]


def test_leftovers_of_an_interrupted_extraction_are_removed(server, monkeypatch, tmp_path):
    handler, url = server
    _install_lm(monkeypatch, handler, GOOD)
    stale = tmp_path / "data" / "lm" / "models" / ".obj_000009.ply.k3j4.tmp"  # of another archive
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"half")
    download.fetch_dataset("lm", tmp_path / "data", mirror=f"{url}/{{dataset}}", progress=False)
    assert not stale.exists()


def test_cli_bad_archive_is_one_line_exit_2_and_from_dir_files_are_kept(monkeypatch, server, tmp_path, capsys):
    handler, _ = server
    _install_lm(monkeypatch, handler, BIG, checks=False)
    monkeypatch.setitem(download.ARCHIVES, "lm", download.ARCHIVES["lm"][:2])
    src = tmp_path / "downloads"
    src.mkdir()
    (src / "lm_base.zip").write_bytes(_zip(BIG["lm_base.zip"]))
    (src / "lm_models.zip").write_bytes(_crc_bad(BIG["lm_models.zip"], "models/obj_000001.ply"))
    assert download.main(["lm", "--out", str(tmp_path / "out"), "--from-dir", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("download_bop.py: error: ") and err.count("\n") == 1
    assert "is damaged" in err and f"replace {src / 'lm_models.zip'}" in err
    assert (src / "lm_models.zip").is_file()  # not ours to delete
    assert download.main(["lm", "--parts", "nope"]) == 2
    assert "parts: unknown ['nope']" in capsys.readouterr().err


def test_the_documentation_says_what_is_checked(capsys):
    """Item 12: no invented sizes or checksums; README and --list say what is checked instead."""
    assert all(a.size is None and a.sha256 is None for archives in download.ARCHIVES.values() for a in archives)
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert "where known" not in readme and "No sizes or" in readme and "CRC-32" in readme
    assert download.main(["lmo", "--list"]) == 0
    assert "size from the server, zip CRCs (no published sha256)" in capsys.readouterr().out


def test_bad_numbers_and_a_missing_from_dir_are_exit_2_before_anything_is_written(tmp_path, capsys):
    """Issue 26: --retries -5 / --timeout -1 were accepted; a missing --from-dir exited 1."""
    out = tmp_path / "out"
    for argv, expected in ((["--retries", "-5"], "argument --retries: expected an integer in [0, inf], got -5"),
                           (["--timeout", "-1"], "argument --timeout: expected a number in (0, inf], got -1"),
                           (["--timeout", "inf"], "argument --timeout")):
        with pytest.raises(SystemExit) as exit_:
            download.main(["lm", "--out", str(out), *argv])
        assert exit_.value.code == 2 and expected in capsys.readouterr().err
    assert download.main(["lm", "--out", str(out), "--from-dir", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err == f"download_bop.py: error: --from-dir {tmp_path / 'nowhere'}: no such folder (expected the folder " \
                  "holding the downloaded archives)\n"
    assert not out.exists()
    with pytest.raises(ValueError, match="--retries an integer >= 0"):
        download.fetch_dataset("lm", out, retries=-1, progress=False)
    with pytest.raises(ValueError, match="--timeout a number of seconds > 0"):
        download.fetch_dataset("lm", out, timeout=0, progress=False)
