"""Atomic file writes: the one place in the library that replaces a file.

A reader (or a run resumed after a crash) sees the old file or the new one, never half of one: the
data go to a temporary file in the target's folder, which is flushed, optionally fsynced, given the
usual permissions (``0o666`` less the umask; ``mkstemp`` makes ``0o600``) and renamed over the
target with ``os.replace`` (atomic on POSIX within one file system). On any error the temporary
file is removed and the target is left as it was.

    with atomic_open(path, "wb") as f:      # any writer that takes a file object
        torch.save(obj, f)
    atomic_write_bytes(path, png_bytes)
    atomic_write_text(path, text)

:func:`sspe.provenance.atomic_write_json` (result files) is built on :func:`atomic_open`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

__all__ = ["atomic_open", "atomic_write_bytes", "atomic_write_text"]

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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            if durable:
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if durable:
        _fsync_folder(path.parent)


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
