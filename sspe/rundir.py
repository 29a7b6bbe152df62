"""Run folders: one owner at a time, no temporary file left behind, outputs checked before the work.

Not a section of the paper: the machinery that keeps two runs from mixing their files.

* **One owner.** A process that writes a run folder (``sspe.train --out``, the synthetic
  generator's ``--out``, ``sspe.experiments --out`` and ``--work``, the downloader's dataset folder)
  first takes :func:`lock_folder`: an exclusive, non-blocking ``fcntl.flock`` on ``FOLDER/.lock``,
  which holds the owner's pid. A second process gets :class:`FolderBusy` (a ``ValueError``, so its
  command line ends with exit 2) naming the holder's pid; nothing of the folder is touched. For a
  single output file (``sspe.evaluate --out``) :func:`lock_output` locks ``.NAME.lock`` beside it.
  The kernel drops the lock when its process ends, however it ends (also on SIGKILL), so a stale
  lock cannot block a rerun; the lock file itself stays (deleting it would let two processes lock
  two different files of the same name).
* **No temporaries left behind.** Files are written to a hidden temporary in the same folder and
  renamed (:func:`sspe.provenance.atomic_write_json`, :func:`sspe.checkpoint.save_checkpoint`,
  ...); a process killed mid-write leaves its temporary. The owner removes them when it starts,
  with :func:`clean_temporaries` (which leaves alone the sub-folders that have owners of their own).
* **Outputs checked first.** :func:`check_output_file` fails at once on an output path that cannot
  be written, before an expensive run; :func:`check_not_an_input` refuses an output that is one of
  the command's inputs, lies inside an input folder, or lies inside a folder that another command
  owns (a training run, a dataset: :data:`OWNED_MARKERS`), so that ``sspe.evaluate --out RUN/last.pt``
  cannot replace a checkpoint with a JSON file.
* **One discipline.** Every command claims each output before its work: :func:`claim_output` for
  a file (checked against the inputs, then locked), :func:`claim_folder` for a folder (also
  refused when it holds another command's files), so that every command refuses the same outputs
  with the same one line.
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import tempfile
from collections.abc import Collection, Mapping
from pathlib import Path

from sspe.errors import UserError

__all__ = ["LOCK_NAME", "TEMPORARY", "OWNED_MARKERS", "FolderBusy", "RunLock", "lock_folder", "lock_output", "is_lock",
           "lock_holder", "clean_temporaries", "check_output_file", "check_not_an_input", "claim_output", "claim_folder"]

LOCK_NAME = ".lock"
#: Names of the temporaries this package writes: ``.NAME.XXXX.tmp`` (:mod:`sspe.atomic`); also
#: those of earlier versions, ``.NAME.extracting`` (archive extraction) and ``.NAME.npz.XXXX.npz``
#: (the experiments' instance cache), so that a folder they left is cleaned too.
TEMPORARY = re.compile(r"^\..+(\.tmp|\.extracting|\.npz\.[^.]+\.npz)$")
#: Files that mark a folder as another command's (what they are, for the message): a training run,
#: a generated benchmark, any BOP dataset.
OWNED_MARKERS = {"run.json": "a training run", "last.pt": "a training run", ".complete": "a generated dataset",
                 ".config.json": "a generated dataset", "models/models_info.json": "a BOP dataset"}


class FolderBusy(UserError):
    """Another process holds the lock of a run folder or output."""


class RunLock:
    """A held lock; :meth:`release` (or leaving the ``with`` block) gives it up."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self._fd = path, fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def _make_folder(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ValueError(f"{folder} exists and is not a folder; expected a folder (or a new path)") from None
    except NotADirectoryError:
        raise ValueError(f"cannot create folder {folder}: a part of its path is a file") from None
    except OSError as err:
        raise ValueError(f"cannot create folder {folder}: {err.strerror or err}") from None


_BUSY = (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)


def _holder(fd: int) -> str:
    """``"process PID"`` of the lock file ``fd`` (its holder wrote its pid there)."""
    holder = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
    return f"process {holder[0]}" if holder else "another process"


def lock_holder(folder: str | os.PathLike) -> str | None:
    """Who holds ``folder``'s lock now (``"process PID"``), or None (no lock file, or no holder).

    A probe for a reader of the folder (a dataset that its generator or downloader may still be
    writing): it takes a shared lock and drops it at once, and writes nothing (a read-only dataset
    is fine).
    """
    try:
        fd = os.open(Path(folder) / LOCK_NAME, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as err:
        return _holder(fd) if err.errno in _BUSY else None
    finally:
        os.close(fd)  # also drops the shared lock
    return None


def _lock(path: Path, what: str) -> RunLock:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise ValueError(f"cannot write in {path.parent} ({err.strerror or err}); expected a writable "
                         "folder") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno not in _BUSY:
            os.close(fd)
            raise
        pid = _holder(fd)
        os.close(fd)
        raise FolderBusy(f"{what} is in use by {pid} (lock {path}); wait for it to finish or choose "
                         "another output") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return RunLock(path, fd)


def lock_folder(folder: str | os.PathLike) -> RunLock:
    """Create ``folder`` if needed and lock it for this process (``FOLDER/.lock``).

    Returns:
        The held :class:`RunLock` (a context manager).

    Raises:
        FolderBusy: another process holds the lock; the message names its pid.
        ValueError: ``folder`` is a file, or cannot be created or written.
    """
    folder = Path(folder)
    _make_folder(folder)
    return _lock(folder / LOCK_NAME, str(folder))


def check_output_file(path: str | os.PathLike) -> Path:
    """Fail now if ``path`` cannot be written as a file: create its folder, try a temporary in it.

    Raises:
        ValueError: ``path`` is a folder, or its folder cannot be created or written.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; expected the path of a file to write")
    _make_folder(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise ValueError(f"cannot write {path} ({err.strerror or err}); expected a writable folder") from None
    os.close(fd)
    os.unlink(tmp)
    return path


def check_not_an_input(out: str | os.PathLike, inputs: Mapping[str, str | os.PathLike | None],
                       option: str = "--out") -> Path:
    """Refuse an output file that would destroy an input or another command's folder.

    Args:
        out: the output file.
        inputs: the command's inputs by option, ``{"--checkpoint": path, "--data": root}`` (None: not given).
        option: the output's option, for the message.

    Returns:
        ``out`` as a ``Path``.

    Raises:
        UserError: ``out`` is one of ``inputs`` (also through a link), lies inside an input folder,
            or lies inside a folder holding one of :data:`OWNED_MARKERS`; the message names both.
    """
    out = Path(out)
    target = out.resolve()
    for name, given in inputs.items():
        if given is None:
            continue
        source = Path(given).resolve()
        same = target == source or (out.exists() and Path(given).exists() and os.path.samefile(out, given))
        if same:
            raise UserError(f"{option} {out} is the {name} input {given}; writing it would destroy it: "
                            "choose another output")
        if source.is_dir() and source in target.parents:
            raise UserError(f"{option} {out} lies inside the {name} folder {given}; choose an output outside it")
    for folder in target.parents:
        for marker, what in OWNED_MARKERS.items():
            if (folder / marker).is_file():
                raise UserError(f"{option} {out} lies inside {folder}, {what} (it holds {marker}); writing "
                                "there could replace its files: choose an output outside it")
    return out


def is_lock(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a lock file of this module (a folder's :data:`LOCK_NAME`, an output
    file's ``.NAME.lock``): left in place after its run, like the lock files of most tools."""
    name = Path(path).name
    return name == LOCK_NAME or (name.startswith(".") and name.endswith(".lock"))


def lock_output(path: str | os.PathLike, *companions: str | os.PathLike) -> RunLock:
    """Lock the output file ``path`` for this process (``.NAME.lock`` beside it); see :func:`lock_folder`.

    Its folder is created; stale temporaries of ``path`` and of ``companions`` (files written with
    it, e.g. a shipped model's record; ``.NAME.XXXX.tmp``) are removed.
    """
    path = check_output_file(path)
    lock = _lock(path.parent / f".{path.name}.lock", str(path))
    for other in (path, *map(Path, companions)):
        for stale in other.parent.glob(f".{other.name}.*.tmp"):
            stale.unlink(missing_ok=True)
    return lock


def clean_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporaries (:data:`TEMPORARY`) under ``folder``; call it holding the folder's lock.

    Sub-folders with a ``.lock`` of their own (another run's folder, e.g. a training run inside the
    experiments' work folder) are left to their owners.

    Returns:
        The removed files.
    """
    folder = Path(folder)
    removed = []
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not (Path(root) / d / LOCK_NAME).exists()]
        for name in files:
            if TEMPORARY.match(name):
                path = Path(root) / name
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed


def claim_output(path: str | os.PathLike, inputs: Mapping[str, str | os.PathLike | None] | None = None,
                 option: str = "--out", *companions: str | os.PathLike) -> RunLock:
    """A command's output file, claimed before its work: refused when it would destroy an input or
    another command's folder (:func:`check_not_an_input`), then locked (:func:`lock_output`, which
    also fails at once on an unwritable path).

    Returns:
        The held :class:`RunLock`.

    Raises:
        UserError: the output is an input or lies in another's folder. FolderBusy: another process
            holds it. ValueError: it cannot be written.
    """
    check_not_an_input(path, inputs or {}, option)
    return lock_output(path, *companions)


def claim_folder(folder: str | os.PathLike, inputs: Mapping[str, str | os.PathLike | None] | None = None,
                 option: str = "--out", own: Collection[str] = ()) -> RunLock:
    """A command's output folder, claimed before its work: refused when it would destroy an input or
    lies in another command's folder (:func:`check_not_an_input`) or itself holds another command's
    files (a marker of :data:`OWNED_MARKERS` not in ``own``, the markers this command writes: a
    training run's ``--out`` may hold ``run.json``, not a dataset's ``models/models_info.json``);
    then locked (:func:`lock_folder`).

    Raises:
        UserError, FolderBusy, ValueError: as :func:`claim_output`.
    """
    folder = check_not_an_input(folder, inputs or {}, option)
    for marker, what in OWNED_MARKERS.items():
        if marker not in own and (folder / marker).is_file():
            raise UserError(f"{option} {folder} is {what} (it holds {marker}); writing there could replace its "
                            "files: choose another folder")
    return lock_folder(folder)
