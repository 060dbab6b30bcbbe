"""Worker processes shared by `run`, `sweep` and the evaluation workers: how many cores, how many torch threads
per worker, and the process pools whose workers all get the same set-up.

Do not import torch, numpy or the simulator at module level here: a spawned worker (and the
fork server) imports this module before the thread limits are in place.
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

# pybullet and torch do not survive the fork of a process that has used them, so no worker is a
# fork of the process that asks for it. On Linux workers come from multiprocessing's fork server:
# a process started (spawned) once per parent, which imports PRELOAD and nothing else runs
# there, then forks each worker. A worker is ready in milliseconds instead of the seconds a
# spawned one spends importing torch again (tens of workers in the tests; benchmarks/RESULTS.md,
# "Test suite"). Elsewhere every worker is spawned. Not pybullet: it prints its build time on
# stderr when imported (the CLI's own import silences it, which a worker repeats), and costs
# milliseconds. Not torch._dynamo either: torch.optim's optimizers import it (1.3-1.4 s), and
# preloading it made the default run 1.06 x slower (its first worker, the physics worker, waits
# for the whole preload and never trains); the project's optimizer, learn/adam.py, never imports
# it (benchmarks/RESULTS.md, "Test suite").
PRELOAD = ["__main__", "numpy", "torch", "gymnasium", "matplotlib.figure"]
if sys.platform.startswith("linux"):
    WORKERS = multiprocessing.get_context("forkserver")
    WORKERS.set_forkserver_preload(PRELOAD)
else:
    WORKERS = multiprocessing.get_context("spawn")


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


# The parent's progress queue in a worker of a pool made with one (run/progress.py), and the
# shared integer of a pool made with one (``process_pool(..., value=)``).
_progress_queue: Any = None
_pool_value: Any = None


def progress_queue() -> Any:
    """The queue this worker sends its progress to; None outside such a worker."""
    return _progress_queue


def pool_value() -> int | None:
    """The integer this worker's pool creator shares with it, as the creator has set it now;
    None outside a pool made with one."""
    return None if _pool_value is None else int(_pool_value.value)


def init_worker(threads: int, progress: Any, environ: dict[str, str], owner: int, value: Any = None) -> None:
    """Set-up of every worker (sweep and ``run``): the environment of the pool's creator
    (``environ``: a fork server's worker would otherwise have the server's, from its start),
    thread limits, the parent's progress queue, and on Linux die with ``owner``, the process
    that made the pool. A worker that outlived a killed driver would keep writing its run
    folder while a rerun works on it too."""
    import signal

    os.environ.clear()
    os.environ.update(environ)

    # Ctrl-C reaches every process of the terminal's group: the parent alone handles it (one
    # line, exit 130) and kills its workers (kill_children), which would otherwise each print
    # a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _progress_queue, _pool_value
    _progress_queue, _pool_value = progress, value
    os.environ.update(thread_env(threads))
    import torch

    torch.set_num_threads(threads)
    if hasattr(os, "pidfd_open"):  # Linux
        _die_with(owner)


def _die_with(owner: int) -> None:
    """SIGKILL this process as soon as ``owner`` exits, however it exits. Not PR_SET_PDEATHSIG: a
    fork server's worker has the server as its parent, and the server waits for its workers
    (each holds its "alive" pipe) before it exits, so neither would ever go."""
    import select
    import signal
    import threading

    try:
        pidfd = os.pidfd_open(owner)
    except ProcessLookupError:  # the owner died before this worker was set up
        os._exit(1)

    def watch() -> None:
        select.select([pidfd], [], [])  # readable once the owner has exited
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="die-with-owner", daemon=True).start()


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


class WorkerPool(ProcessPoolExecutor):
    """A ProcessPoolExecutor whose tasks each run in the working directory their submitter had
    when submitting. A worker otherwise keeps the directory it started in, and the shared helper
    outlives any one run: a later run with relative paths from another directory would have it
    read and write the wrong folder."""

    def submit(self, fn, /, *args, **kwargs):  # map() submits through here too
        try:
            here: str | None = os.getcwd()
        except FileNotFoundError:  # this process's directory was removed: leave the worker's
            here = None
        return super().submit(_in_directory, here, fn, *args, **kwargs)


def _in_directory(path: str | None, fn, *args, **kwargs):
    if path is not None and path != os.getcwd():
        os.chdir(path)
    return fn(*args, **kwargs)


def process_pool(max_workers: int, threads: int, progress: Any = None, value: Any = None) -> WorkerPool:
    """A pool of up to ``max_workers`` workers, each set up by :func:`init_worker` for
    ``threads`` threads (and ``progress``, a ``WORKERS.Queue()``, as its
    :func:`progress_queue`; ``value``, a ``WORKERS.Value("i")``, as its :func:`pool_value`),
    with this process's environment as it is now. Create and use it inside :func:`worker_threads`."""
    if WORKERS.get_start_method() == "forkserver":
        _start_fork_server()
    return WorkerPool(max_workers=max_workers, mp_context=WORKERS, initializer=init_worker,
                      initargs=(threads, progress, dict(os.environ), os.getpid(), value))


def _start_fork_server() -> None:
    """Start the fork server (once; then a no-op) with SIGINT ignored, which it inherits: it
    spends seconds importing PRELOAD before it ignores SIGINT itself, and a Ctrl-C then would
    print its traceback. SIGINT is blocked here meanwhile, so one that comes is delivered after,
    not lost (Linux keeps a blocked signal pending even while it is ignored)."""
    import signal
    import threading
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():  # signal.signal's rule
        forkserver.ensure_running()
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


# One spawned helper process shared by the evaluation workers (learn/eval_workers.py) and the
# stages run aside (run/overlap.py): they are never busy at once, and one torch import costs
# seconds of a core the run needs.
_helper: WorkerPool | None = None
_helper_threads = 0


def helper_pool(threads: int) -> WorkerPool:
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


def running_helper() -> WorkerPool | None:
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
    _kill_fork_server()
    for child in multiprocessing.active_children():
        child.join(timeout=5)


def _kill_fork_server() -> None:
    """SIGKILL the fork server: a worker asked for while it was still importing PRELOAD is not
    among the active children yet, and would otherwise be forked after this process is gone,
    fail to open the pool's semaphores and print a traceback."""
    import signal
    from multiprocessing import forkserver

    pid = getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)
    if pid is not None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
