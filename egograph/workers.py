"""Worker processes forked from this one: the benchmark's jobs and the
windows of a long recording.

Why fork: a forked worker starts in milliseconds with GTSAM, Pinocchio and
numba's compiled kernels already imported, where a spawned one re-imports
them (seconds). A worker of a pool is a daemon and cannot fork workers of
its own: :func:`can_fork_workers` says so, and its caller then runs its
jobs in its own process.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import os
import signal


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def can_fork_workers() -> bool:
    """False inside a pool's worker (a daemon process may not have children)."""
    return not multiprocessing.current_process().daemon


def fork_pool(workers: int) -> multiprocessing.pool.Pool:
    """A pool of ``workers`` forked processes, each started with fresh
    progress-bar locks and SIGTERM's default action, and running one job
    (``maxtasksperchild=1``: each job's peak memory is its own)."""
    return multiprocessing.get_context("fork").Pool(workers, initializer=_start_worker, maxtasksperchild=1)


def _start_worker() -> None:
    """Pool initializer: :func:`_release_inherited_locks`, and SIGTERM back to
    its default action. The pool ends its idle workers with SIGTERM; the
    command line's handler, inherited at the fork, would make each of them
    print a ``Terminated`` traceback at the end of a successful run (seen
    2026-12-24 after smoothing a 10-minute recording)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _release_inherited_locks()


def _release_inherited_locks() -> None:
    """Fresh tqdm write locks (part of the pool's initializer). The pool forks each new
    worker from its own thread while the parent's main thread may be
    drawing a progress bar, holding tqdm's class-wide thread lock; the
    child's copy of that lock then stays held for ever and the worker hangs
    at its first ``tqdm(...)`` (even a disabled one). Seen 2026-12-13: both
    benchmark workers hung in ``tqdm.__new__`` after 320 of 513 runs."""
    from tqdm import tqdm
    from tqdm.std import TqdmDefaultWriteLock, TRLock

    TqdmDefaultWriteLock.th_lock = TRLock()
    tqdm.set_lock(TqdmDefaultWriteLock())
