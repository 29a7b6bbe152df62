"""Provenance of result files (DESIGN.md, "Results and provenance").

Every result file records what regenerates it and where it came from: the command line, the git
commit (and whether the working tree had uncommitted changes to tracked files), library versions,
the hardware and the date. No host name, user name or path outside the repository is recorded.
Files are written atomically (:mod:`sspe.atomic`), so a reader never sees half a file.
"""

from __future__ import annotations

import datetime as _dt
import importlib
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from sspe.atomic import atomic_write_text

_REPO_DIR = Path(__file__).resolve().parent.parent
_VERSIONED = ("torch", "numpy", "sspe", "cv2", "scipy")


def git_state(repo_dir: str | os.PathLike | None = None) -> dict | None:
    """Commit and dirtiness of the git checkout holding ``repo_dir`` (default: this package's).

    Returns:
        ``{"commit": 40-hex sha, "dirty": bool}``, where dirty means tracked files differ from the
        commit (untracked files, e.g. new results, do not count); None when ``repo_dir`` is not in a
        git checkout or git is unavailable.
    """
    cwd = Path(repo_dir) if repo_dir is not None else _REPO_DIR

    def run(*args: str) -> str | None:
        try:  # --no-optional-locks: `git status` must not take .git/index.lock (a concurrent commit fails)
            proc = subprocess.run(["git", "--no-optional-locks", "-C", str(cwd), *args], capture_output=True,
                                  text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return proc.stdout.strip() if proc.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    if not commit:
        return None
    status = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def _version(module: str) -> str | None:
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    return str(getattr(mod, "__version__", None))


def hardware() -> dict:
    """Platform, CPU count, torch threads and CUDA device names (no host name)."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": None,
        "cuda_devices": [],
    }
    try:
        import torch
    except ImportError:
        return info
    info["torch_threads"] = torch.get_num_threads()
    if torch.cuda.is_available():
        info["cuda_devices"] = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
    return info


def provenance(command: str | list[str] | None = None, repo_dir: str | os.PathLike | None = None) -> dict:
    """Describe the current run for a result file.

    Args:
        command: the command that regenerates the result, as a string or an argv list; default
            the interpreter's own command line (``sys.orig_argv``, so ``python -m sspe.evaluate
            ...`` stays a module call) with the interpreter path shortened to ``python``,
            shell-quoted with ``shlex``.
        repo_dir: folder whose git checkout is recorded (default: the one holding ``sspe``).

    Returns:
        dict with ``command`` (str), ``git`` (see :func:`git_state`), ``versions`` (python, torch,
        numpy, sspe, cv2, scipy; None when not installed), ``hardware`` (see :func:`hardware`) and
        ``date`` (ISO 8601, UTC, seconds).

    >>> sorted(provenance("python -m sspe.evaluate --object can"))
    ['command', 'date', 'git', 'hardware', 'versions']
    """
    if command is None:
        argv = list(getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv])
        command = ["python", *argv[1:]]
    if isinstance(command, (list, tuple)):
        if not all(isinstance(a, str) for a in command):
            raise ValueError(f"expected command as a str or a list of str, got {command!r}")
        command = shlex.join(command)
    if not isinstance(command, str):
        raise ValueError(f"expected command as a str or a list of str, got {type(command).__name__}")
    versions = {"python": platform.python_version()}
    versions.update({name: _version(name) for name in _VERSIONED})
    return {
        "command": command,
        "git": git_state(repo_dir),
        "versions": versions,
        "hardware": hardware(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def _to_json(obj: Any) -> Any:
    """``json.dump`` fallback for numpy scalars and arrays and paths."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def read_json(path: str | os.PathLike, missing: str) -> Any:
    """Parse the JSON file ``path``.

    Raises:
        FileNotFoundError: no such file; the message is ``missing`` (what the file is, and how to
            write it). ValueError: not UTF-8 text or not valid JSON, naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(missing)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start}: {err.reason}), so not a JSON file") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (temp file in the same folder, fsync, replace).

    numpy scalars and arrays become numbers and lists. NaN and infinities are rejected (they are not
    JSON): record a missing value as None.

    Args:
        path: target file; its folder must exist.
        obj: JSON-serialisable data.
        indent: passed to ``json.dumps``.

    Returns:
        The path written.

    Raises:
        FileNotFoundError: the folder does not exist.
        ValueError: ``obj`` holds NaN/inf or something that is not JSON-serialisable.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write {path}: folder {path.parent} does not exist")
    try:
        text = json.dumps(obj, indent=indent, allow_nan=False, default=_to_json)
    except (TypeError, ValueError) as err:
        raise ValueError(f"cannot write {path} as JSON: {err}") from err
    return atomic_write_text(path, text + "\n")


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
