"""Atomic file writes: the one place in the library that replaces a file.

A reader (or a run resumed after a crash) sees the old file or the new one, never half of one: the
data go to a temporary file in the target's folder, which is flushed, optionally fsynced, given the
usual permissions (``0o666`` less the umask; ``mkstemp`` makes ``0o600``) and renamed over the
target with ``os.replace`` (atomic on POSIX within one file system). On any error the temporary
file is removed and the target is left as it was. An ``OSError`` of the writing (a full disk, a
quota) that names no file is re-raised naming the target, so that the command line reports it as
one line (:mod:`sspe.errors`).

    with atomic_open(path, "wb") as f:      # any writer that takes a file object
        torch.save(obj, f)
    atomic_write_bytes(path, png_bytes)
    atomic_write_text(path, text)

Files that belong together (a shipped model and its record) are staged by :func:`staged_files`:
written to temporaries beside their targets, checked by the caller, and put in place one right
after the other only when all are complete, so an error or a kill before that leaves every
previous target as it was.

:func:`sspe.provenance.atomic_write_json` (result files) is built on :func:`atomic_open`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator, NoReturn

__all__ = ["atomic_open", "atomic_write_bytes", "atomic_write_text", "staged_files", "temporary_beside",
           "write_or_rescue", "rescue_and_raise"]

_UMASK = os.umask(0o022)
os.umask(_UMASK)
_MODES = ("w", "wb")


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", *, durable: bool = True,
                parents: bool = False) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on a clean exit it replaces ``path``.

    Args:
        path: the target file.
        mode: ``"wb"`` (bytes) or ``"w"`` (UTF-8 text).
        durable: fsync the file before the rename and the folder after it (result files,
            checkpoints); False for bulk data that a rerun regenerates (the benchmark's images).
        parents: create the target's folder if missing (else a missing folder is an error).

    Raises:
        FileNotFoundError: the folder does not exist and ``parents`` is False.
        ValueError: ``mode`` is not one of ``"w"``, ``"wb"``.
    """
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    elif not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write {path}: folder {path.parent} does not exist")
    tmp = temporary_beside(path)
    try:
        with _named(path), open(tmp, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            if durable:
                os.fsync(f.fileno())
        _put_in_place(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        _fsync_folder(path.parent)


def temporary_beside(path: str | os.PathLike) -> Path:
    """A new empty hidden temporary file ``.NAME.XXXX.tmp`` in ``path``'s folder (which must exist)."""
    path = Path(path)
    with _named(path):
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    return Path(tmp)


@contextlib.contextmanager
def staged_files(*paths: str | os.PathLike, durable: bool = True) -> Iterator[list[Path]]:
    """Temporaries beside ``paths`` (one each, in the targets' folders) that replace them together.

    The caller writes each temporary by its path (and may read them back, measure or check them)
    inside the ``with`` block. On a clean exit each is fsynced and renamed over its target, in the
    order given, one right after the other; on an error (or a kill) inside the block every
    temporary is removed (a kill leaves them to :func:`sspe.rundir.clean_temporaries`) and no
    target has changed. Order the paths so that the last one validates the others (a shipped
    model's record last): a kill between two renames then leaves a pair that its reader refuses,
    never one that it accepts wrongly.

    Raises:
        FileNotFoundError: a target's folder does not exist.
        ValueError: no path, or the same path twice.
    """
    targets = [Path(p) for p in paths]
    if not targets or len({p.resolve() for p in targets}) != len(targets):
        raise ValueError(f"expected distinct paths to stage, got {[str(p) for p in targets]}")
    for path in targets:
        if not path.parent.is_dir():
            raise FileNotFoundError(f"cannot write {path}: folder {path.parent} does not exist")
    temps: list[Path] = []
    try:
        temps.extend(temporary_beside(path) for path in targets)
        yield list(temps)
        for tmp, path in zip(temps, targets):
            if durable:
                with _named(path), open(tmp, "rb+") as f:
                    os.fsync(f.fileno())
        for tmp, path in zip(temps, targets):
            _put_in_place(tmp, path)
    except BaseException:
        for tmp in temps:
            tmp.unlink(missing_ok=True)
        raise
    if durable:
        for folder in {path.parent for path in targets}:
            _fsync_folder(folder)


def write_or_rescue(paths, write, what: str = "the result") -> None:
    """``write(staged)`` into :func:`staged_files` of ``paths``; when that fails with an ``OSError``
    (a full disk, a folder made read-only meanwhile), the same ``write`` is tried once more into a new
    folder of the system's temporary directory, so that work already done is not lost, and the error
    is raised again naming the first target and where ``what`` was saved (or that it could not be).
    """
    targets = [Path(p) for p in paths]
    try:
        with staged_files(*targets) as staged:
            write(staged)
    except OSError as err:
        rescue_and_raise(err, targets, write, what)


def rescue_and_raise(err: OSError, paths, write, what: str = "the result") -> NoReturn:
    """After ``err`` stopped the writing of ``paths``: ``write`` the same files once more into a new
    folder of the system's temporary directory (their names kept), and raise ``err`` again naming the
    first target and where ``what`` was saved (or that it could not be). :func:`write_or_rescue`'s
    second half, for a writer whose targets are staged by its caller (``sspe.export``'s pair)."""
    targets = [Path(p) for p in paths]
    try:
        rescue = Path(tempfile.mkdtemp(prefix="sspe-rescue-"))
        write([rescue / path.name for path in targets])
        where = f"{what} was saved to {rescue}"
    except OSError as again:
        where = f"{what} could not be saved elsewhere either ({again.strerror or again})"
    raise OSError(err.errno, f"{err.strerror or err}; {where}", str(targets[0])) from err


def _put_in_place(tmp: Path, path: Path) -> None:
    """Give ``tmp`` the usual permissions and rename it over ``path`` (the package's one rename)."""
    with _named(path):
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)


@contextlib.contextmanager
def _named(path: Path) -> Iterator[None]:
    """Re-raise an ``OSError`` that names no file (ENOSPC from a write) naming ``path``."""
    try:
        yield
    except OSError as err:
        if err.filename is not None or err.errno is None:
            raise
        raise type(err)(err.errno, err.strerror or str(err), str(path)) from err


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, durable: bool = True,
                       parents: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`); returns the path."""
    with atomic_open(path, "wb", durable=durable, parents=parents) as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, durable: bool = True,
                      parents: bool = False) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_open`); returns the path."""
    with atomic_open(path, "w", durable=durable, parents=parents) as f:
        f.write(text)
    return Path(path)


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every file system allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
