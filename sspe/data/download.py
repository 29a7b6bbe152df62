"""Download and extract the real LINEMOD / Occlusion LINEMOD datasets in BOP format (Sec. 3.2).

The paper evaluates on LINEMOD and on all 1214 test images of Occlusion LINEMOD. Both are hosted by the
BOP benchmark (https://bop.felk.cvut.cz), whose archives live on the Hugging Face hub under
``bop-benchmark/<dataset>``; ``mirror`` replaces that host. The command line is
``python data_scripts/download_bop.py lm|lmo --out data/ [--mirror URL] [--parts ...] [--from-dir DIR]``.

What it does, per archive: a streaming download (urllib only, with connection timeouts) into
``<name>.part``, resumed with an HTTP ``Range`` request after an interruption; an atomic rename once
the file has the size the server announced; then a safe zip extraction that refuses absolute paths,
``..`` members and symlinks, into the BOP layout ``<out>/<dataset>/``. BOP's ``*_base.zip`` holds a
top folder named like the dataset and the other archives hold the dataset's subfolders; members under
a top folder ``<dataset>/`` are therefore extracted into ``<out>``, all others into
``<out>/<dataset>``. Without network it fails at once with the list of archives to fetch by hand and
the ``--from-dir`` command that extracts them.

What is checked. BOP publishes no sizes or checksums of these archives, and none could be obtained
here, so every ``size`` and ``sha256`` of :data:`ARCHIVES` is None (nothing is invented; a value
added there is checked). Instead, a download must have the size the server announces
(``Content-Length``, or the total of ``Content-Range`` when resumed), and extraction checks every
member's CRC-32 (zip's own checksum) as it is read. An archive that fails the CRC check, or is no
zip at all, is a :class:`BadArchive`: a downloaded one is deleted (so a rerun downloads it again,
also from another ``--mirror``), one of ``--from-dir`` is left to its owner, and the half-written
member is removed. One process at a time downloads an archive (:func:`sspe.rundir.claim_output`) and
writes ``<out>/<dataset>`` (:func:`sspe.rundir.claim_folder`: not inside a training run or another
dataset); it first removes what an interrupted extraction left (``.NAME.XXXX.tmp``).

Exit status of the command line: 0 done, 1 the host could not be reached or the transfer stayed
incomplete (the message says what to fetch by hand), 2 a bad argument, file or archive (one line).
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import os
import re
import shutil
import stat
import sys
import urllib.error
import urllib.request
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from sspe import cli
from sspe.atomic import atomic_open, atomic_write_text
from sspe.errors import UserError
from sspe.provenance import sha256_file
from sspe.rundir import claim_folder, claim_output, clean_temporaries

#: BOP's hosting on the Hugging Face hub; ``{dataset}`` is replaced by ``lm`` or ``lmo``.
DEFAULT_BASE_URL = "https://huggingface.co/datasets/bop-benchmark/{dataset}/resolve/main"
USER_AGENT = "sspe-download/0.1"


@dataclass(frozen=True)
class Archive:
    """One archive of a BOP dataset; ``size`` (bytes) and ``sha256`` are None where not known (for
    every BOP archive at present: see the module docstring for what is checked instead)."""

    name: str
    part: str
    required: bool
    description: str
    size: int | None = None
    sha256: str | None = None


ARCHIVES: dict[str, tuple[Archive, ...]] = {
    "lm": (
        Archive("lm_base.zip", "base", True, "dataset info and camera parameters"),
        Archive("lm_models.zip", "models", True, "3D object models (mm) and models_info.json"),
        Archive("lm_test_all.zip", "test_all", True, "all real test images, one scene per object"),
        Archive("lm_train_pbr.zip", "train_pbr", False, "physically based rendered training images"),
    ),
    "lmo": (
        Archive("lmo_base.zip", "base", True, "dataset info and camera parameters"),
        Archive("lmo_models.zip", "models", True, "3D object models (mm) and models_info.json"),
        Archive("lmo_test_all.zip", "test_all", True,
                "all 1214 test images of scene 2 (the paper's protocol)"),
        Archive("lmo_test_bop19.zip", "test_bop19", False, "the 200-image BOP 2019 test subset"),
    ),
}
DATASET_NAMES = {"lm": "LINEMOD", "lmo": "Occlusion LINEMOD"}


class DownloadError(RuntimeError):
    """A download, check or extraction failed; the message says what to do."""


class _Unreachable(DownloadError):
    """The host could not be reached (no network, refused, timed out, HTTP error)."""


class BadArchive(DownloadError, UserError):
    """An archive is not a zip, fails a member's CRC-32, or has another size or sha256 than known
    (a bad file: exit 2 on the command line)."""


def select_archives(dataset: str, parts: list[str] | None = None) -> list[Archive]:
    """Archives of ``dataset`` (``"lm"`` or ``"lmo"``): ``parts`` by name, or the required ones."""
    if dataset not in ARCHIVES:
        raise ValueError(f"dataset: expected one of {sorted(ARCHIVES)}, got {dataset!r}")
    table = {a.part: a for a in ARCHIVES[dataset]}
    if parts is None:
        return [a for a in ARCHIVES[dataset] if a.required]
    unknown = [p for p in parts if p not in table]
    if unknown:
        raise ValueError(f"parts: unknown {unknown} for {dataset!r}; valid parts: {list(table)}")
    return [table[p] for p in dict.fromkeys(parts)]


def archive_url(dataset: str, name: str, mirror: str | None = None) -> str:
    """URL of archive ``name``: ``mirror`` (may contain ``{dataset}``) or BOP's host, then ``/name``."""
    base = (mirror or DEFAULT_BASE_URL).rstrip("/")
    return f"{base.replace('{dataset}', dataset)}/{name}"


def verify_file(path: str | os.PathLike, size: int | None = None, sha256: str | None = None) -> None:
    """Raise DownloadError if ``path`` has another size (bytes) or sha256 than given (None: unchecked)."""
    path = Path(path)
    actual = path.stat().st_size
    if size is not None and actual != size:
        raise BadArchive(f"{path}: size mismatch, expected {size} bytes, got {actual}")
    if sha256 is not None:
        digest = sha256_file(path)
        if digest != sha256.lower():
            raise BadArchive(f"{path}: sha256 mismatch, expected {sha256.lower()}, got {digest}")


def _total_from_content_range(header: str | None) -> int | None:
    match = re.match(r"bytes\s+(?:\d+-\d+|\*)/(\d+)", header or "")
    return int(match.group(1)) if match else None


def download_file(
    url: str,
    dest: str | os.PathLike,
    *,
    size: int | None = None,
    sha256: str | None = None,
    timeout: float = 30.0,
    retries: int = 3,
    progress: bool = True,
    chunk_size: int = 1 << 20,
) -> Path:
    """Download ``url`` to ``dest``, resuming ``dest.part`` with HTTP Range requests.

    Args:
        url: http(s) or file URL.
        dest: final path; the data goes to ``<dest>.part`` and is renamed after the checks.
        size: expected size in bytes, or None (then the server's Content-Length is used).
        sha256: expected hex digest, or None.
        timeout: seconds to wait on connect and on each read.
        retries: further attempts, each resuming, after the connection broke off mid-transfer.
        progress: show a tqdm progress bar.

    Returns:
        ``dest``. An existing ``dest`` that passes the checks is kept without a request.

    Raises:
        DownloadError: host unreachable or HTTP error, transfer still incomplete after ``retries``
            (``.part`` is kept, so a rerun resumes), or a size / sha256 mismatch (``.part`` deleted).
    """
    from tqdm.auto import tqdm

    dest = Path(dest)
    part = dest.with_name(dest.name + ".part")
    if dest.is_file():
        try:
            verify_file(dest, size, sha256)
        except BadArchive as err:
            raise BadArchive(f"{err}; delete {dest} to download it again") from None
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    total = size
    for _ in range(retries + 1):
        have = part.stat().st_size if part.is_file() else 0
        if size is not None and have > size:
            part.unlink()
            have = 0
        if total is not None and have == total:
            break
        headers = {"User-Agent": USER_AGENT, **({"Range": f"bytes={have}-"} if have else {})}
        try:
            resp = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)
        except urllib.error.HTTPError as err:
            err.close()
            server_total = _total_from_content_range(err.headers.get("Content-Range"))
            if err.code == 416 and have and server_total == have:  # the .part is already complete
                total = have
                break
            if err.code == 416 and have:
                part.unlink()  # our .part does not fit the server's file: start over
                continue
            raise _Unreachable(f"{url}: HTTP {err.code} {err.reason}") from None
        except (urllib.error.URLError, OSError, http.client.HTTPException) as err:
            resume = f" ({have} bytes kept in {part}: a rerun resumes)" if have else ""
            raise _Unreachable(f"could not reach {url}: {getattr(err, 'reason', err)}{resume}") from None
        with resp:
            length = resp.headers.get("Content-Length")
            resumed = getattr(resp, "status", 200) == 206
            if resumed:
                start = re.match(r"bytes\s+(\d+)-", resp.headers.get("Content-Range", ""))
                if not start or int(start.group(1)) != have:
                    raise DownloadError(f"{url}: server resumed at a wrong offset "
                                        f"({resp.headers.get('Content-Range')}), expected {have}")
                server_total = _total_from_content_range(resp.headers.get("Content-Range"))
            else:
                have = 0  # the server ignored Range: start over
                server_total = int(length) if length is not None else None
            if size is not None and server_total is not None and server_total != size:
                part.unlink(missing_ok=True)
                raise DownloadError(f"{url}: size mismatch, expected {size} bytes, server has {server_total}")
            total = size if size is not None else server_total
            with open(part, "ab" if resumed else "wb") as f, tqdm(
                total=total, initial=have, unit="B", unit_scale=True, desc=dest.name, disable=not progress
            ) as bar:
                interrupted = False
                try:
                    for block in iter(lambda: resp.read(chunk_size), b""):
                        f.write(block)
                        bar.update(len(block))
                except (OSError, http.client.HTTPException):
                    interrupted = True  # connection broke off: the next attempt resumes from the .part
        got = part.stat().st_size
        if (total is None and not interrupted) or got == total:
            break
        if total is None:
            continue
        if got > total:
            part.unlink()
            raise DownloadError(f"{url}: received {got} bytes, more than the expected {total}")
    else:
        got = part.stat().st_size if part.is_file() else 0
        raise DownloadError(
            f"{url}: download incomplete after {retries + 1} attempts ({got} of {total} bytes); "
            f"rerun to resume from {part}"
        )
    try:
        verify_file(part, size, sha256)
    except DownloadError:
        part.unlink()
        raise
    os.replace(part, dest)
    return dest


def _check_member(archive: Path, info: zipfile.ZipInfo) -> PurePosixPath:
    name = info.filename
    if stat.S_ISLNK(info.external_attr >> 16):
        raise DownloadError(f"{archive}: refusing symlink member {name!r}")
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
        raise DownloadError(f"{archive}: refusing member with an absolute path {name!r}")
    path = PurePosixPath(name.replace("\\", "/"))
    if ".." in path.parts:
        raise DownloadError(f"{archive}: refusing member with '..' in its path {name!r}")
    return path


def safe_extract_zip(archive: str | os.PathLike, out: str | os.PathLike, dataset: str) -> Path:
    """Extract a BOP archive into ``<out>/<dataset>`` after checking every member.

    Nothing is written when any member is a symlink, has an absolute path or a ``..`` component, or
    would land outside the target. Files are written to a temporary name (:mod:`sspe.atomic`) and
    renamed once their CRC-32 matched; a member that fails it is removed.

    Returns:
        The dataset root ``<out>/<dataset>``.

    Raises:
        BadArchive: not a zip, or a member's data does not match its CRC-32 (truncated, corrupt).
        DownloadError: an unsafe member (nothing written).
    """
    archive, out = Path(archive), Path(out)
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as err:
        raise BadArchive(f"{archive}: not a valid zip archive ({err})") from None
    with zf:
        infos = zf.infolist()
        paths = [_check_member(archive, info) for info in infos]
        tops = {p.parts[0] for p in paths if p.parts}
        base = out if tops == {dataset} else out / dataset  # base.zip carries the dataset folder itself
        base_resolved = base.resolve()
        for info, path in zip(infos, paths):
            target = (base / path).resolve()
            if path.parts and base_resolved not in target.parents:
                raise DownloadError(f"{archive}: refusing member {info.filename!r} outside {base}")
        for info, path in zip(infos, paths):
            if not path.parts:
                continue
            target = base / path
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            try:
                with zf.open(info) as src, atomic_open(target, "wb", durable=False, parents=True) as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)  # zipfile checks the CRC-32 at the member's end
            except (zipfile.BadZipFile, zlib.error, EOFError) as err:
                raise BadArchive(f"{archive}: member {info.filename!r} is damaged ({err})") from None
    return out / dataset


def manual_instructions(dataset: str, archives: list[Archive], out: Path, archives_dir: Path,
                        mirror: str | None = None) -> str:
    """What to download by hand, from where, where to put it and how to extract it."""
    urls = "\n".join(f"  {archive_url(dataset, a.name, mirror)}  ({a.description})" for a in archives)
    return (
        f"To install {DATASET_NAMES[dataset]} (BOP '{dataset}') by hand, download these archives:\n{urls}\n"
        f"put them in {archives_dir} (or any folder DIR) and run\n"
        f"  python data_scripts/download_bop.py {dataset} --out {out} --from-dir {archives_dir}\n"
        f"which checks and extracts them to {out / dataset} (BOP layout). "
        f"--mirror URL downloads from another host."
    )


def fetch_dataset(
    dataset: str,
    out: str | os.PathLike = "data",
    *,
    parts: list[str] | None = None,
    mirror: str | None = None,
    from_dir: str | os.PathLike | None = None,
    archives_dir: str | os.PathLike | None = None,
    timeout: float = 30.0,
    retries: int = 3,
    progress: bool = True,
) -> Path:
    """Download (or take from ``from_dir``), check and extract a BOP dataset; return its root.

    Args:
        dataset: ``"lm"`` or ``"lmo"``.
        out: folder receiving ``<dataset>/`` in the BOP layout.
        parts: archive parts (see :data:`ARCHIVES`); None takes the required ones.
        mirror: base URL replacing :data:`DEFAULT_BASE_URL`.
        from_dir: folder of already-downloaded archives; nothing is downloaded.
        archives_dir: where downloads are kept (default ``<out>/archives``).
        timeout: seconds (> 0) to wait on connect and on each read. retries: >= 0.

    Raises:
        UserError: a bad ``timeout``, ``retries`` or ``parts``, or ``from_dir`` is not a folder.
        DownloadError: the host, a download, or an archive of ``from_dir`` (missing, corrupt).
    """
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise UserError(f"expected --timeout a number of seconds > 0, got {timeout!r}")
    if not (isinstance(retries, int) and not isinstance(retries, bool) and retries >= 0):
        raise UserError(f"expected --retries an integer >= 0, got {retries!r}")
    if from_dir is not None and not Path(from_dir).is_dir():
        raise UserError(f"--from-dir {from_dir}: no such folder (expected the folder holding the downloaded archives)")
    archives = select_archives(dataset, parts)
    out = Path(out)
    archives_dir = Path(archives_dir) if archives_dir is not None else out / "archives"
    paths = []
    if from_dir is not None:
        from_dir = Path(from_dir)
        missing = [a.name for a in archives if not (from_dir / a.name).is_file()]
        if missing:
            raise DownloadError(f"--from-dir {from_dir}: missing {missing}\n"
                                + manual_instructions(dataset, archives, out, from_dir, mirror))
        for a in archives:
            verify_file(from_dir / a.name, a.size, a.sha256)
            paths.append(from_dir / a.name)
    else:
        for a in archives:
            try:
                with claim_output(archives_dir / a.name, option="--archives-dir"):  # one download of it at a time
                    paths.append(download_file(archive_url(dataset, a.name, mirror), archives_dir / a.name,
                                               size=a.size, sha256=a.sha256, timeout=timeout, retries=retries,
                                               progress=progress))
            except _Unreachable as err:
                help_text = manual_instructions(dataset, archives, out, archives_dir, mirror)
                raise DownloadError(f"{err}\n{help_text}") from None
    root = out / dataset
    with claim_folder(root, option="--out", own=("models/models_info.json",)):  # not in a run or another dataset
        clean_temporaries(root)  # what an interrupted extraction left
        for a, path in zip(archives, paths):
            marker = root / f".{a.name}.extracted"
            stamp = {"archive": str(path), "bytes": path.stat().st_size}
            try:
                if marker.is_file() and json.loads(marker.read_text()) == stamp:
                    continue  # already extracted from this very file
            except ValueError:
                pass  # a damaged marker: extract again
            try:
                safe_extract_zip(path, out, dataset)
            except BadArchive as err:
                if from_dir is not None:
                    raise BadArchive(f"{err}; replace {path} with a good copy") from None
                path.unlink(missing_ok=True)  # a bad download must not block the rerun
                raise BadArchive(f"{err}; deleted it: a rerun downloads it again (--mirror URL for "
                                 "another host)") from None
            atomic_write_text(marker, json.dumps(stamp))
    return root


def main(argv: list[str] | None = None) -> int:
    """Command line of ``data_scripts/download_bop.py``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="download_bop.py", description="Download LINEMOD (lm) or Occlusion LINEMOD (lmo) in BOP format."
    )
    parser.add_argument("dataset", choices=sorted(ARCHIVES))
    parser.add_argument("--out", default="data", help="folder receiving <dataset>/ (default: data)")
    parser.add_argument("--mirror", help=f"base URL replacing {DEFAULT_BASE_URL} "
                                         "({dataset} in it is substituted)")
    parser.add_argument("--parts", nargs="+", help="archive parts, e.g. base models test_all train_pbr "
                                                   "(default: the required ones; --list shows them)")
    parser.add_argument("--from-dir", help="extract archives already downloaded to this folder")
    parser.add_argument("--archives-dir", help="where to keep downloads (default: <out>/archives)")
    parser.add_argument("--timeout", type=cli.float_in(0, open_low=True), default=30.0,
                        help="connection timeout, s (default: 30)")
    parser.add_argument("--retries", type=cli.int_in(0), default=3, help="resumed attempts after a broken transfer")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--list", action="store_true", help="list the archives and exit")
    args = parser.parse_args(argv)
    if args.list:
        for a in ARCHIVES[args.dataset]:
            flag = "required" if a.required else "optional"
            url = archive_url(args.dataset, a.name, args.mirror)
            known = f"{a.size} bytes" if a.size is not None else "size from the server"
            known += ", sha256 known" if a.sha256 is not None else ", zip CRCs (no published sha256)"
            print(f"{a.part:12s} {a.name:22s} {flag:8s} {url}  ({a.description}; checks: {known})")
        return 0
    try:
        return cli.run(parser.prog, _fetch, args)
    except DownloadError as err:  # the host, not the input: exit 1 with the manual instructions
        print(f"error: {err}", file=sys.stderr)
        return 1


def _fetch(args) -> int:
    root = fetch_dataset(
        args.dataset, args.out, parts=args.parts, mirror=args.mirror, from_dir=args.from_dir,
        archives_dir=args.archives_dir, timeout=args.timeout, retries=args.retries,
        progress=not args.no_progress,
    )
    print(f"{DATASET_NAMES[args.dataset]} ready in {root} (BOP layout); "
          f"read it with sspe.data.bop.BopDataset({str(root)!r}, 'test', obj_id=...)")
    return 0
