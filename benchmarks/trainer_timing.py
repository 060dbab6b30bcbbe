"""What the Trainer-iteration benchmarks share (update_threads.py, policy_lag.py, update_ops.py).

Their arguments (``--config``, ``--rounds``, ``--iterations``), the CLI's workers on 2 cores (one
physics worker and the evaluation worker, started before the first Trainer), and the timing: a
few warm-up iterations, then ``n`` timed ones.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.sim import parallel

WARM_UP = 3  # iterations before timing: worlds built, workers' batches made, the lag's helper started


def iteration_arguments(doc: str, rounds: int, iterations: int) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--rounds", type=int, default=rounds)
    ap.add_argument("--iterations", type=int, default=iterations)
    return ap.parse_args()


@contextlib.contextmanager
def cli_workers() -> Iterator[None]:
    parallel.set_physics_workers(1)
    eval_workers.set_eval_workers(1)
    eval_workers.prewarm()
    try:
        yield
    finally:
        eval_workers.shutdown()
        parallel.shutdown()


def timed_iterations(trainer: Trainer, n: int, timing_starts: Callable[[], None] = lambda: None
                     ) -> tuple[float, float, list[dict[str, Any]]]:
    """Wall and CPU seconds (this process, its threads included) per iteration, and the rows."""
    for _ in range(WARM_UP):
        trainer.iterate()
    timing_starts()
    t0, c0 = time.perf_counter(), time.process_time()
    rows = [trainer.iterate() for _ in range(n)]
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n, rows


def mean(rows: list[dict[str, Any]], key: str) -> float:
    return sum(row[key] for row in rows) / len(rows)
