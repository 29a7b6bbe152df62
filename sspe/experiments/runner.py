"""Running a study's jobs in this process or in worker processes, with progress bars.

A job is a picklable tuple ``(function, args)``; ``function`` is a module-level callable that takes
``(*args, position=...)`` and returns the list of files it wrote. With ``workers > 1`` the jobs run in
a spawned process pool, each worker drawing its per-run bars on its own terminal line. Jobs run with
one torch thread (in the workers, and here while ``workers == 1``): the pose heads are small, a
second thread gains little and, on a busy machine, spinning threads slow small operations down by
orders of magnitude; parallelism comes from the workers. The overall bar (line
0) counts finished jobs. A job that fails stops the study after the running jobs finish; every file
already written stays valid, so the rerun resumes.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence

import torch

from sspe.cli import worker_signals

__all__ = ["run_jobs"]

_SLOT = {"position": 0}


def _init_worker(slots) -> None:
    import torch

    worker_signals()  # Ctrl-C and SIGTERM end the study's workers with it, quietly
    torch.set_num_threads(1)
    _SLOT["position"] = slots.get() + 1


def _call(job):
    fn, args = job
    return fn(*args, position=_SLOT["position"])


def run_jobs(jobs: Sequence[tuple[Callable, tuple]], workers: int = 1, progress: bool = True,
             desc: str = "jobs") -> list[str]:
    """Run ``jobs`` and return the concatenated lists of written files.

    Args:
        jobs: ``(function, args)`` pairs.
        workers: processes; 1 runs the jobs here, one after the other.
        progress: show the overall bar.
        desc: the overall bar's label.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"expected workers a positive int, got {workers!r}")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc=desc, position=0, unit="job", dynamic_ncols=True)
    written: list[str] = []
    threads = torch.get_num_threads()
    try:
        if workers == 1 or len(jobs) <= 1:
            _SLOT["position"] = 1  # below the overall bar
            torch.set_num_threads(1)
            for job in jobs:
                written += _call(job)
                if bar is not None:
                    bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            slots = ctx.Manager().Queue()
            n = min(workers, len(jobs))
            for i in range(n):
                slots.put(i)
            with ctx.Pool(n, initializer=_init_worker, initargs=(slots,)) as pool:
                for files in pool.imap_unordered(_call, jobs):
                    written += files
                    if bar is not None:
                        bar.update(1)
    finally:
        torch.set_num_threads(threads)
        if bar is not None:
            bar.close()
    return written
