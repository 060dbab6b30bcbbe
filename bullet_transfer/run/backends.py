"""Where a sweep's tasks run: a local pool of spawned processes, or Ray.

A backend runs ``task(*args)`` for the sweep driver (run/sweep.py) and hands back its result
dict; a task that could not finish (its worker died, its result did not come back) comes back
as ``{"ok": False, "error": ...}``. The interface, used by the driver only::

    with backend:                          # workers / Ray connection up, then torn down
        handle = backend.submit(args)      # while fewer than backend.capacity are in flight
        finished = backend.wait(handles)   # blocks until at least one is done
        result = backend.result(handle)    # once per finished handle

``task`` is whatever the driver passes (the sweep's attempt at one run phase, or a test's
wrapper of it); it must pickle by name: a top-level function, or an instance of a top-level
class, in a module the workers can import. Retries are the driver's, never the backend's, so
both backends behave the same.

Do not import torch, numpy or the simulator at module level here: a spawned worker imports
this module before its initializer limits the thread pools.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from bullet_transfer.core.processes import process_pool, thread_env, threads_per_worker, worker_threads

BACKENDS = ("local", "ray")
RAY_HINT = "the ray backend needs Ray: pip install 'bullet-transfer[ray]'"

Task = Callable[..., dict[str, Any]]


class RayNotInstalled(ImportError):
    """``--backend ray`` without Ray installed (the CLI turns it into exit status 2)."""


class LocalBackend:
    """``workers`` spawned worker processes, one single-worker process pool each: a worker
    that dies (killed, out of memory, segfault) breaks only its own pool, so only its own
    run fails that attempt; a fresh process takes its slot. Processes are reused from run to
    run. Each worker gets ``threads`` torch threads."""

    name = "local"

    def __init__(self, workers: int, threads: int, task: Task):
        self.workers, self.threads, self.task = workers, threads, task
        self.capacity = workers
        self._slots: list[Any] = [None] * workers
        self._slot_of: dict[Any, int] = {}  # future -> slot

    def __enter__(self) -> "LocalBackend":
        self._env = worker_threads(self.threads)
        self._env.__enter__()
        return self

    def _pool(self, i: int) -> Any:
        if self._slots[i] is None:
            self._slots[i] = process_pool(1, self.threads)
        return self._slots[i]

    def submit(self, args: tuple) -> Any:
        i = next(i for i in range(self.workers) if i not in self._slot_of.values())
        fut = self._pool(i).submit(self.task, *args)
        self._slot_of[fut] = i
        return fut

    def wait(self, handles: list) -> list:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        from concurrent.futures.process import BrokenProcessPool

        i = self._slot_of.pop(handle)
        try:
            return handle.result()
        except BrokenProcessPool:
            self._slots[i].shutdown(wait=False, cancel_futures=True)
            self._slots[i] = None
            return {"ok": False, "error": "worker process died (killed, out of memory or crashed)"}
        except Exception as exc:  # e.g. the result could not be unpickled
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    def __exit__(self, *exc: Any) -> None:
        try:
            for pool in self._slots:
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
        finally:
            self._env.__exit__(*exc)


def import_ray():
    try:
        import ray
    except ImportError:
        raise RayNotInstalled(RAY_HINT) from None
    return ray


def run_task(task: Task, *args: Any) -> dict[str, Any]:
    """What a Ray worker runs: ``task(*args)``. Ray makes remote functions of plain functions
    only; through this one the task can be any picklable callable."""
    return task(*args)


class RayBackend:
    """Each run phase a Ray task with ``num_cpus=cpus_per_run`` (and as many torch threads);
    Ray's own retries are off. Connects to ``address``, or starts a private local Ray with
    ``workers`` CPUs (shut down again at the end); a Ray this process already initialised is
    used and left open."""

    name = "ray"

    def __init__(self, workers: int, cpus_per_run: int, address: str | None, task: Task):
        self.ray = import_ray()
        self.workers, self.cpus_per_run, self.address, self.task = workers, cpus_per_run, address, task
        self.threads = min(64, cpus_per_run)
        self.capacity = 1 << 30  # everything is submitted; Ray schedules by num_cpus
        self._started = False

    def __enter__(self) -> "RayBackend":
        ray = self.ray
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
            self._started = True
        self._remote = ray.remote(run_task).options(num_cpus=self.cpus_per_run, max_retries=0,
                                                    runtime_env={"env_vars": thread_env(self.cpus_per_run)})
        return self

    def submit(self, args: tuple) -> Any:
        return self._remote.remote(self.task, *args)

    def wait(self, handles: list) -> list:
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return self.ray.get(handle)
        except Exception as exc:  # worker crashed, node lost, ...
            return {"ok": False, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}

    def __exit__(self, *exc: Any) -> None:
        if self._started:
            self.ray.shutdown()


def make_backend(name: str, workers: int, cpus: int, runs: int, wanted_threads: int, cpus_per_run: int,
                 address: str | None, task: Task) -> LocalBackend | RayBackend:
    """The backend ``name`` for ``runs`` runs. ``local``: ``min(workers, runs)`` processes
    sharing out ``cpus``, each with the config's ``wanted_threads`` torch threads or fewer;
    ``ray``: ``address`` (default ``$RAY_ADDRESS``) or a local Ray with ``workers`` CPUs
    (RayNotInstalled before anything is written). Its ``threads`` attribute is each run's
    torch thread count."""
    if name == "local":
        return LocalBackend(min(workers, runs), threads_per_worker(workers, cpus, wanted_threads), task)
    address = address if address is not None else (os.environ.get("RAY_ADDRESS") or None)
    return RayBackend(workers, cpus_per_run, address, task)
