"""Two stages of a run at once: one aside in a second process, one here.

After pretraining, a seed's stages do not all need each other: the estimator reads only the
checkpoint, as do the paper's transfer and then the evaluation, while identification needs
both. ``Stage.after`` (pipeline/stages.py) says what each reads. :func:`run_overlapped` runs
the stages in order, except that when two are ready and a core is free it sends the first to
:class:`AsideLane`, a spawned worker that runs it exactly as this process would (each stage
seeds itself and reads only files), and goes on with the next here. Meanwhile this process
keeps its batches to itself (no simulation workers), so the two lanes use the two cores.

Only this process writes ``run.json``: the worker returns (name, seconds, finished at) and
the stage is recorded here when it ends. A failure aside is raised here once the stage
running here is done; a SIGKILL of this process takes the worker with it (init_worker).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Any

from tqdm import tqdm

from bullet_transfer.core.processes import helper_pool
from bullet_transfer.learn import eval_workers
from bullet_transfer.pipeline.stages import Stage
from bullet_transfer.sim import parallel

__all__ = ["AsideLane", "can_overlap", "run_overlapped"]

MarkDone = Callable[[str, float, str], None]


class AsideLane:
    """The shared helper process (core/processes.helper_pool) for stages run aside.
    ``task_of(stage)`` gives the picklable call (function, *args) that runs the stage there and
    returns [(name, seconds, finished at)]."""

    def __init__(self, task_of: Callable[[Stage], tuple], threads: int):
        self._task_of, self._threads = task_of, threads

    def start(self) -> None:
        """Spawn the helper now: it imports torch while the stages before it run."""
        helper_pool(self._threads)

    def submit(self, stage: Stage) -> Future:
        fn, *args = self._task_of(stage)
        return helper_pool(self._threads).submit(fn, *args)


def _needs(stage: Stage, before: Sequence[str], pending: set[str]) -> list[str]:
    """The stages still to run that ``stage`` reads (``after``; None: every earlier one)."""
    return [n for n in (before if stage.after is None else stage.after) if n in pending]


def can_overlap(stages: Sequence[Stage]) -> bool:
    """Do two per-seed stages of ``stages`` exist that neither reads, even indirectly?"""
    order = [st.name for st in stages]
    reads: dict[str, set[str]] = {}
    for k, st in enumerate(stages):
        direct = set(order[:k] if st.after is None else st.after)
        reads[st.name] = direct.union(*(reads.get(n, set()) for n in direct))
    apart = [st.name for st in stages if st.seed is not None and st.after]
    return any(b not in reads[a] and a not in reads[b] for i, a in enumerate(apart) for b in apart[i + 1:])


def run_overlapped(stages: list[Stage], mark_done: MarkDone, bar: tqdm, aside: AsideLane | None = None) -> None:
    """Run ``stages`` (each after the ones it reads); with ``aside``, two at a time when they can."""
    order = [st.name for st in stages]
    waiting = list(stages)
    unfinished = set(order)
    running: tuple[Stage, Future] | None = None
    alone = (parallel.physics_workers(), eval_workers.eval_workers())

    def finish(name: str, seconds: float, at: str) -> None:
        mark_done(name, seconds, at)
        unfinished.discard(name)
        bar.update(1)

    def collect(wait: bool) -> None:
        nonlocal running
        if running is None or not (wait or running[1].done()):
            return
        stage, future = running
        running = None
        parallel.set_physics_workers(alone[0])  # this process has both cores again
        eval_workers.set_eval_workers(alone[1])
        for name, seconds, at in future.result():
            finish(name, seconds, at)

    try:
        if aside is not None:
            aside.start()
        while waiting or running:
            collect(wait=False)
            ready = [st for st in waiting if not _needs(st, order[:order.index(st.name)], unfinished)]
            if aside is not None and running is None and len(ready) >= 2 and ready[0].after and ready[0].seed is not None:
                stage = ready.pop(0)
                waiting.remove(stage)
                parallel.set_physics_workers(0)
                eval_workers.set_eval_workers(0)
                running = (stage, aside.submit(stage))
            if ready:
                stage = ready[0]
                waiting.remove(stage)
                aside_name = f" + {running[0].name} aside" if running else ""
                bar.set_description(f"run [{stage.name}{aside_name}]")
                t0 = time.perf_counter()
                stage.action()
                # The report is rebuilt every time (cheap; unchanged figures are not
                # redrawn); its wall time is kept from the last real build.
                finish(stage.name, round(time.perf_counter() - t0, 2), time.strftime("%Y-%m-%dT%H:%M:%S"))
            elif running is not None:
                bar.set_description(f"run [{running[0].name}]")
                collect(wait=True)
            else:  # pragma: no cover - a stage list whose 'after' names a later stage
                raise RuntimeError(f"stages {[st.name for st in waiting]} wait for stages that never run")
    finally:
        if running is not None:  # this process failed: let the stage aside end first
            running[1].cancel() or running[1].exception()
        parallel.set_physics_workers(alone[0])
        eval_workers.set_eval_workers(alone[1])
