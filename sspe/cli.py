"""The one error path of every command line: a user error is exit 2 and one line; the rest are bugs.

Not a section of the paper. Every command line of the package (``python -m sspe.train``,
``sspe.evaluate``, ``sspe.bench``, ``sspe.experiments``, ``data_scripts/*.py``) runs its work through
:func:`run`. A *user error* is a bad argument, a bad or missing input file, or an output that cannot
be written; which exceptions are user errors is decided in :mod:`sspe.errors`
(:func:`~sspe.errors.is_user_error`): the project's :class:`~sspe.errors.UserError`, a
``ValueError`` raised by a ``raise`` statement of the project's own code (never numpy's
``LinAlgError`` or a ``ValueError`` from inside a library), and an ``OSError`` about a file (a
missing file, a permission, a full disk: the file is named).

:func:`run` turns such an error into one line on stderr, ``PROG: error: MESSAGE``, and exit status
2 (:data:`EXIT_USER_ERROR`, argparse's own status for a bad argument). Every other exception keeps
its traceback: it means a bug in the library. Ctrl-C (``KeyboardInterrupt``) ends a command with
one line and status 130, SIGTERM (:class:`Terminated`, raised in the main thread while :func:`run`
runs, so that every ``finally`` clean-up runs as for Ctrl-C: temporaries removed, worker pools
stopped, locks released) with one line and status 143. A command's worker processes call
:func:`worker_signals` first: they leave Ctrl-C to their parent and end with it, quietly, however
it ends. PROG is the parser's ``prog``, so that a bad argument (argparse's error)
and a bad file (ours) start the same way. :func:`main` is the whole ``main()`` of a command: parse,
run, and leave torch's thread count as it was (a command called in-process, from a notebook or a
test, changes nothing for its caller).

Numeric options are range-checked while parsing, before anything is written: ``type=``
:func:`int_in` / :func:`float_in`, ``--seed``: :func:`seed` (the range of ``train.seed``), ``--threads``:
:func:`threads`, ``--workers``: :func:`workers` (at most :data:`MAX_THREADS`); no command has a
numeric option without a range (a test reads every parser).

>>> message(PermissionError(13, "Permission denied", "runs/x/.lock"))
'runs/x/.lock: Permission denied'
"""

from __future__ import annotations

import argparse
import ctypes
import math
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from sspe.errors import UserError, is_user_error

__all__ = ["EXIT_USER_ERROR", "EXIT_INTERRUPTED", "EXIT_TERMINATED", "MAX_THREADS", "Terminated", "is_user_error",
           "message", "run", "main", "worker_signals", "set_threads", "int_in", "float_in", "seed", "threads", "workers"]

#: Exit status of a user error (as argparse's for a bad argument).
EXIT_USER_ERROR = 2
#: Exit status of a command stopped by Ctrl-C (the shell's 128 + SIGINT).
EXIT_INTERRUPTED = 130
#: Exit status of a command stopped by SIGTERM (the shell's 128 + SIGTERM).
EXIT_TERMINATED = 128 + signal.SIGTERM
#: Most torch CPU threads, or worker processes, a command may ask for (more than any machine this
#: runs on has cores).
MAX_THREADS = 1024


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


class Terminated(KeyboardInterrupt):
    """SIGTERM while a command runs (:func:`run`): unwinds like Ctrl-C, so its clean-ups run."""


def _terminate(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one is enough: the clean-up it starts is not cut short
    raise Terminated()


def run(prog: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> int:
    """Call ``fn(*args, **kwargs)`` and return its exit status (None counts as 0).

    A user error (:func:`is_user_error`) prints ``PROG: error: MESSAGE`` to stderr and returns
    :data:`EXIT_USER_ERROR`; Ctrl-C prints ``PROG: interrupted`` and returns
    :data:`EXIT_INTERRUPTED`; SIGTERM (in the main thread, where no other handler is set)
    raises :class:`Terminated` in ``fn``, prints ``PROG: terminated (SIGTERM)`` and returns
    :data:`EXIT_TERMINATED`; any other exception propagates with its traceback.
    """
    old = None
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        old = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(fn(*args, **kwargs) or 0)
    except Terminated:
        print(f"{prog}: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as err:  # noqa: BLE001 - sorted into user errors and bugs
        if not is_user_error(err):
            raise
        print(f"{prog}: error: {message(err)}", file=sys.stderr)
        return EXIT_USER_ERROR
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


#: Linux's prctl option that sends a signal to a process when its parent ends.
_PR_SET_PDEATHSIG = 1


def worker_signals() -> None:
    """Call first in a command's worker process (a pool's initializer).

    Ctrl-C, which the terminal sends to the whole process group, is left to the parent (it stops
    its workers: no ``KeyboardInterrupt`` traceback per worker); SIGTERM ends the worker at once and
    quietly (``Pool.terminate``); and the worker ends when its parent ends, however that ends, even
    by SIGKILL (Linux: ``PR_SET_PDEATHSIG``), so that none outlives its command to print a
    ``BrokenPipeError`` traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # no libc to call: the parent's pool shutdown still ends it
            pass
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(0)  # the parent ended before the request above: end now, as it would have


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
        if not 1 <= threads <= MAX_THREADS:
            raise UserError(f"expected --threads a positive number of at most {MAX_THREADS}, got {threads}")
        torch.set_num_threads(threads)


def int_in(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in [low, high] (None: unbounded), else argparse's one-line error.

    >>> int_in(0, 5)("3")
    3
    """
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected an integer in {_interval(low, high)}, got {text}")
        return value

    parse.__name__ = "integer"
    parse.low, parse.high = low, high  # for the test that feeds every option a value out of range
    return parse


def float_in(low: float | None = None, high: float | None = None, *, open_low: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in [low, high] (``open_low``: (low, high]), else argparse's error."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        too_low = low is not None and (value <= low if open_low else value < low)
        if not math.isfinite(value) or too_low or (high is not None and value > high):
            where = _interval(low, high).replace("[", "(", 1) if open_low else _interval(low, high)
            raise argparse.ArgumentTypeError(f"expected a number in {where}, got {text}")
        return value

    parse.__name__ = "number"
    parse.low, parse.high = low, high
    return parse


def _interval(low, high) -> str:
    return f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"


def seed(text: str) -> int:
    """The argparse ``type`` of every ``--seed``: an integer in [0, :data:`sspe.config.sections.MAX_SEED`]."""
    from sspe.config.sections import MAX_SEED  # the config's own range (train.seed)

    return int_in(0, MAX_SEED)(text)


#: The argparse ``type`` of every ``--threads``: torch CPU threads in [1, :data:`MAX_THREADS`].
threads = int_in(1, MAX_THREADS)
#: The argparse ``type`` of every ``--workers``: worker processes in [1, :data:`MAX_THREADS`].
workers = int_in(1, MAX_THREADS)
