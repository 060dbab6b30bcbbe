"""Worker processes shared by `run`, `sweep` and the evaluation workers: how many cores, how many torch threads
per worker, and the spawned process pools whose workers all get the same set-up.

Do not import torch, numpy or the simulator at module level here: a spawned worker imports
this module before its initializer limits the thread pools.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

# pybullet and torch do not survive fork: every worker process is spawned.
SPAWN = multiprocessing.get_context("spawn")


def available_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def threads_per_worker(workers: int, cpus: int | None = None, wanted: int = 1) -> int:
    """Torch threads of each local worker: the config's ``wanted`` count, lowered to the
    cores shared out (at least 1) so that the workers never oversubscribe the machine. With
    the default of 1 a run gets the same thread count, hence the same numbers, whatever
    ``--workers`` is (torch results can differ in the last bits between thread counts)."""
    return min(64, wanted, max(1, (cpus or available_cpus()) // max(1, workers)))


def physics_workers_for(jobs: int, cpus: int | None = None) -> int:
    """Physics worker processes (sim/parallel.py) each of ``jobs`` concurrent jobs may use:
    the cores left over per job, minus the job's own (0 when the jobs fill the machine, as
    seeds in parallel on 2 cores do). They change no number, only the wall time."""
    return max(0, (cpus or available_cpus()) // max(1, jobs) - 1)


def thread_env(threads: int) -> dict[str, str]:
    """The thread-pool variables of a worker that may use ``threads`` threads."""
    return {name: str(threads) for name in THREAD_ENV}


# The parent's progress queue in a worker of a pool made with one (run/progress.py).
_progress_queue: Any = None


def progress_queue() -> Any:
    """The queue this worker sends its progress to; None outside such a worker."""
    return _progress_queue


def init_worker(threads: int, progress: Any = None) -> None:
    """Set-up of every spawned worker (sweep and ``run``): thread limits, the parent's
    progress queue, and on Linux die with the parent. A worker that outlived a killed driver
    would keep writing its run folder while a rerun works on it too."""
    import signal

    # Ctrl-C reaches every process of the terminal's group: the parent alone handles it (one
    # line, exit 130) and kills its workers (kill_children), which would otherwise each print
    # a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _progress_queue
    _progress_queue = progress
    os.environ.update(thread_env(threads))
    import torch

    torch.set_num_threads(threads)
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before the call took effect
            os._exit(1)


@contextlib.contextmanager
def worker_env(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables while the pool spawns its workers (which inherit them)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def worker_threads(threads: int) -> Iterator[None]:
    """The thread variables in this process's environment for as long as workers may be
    spawned (pools spawn them on demand, and replace dead ones). A spawned child re-imports
    the parent's main module (the CLI imports torch) before :func:`init_worker` runs, so the
    limits must be in its environment from its start."""
    with worker_env(thread_env(threads)):
        yield


def process_pool(max_workers: int, threads: int, progress: Any = None) -> ProcessPoolExecutor:
    """A pool of up to ``max_workers`` spawned workers, each set up by :func:`init_worker`
    for ``threads`` threads (and ``progress``, a ``SPAWN.Queue()``, as its
    :func:`progress_queue`). Create and use it inside :func:`worker_threads`."""
    return ProcessPoolExecutor(max_workers=max_workers, mp_context=SPAWN,
                               initializer=init_worker, initargs=(threads, progress))


# One spawned helper process shared by the evaluation workers (learn/eval_workers.py) and the
# stages run aside (run/overlap.py): they are never busy at once, and one torch import costs
# seconds of a core the run needs.
_helper: ProcessPoolExecutor | None = None
_helper_threads = 0


def helper_pool(threads: int) -> ProcessPoolExecutor:
    """The shared helper (one worker with ``threads`` torch threads), started on first use;
    asked for with another thread count, it is replaced."""
    global _helper, _helper_threads
    if _helper is not None and _helper_threads != threads:
        stop_helper()
    if _helper is None:
        with worker_threads(threads):
            _helper = process_pool(1, threads)
            _helper.submit(os.getpid)  # spawn it now: the first real task does not wait for imports
        _helper_threads = threads
    return _helper


def helper_running() -> bool:
    return _helper is not None


def running_helper() -> ProcessPoolExecutor | None:
    """The helper if it is up (whatever its thread count), else None: for work that is worth
    sending only to a process already started (the report's figures, report/build.py)."""
    return _helper


def stop_helper() -> None:
    global _helper
    if _helper is not None:
        _helper.shutdown(wait=True, cancel_futures=True)
        _helper = None


def drop_helper() -> None:
    """Drop the helper after one of its processes died (its pool is broken): the next use starts
    a new one."""
    global _helper
    if _helper is not None:
        try:
            _helper.shutdown(wait=False, cancel_futures=True)
        except Exception:  # noqa: BLE001 - a broken pool may refuse a clean shutdown; it is dropped either way
            pass
        _helper = None


def kill_children() -> None:
    """SIGKILL every worker process this one spawned (after Ctrl-C: they ignore SIGINT), so that
    the pools' exit handlers do not wait for tasks that will never finish."""
    for child in multiprocessing.active_children():
        child.kill()
    for child in multiprocessing.active_children():
        child.join(timeout=5)
