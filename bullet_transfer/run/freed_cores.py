"""The cores that finished seeds leave, taken by the seeds still running.

Seeds in parallel (``run --workers N``) each run in a worker with the physics workers their
share of the cores allows: none on 2 cores with 2 workers. When one of 3 seeds on 2 workers
is left, it ran for about half of a run's wall time on one core beside an idle one. The
parent now keeps in its pool's shared integer (core/processes.pool_value) how many physics
workers each seed may use, from the jobs not yet finished; each seed takes more when that
rises, before its next stage and, in pretraining, after each iteration. Physics workers
change no number (sim/parallel.py), and the training batch built anew at an iteration's end
gives the same episodes (learn/ppo.Trainer.renew_batch), so the numbers are those of one seed
after another.

Giving every seed its physics worker from the start instead (4 processes on 2 cores while 2
seeds run) made the seeds in parallel 17-21 % slower, which cost more than the last seed gained.
"""

from __future__ import annotations

from typing import Any

from bullet_transfer.core.processes import physics_workers_for, pool_value
from bullet_transfer.sim import parallel

__all__ = ["FreedCores", "physics_allowance", "take_freed_cores"]


def physics_allowance(jobs_left: int, enabled: bool, cpus: int | None = None) -> int:
    """Physics workers each of ``jobs_left`` unfinished jobs may use (0 when not ``enabled``:
    ``--sim-workers 0``, or stages too short to pay for a worker's start)."""
    return physics_workers_for(jobs_left, cpus) if enabled else 0


def take_freed_cores() -> bool:
    """Use the physics workers the pool's creator allows now, if more than this process uses;
    True when that changed the setting (batches made from now on use them)."""
    allowed = pool_value()
    if allowed is None or allowed <= parallel.physics_workers():
        return False
    parallel.set_physics_workers(allowed)
    return True


class FreedCores:
    """Pretraining callback in a seed worker: after an iteration in which cores were freed, the
    training batch is built anew on the physics workers now allowed (and the update's threads
    come on with them, learn/ppo.py). Not with policy lag, whose rollouts have a worker of
    their own."""

    def __call__(self, row: dict[str, Any], trainer: Any) -> bool:
        if trainer.lag is None and take_freed_cores():
            trainer.renew_batch()
        return False
