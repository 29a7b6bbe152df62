"""The project's error type for bad input: :class:`UserError`, and the rule that tells it from a bug.

Not a section of the paper. A *user error* is a bad argument, a bad or missing input file, or an
output that cannot be written; a command line (:mod:`sspe.cli`) reports it as one line and exit 2.
Anything else is a bug and keeps its traceback.

The rule (:func:`is_user_error`), decided once here:

* :class:`UserError` (a ``ValueError``, so that callers catching ``ValueError`` keep working) and its
  subclasses (:class:`sspe.rundir.FolderBusy`) are user errors. New code raises it.
* A plain ``ValueError`` is a user error only when a ``raise`` statement of the project's own code
  raised it (the innermost frame of its traceback is a ``raise`` line in ``sspe/`` or
  ``data_scripts/``): the hundreds of ``raise ValueError("expected ..., got ...")`` checks at the
  public boundary keep working. A ``ValueError`` raised inside numpy, torch or the standard library
  (numpy's ``LinAlgError`` for a singular matrix, ``int("x")``, ``a, b = (1, 2, 3)`` in our own
  code) is not: no file or option is named, so it is a bug to fix where the input is read.
* An ``OSError`` about a file (``FileNotFoundError``, ``PermissionError``, ``FileExistsError``,
  ``IsADirectoryError``, ``NotADirectoryError``, or any ``OSError`` with a file name: a full disk,
  a read-only folder) is a user error. An ``OSError`` without a file name is a bug (the writer
  should have named the file: :mod:`sspe.atomic` does).

>>> is_user_error(UserError("expected --seed in [0, 4294967295], got -1"))
True
"""

from __future__ import annotations

import linecache
import re
from pathlib import Path

__all__ = ["UserError", "is_user_error"]

#: Folders whose ``raise`` statements report user errors with a plain ``ValueError``.
PROJECT_FOLDERS = (Path(__file__).resolve().parent, Path(__file__).resolve().parents[1] / "data_scripts")
_FILE_ERRORS = (FileNotFoundError, PermissionError, FileExistsError, IsADirectoryError, NotADirectoryError)
#: The last frame of a traceback printed as text (an error re-raised from a DataLoader worker).
_FRAME = re.compile(r'File "([^"]+)", line \d+, in [^\n]*\n([^\n]*)')


class UserError(ValueError):
    """Bad input: an argument, an input file or an output; the message names it and says what was
    expected and what came."""


def _is_project_raise(filename: str, line: str) -> bool:
    try:
        path = Path(filename).resolve()
    except (OSError, ValueError):
        return False
    inside = any(folder == path.parent or folder in path.parents for folder in PROJECT_FOLDERS)
    return inside and line.strip().startswith("raise ")


def is_user_error(err: BaseException) -> bool:
    """Whether ``err`` reports bad input (see the module docstring) rather than a bug."""
    if isinstance(err, UserError) or isinstance(err, _FILE_ERRORS):
        return True
    if isinstance(err, OSError):
        return err.filename is not None
    if type(err) is not ValueError:  # numpy's LinAlgError, json's JSONDecodeError, ...: not ours
        return False
    text = str(err)
    if "Original Traceback" in text:  # re-raised from a DataLoader worker: its frames are text
        frames = _FRAME.findall(text)
        return bool(frames) and _is_project_raise(*frames[-1])
    tb = err.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    code = tb.tb_frame.f_code
    return _is_project_raise(code.co_filename, linecache.getline(code.co_filename, tb.tb_lineno))
