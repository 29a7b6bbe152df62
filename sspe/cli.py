"""The one error path of every command line: a user error is exit 2 and one line; the rest are bugs.

Not a section of the paper. Every command line of the package (``python -m sspe.train``,
``sspe.evaluate``, ``sspe.bench``, ``sspe.experiments``, ``data_scripts/*.py``) runs its work through
:func:`run`. A *user error* is a bad argument, a bad or missing input file, or an output that cannot
be written. The library reports one by raising

* ``ValueError``, whose message names the argument or the file and says what was expected and what
  came (the convention of every public function here), or
* an ``OSError`` about a file: ``FileNotFoundError``, ``PermissionError``, ``FileExistsError``,
  ``IsADirectoryError``, ``NotADirectoryError``, or any other ``OSError`` that carries a file name.

:func:`run` turns such an error into one line on stderr, ``PROG: error: MESSAGE``, and exit status
2 (:data:`EXIT_USER_ERROR`, argparse's own status for a bad argument). Every other exception keeps
its traceback: it means a bug in the library. PROG is the parser's ``prog``, so that a bad argument
(argparse's error) and a bad file (ours) start the same way. :func:`main` is the whole ``main()``
of a command: parse, run, and leave torch's thread count as it was (a command called in-process,
from a notebook or a test, changes nothing for its caller).

>>> message(PermissionError(13, "Permission denied", "runs/x/.lock"))
'runs/x/.lock: Permission denied'
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["EXIT_USER_ERROR", "is_user_error", "message", "run", "main", "set_threads"]

#: Exit status of a user error (as argparse's for a bad argument).
EXIT_USER_ERROR = 2
_FILE_ERRORS = (FileNotFoundError, PermissionError, FileExistsError, IsADirectoryError, NotADirectoryError)


def is_user_error(err: BaseException) -> bool:
    """Whether ``err`` reports a bad argument, input file or output (see the module docstring)."""
    if isinstance(err, (ValueError, *_FILE_ERRORS)):
        return True
    return isinstance(err, OSError) and err.filename is not None


def message(err: BaseException) -> str:
    """``err`` as one line that names the file where the error is about one.

    An ``OSError`` from the system (``errno`` set) becomes ``FILE: reason``. An error re-raised
    from a ``torch.utils.data.DataLoader`` worker (whose message holds the worker's traceback) is
    reduced to the original error's message. Line breaks become spaces.
    """
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        names = [str(err.filename)] + ([str(err.filename2)] if err.filename2 is not None else [])
        return f"{' -> '.join(names)}: {err.strerror}"
    text = str(err).strip()
    if "Original Traceback" in text:  # torch's ExceptionWrapper: the last line is "Type: message"
        last = text.splitlines()[-1].strip()
        text = last.split(": ", 1)[1] if ": " in last else last
    if not text:
        return type(err).__name__
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def run(prog: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> int:
    """Call ``fn(*args, **kwargs)`` and return its exit status (None counts as 0).

    A user error (:func:`is_user_error`) prints ``PROG: error: MESSAGE`` to stderr and returns
    :data:`EXIT_USER_ERROR`; any other exception propagates with its traceback.
    """
    try:
        return int(fn(*args, **kwargs) or 0)
    except Exception as err:  # noqa: BLE001 - sorted into user errors and bugs
        if not is_user_error(err):
            raise
        print(f"{prog}: error: {message(err)}", file=sys.stderr)
        return EXIT_USER_ERROR


def main(parser: argparse.ArgumentParser, fn: Callable[..., Any], argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) with ``parser`` and return :func:`run` of
    ``fn(args, argv)`` under the parser's ``prog``; torch's CPU thread count is restored after."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    try:
        return run(parser.prog, fn, args, argv)
    finally:
        if threads is not None:
            torch.set_num_threads(threads)


def set_threads(threads: int | None) -> None:
    """Apply a command's ``--threads`` (torch CPU threads; None keeps torch's choice)."""
    import torch

    if threads is not None:
        if threads < 1:
            raise ValueError(f"expected --threads a positive number, got {threads}")
        torch.set_num_threads(threads)
