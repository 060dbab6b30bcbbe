"""Evaluation workers: whole profiles of an evaluation run in another process.

An evaluation is a list of independent jobs, one per hardware profile, each with its own noise
stream (learn/evaluate.py, ``ProfileJob``). With :func:`set_eval_workers` > 0, :func:`submit`
sends some of them, with the model's weights, to a spawned worker that runs exactly the same
code, while this process runs the rest. The results are bit-identical to running every job
here: the same inputs, the same code, one torch thread in both processes.

Why profiles and not only physics: an evaluation episode spends about as long in the policy,
the sensors and the observation window as in PyBullet, and physics workers (sim/parallel.py)
share only the latter. While a worker holds jobs, this process steps its own batches without
physics workers (:func:`local_lane`), so two processes use the two cores, not three.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from typing import Any

__all__ = ["eval_workers", "executor", "local_lane", "prewarm", "set_eval_workers", "shutdown", "split", "submit"]

_wanted = 0


def set_eval_workers(n: int) -> None:
    """Use ``n`` evaluation worker processes from now on (0: every job here; a started worker
    stays, idle, until :func:`shutdown`). At most one is used: an evaluation has few profiles."""
    global _wanted
    if int(n) < 0:
        raise ValueError(f"evaluation workers must be >= 0, got {n}")
    _wanted = int(n)


def eval_workers() -> int:
    return _wanted


# Starting the worker costs ~2-3 s of imports: an evaluation smaller than this many env steps
# (~1-2 s of work) does not start it, but uses it when it is up (a run starts it early).
SPAWN_MIN_ENV_STEPS = 100_000


def split(n_jobs: int, env_steps: int = SPAWN_MIN_ENV_STEPS) -> list[int]:
    """The jobs a worker takes: every second one from the second (this process keeps the larger
    half, as it also waits for the reply); none when there is one job, or when the evaluation
    is too small to be worth starting the worker."""
    from bullet_transfer.core.processes import helper_running

    if _wanted <= 0 or n_jobs < 2 or (env_steps < SPAWN_MIN_ENV_STEPS and not helper_running()):
        return []
    return list(range(1, n_jobs, 2))


def executor() -> Any:
    """The helper process (core/processes.py) at this process's torch thread count; also runs
    pretraining's lagged rollouts (learn/lagged.py)."""
    import torch

    from bullet_transfer.core.processes import helper_pool

    return helper_pool(torch.get_num_threads())  # the worker's thread count: results depend on it


def prewarm() -> None:
    """Start the worker now (importing torch takes seconds), so the first evaluation does not wait."""
    if _wanted > 0:
        executor()


def submit(run: Callable[..., list], model: Any, cfg: Any, jobs: Sequence[Any]) -> tuple[list[int], Future | None]:
    """Send the jobs :func:`split` picks to the worker, which calls ``run(cfg, model.spec,
    weights, jobs)`` (a module-level function); returns their indices and the future of the
    results (None: none sent)."""
    steps = sum(len(job.tasks) * job.episodes * cfg.tasks[job.tasks[0]].episode_length for job in jobs if job.tasks)
    picked = split(len(jobs), steps)
    if not picked:
        return [], None
    state = {k: v.detach().numpy() for k, v in model.state_dict().items()}
    return picked, executor().submit(run, cfg, model.spec, state, [jobs[i] for i in picked])


@contextlib.contextmanager
def local_lane(active: bool) -> Iterator[None]:
    """While ``active`` (a worker holds jobs), batches made here keep their physics here."""
    if not active:
        yield
        return
    from bullet_transfer.sim import parallel

    before = parallel.physics_workers()
    parallel.set_physics_workers(0)
    try:
        yield
    finally:
        parallel.set_physics_workers(before)


def shutdown() -> None:
    from bullet_transfer.core.processes import stop_helper

    stop_helper()


