"""Fault injection for the sweep tests: a sweep task whose runs fail on purpose.

``run_sweep(..., task=failing_task(once=(1,)))`` runs the production task
(:func:`bullet_transfer.run.sweep.attempt`) around :class:`FailingRun` instead of ``run_one``,
so a failure goes through the same path as a real one: raised inside the worker, turned into
a failed result there, reported and retried by the driver. A spawned local worker unpickles
the task by module name; multiprocessing's spawn hands it the parent's ``sys.path``, which
under pytest holds tests/, so it imports this module as the test did.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from bullet_transfer.run import sweep

FAILED_ONCE = ".sweep_fail_injected"  # in a run folder: its injected first failure happened


@dataclass(frozen=True)
class FailingRun:
    """``run_one``, except that a seed in ``once`` raises on its first attempt only (a marker
    file in its run folder remembers that it failed), one in ``always`` raises on every
    attempt and one in ``crash`` kills its worker process (no Python exception) on every
    attempt."""

    once: tuple[int, ...] = ()
    always: tuple[int, ...] = ()
    crash: tuple[int, ...] = ()

    def __call__(self, config_dict: dict, source: str, seed: int, out: str, phase: str = "all") -> dict[str, Any]:
        run_dir = Path(out)
        marker = run_dir / FAILED_ONCE
        if seed in self.always or seed in self.crash or (seed in self.once and not marker.exists()):
            run_dir.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{os.getpid()}\n")
            if seed in self.crash:
                os._exit(3)
            raise RuntimeError(f"injected failure for seed {seed} ({self})")
        return sweep.run_one(config_dict, source, seed, out, phase)


def failing_task(**faults: tuple[int, ...]) -> functools.partial:
    """The sweep's task with :class:`FailingRun` as its run (picklable by name)."""
    return functools.partial(sweep.attempt, run=FailingRun(**faults))


def inject_failures(mp: pytest.MonkeyPatch, **faults: tuple[int, ...]) -> None:
    """Make ``bullet-transfer sweep`` (the CLI looks ``run_sweep`` up when it runs) use
    :func:`failing_task` while ``mp`` is active."""
    mp.setattr(sweep, "run_sweep", functools.partial(sweep.run_sweep, task=failing_task(**faults)))
