"""The cores finished seeds leave, taken by the seed still running (run/freed_cores.py): the
allowance from the jobs left, the switch in a worker, and a training batch built anew on
physics workers mid-pretraining giving the numbers of one that never moved.
(tests/test_pipeline.py runs seeds in parallel workers with it on, against one after another.)"""

from __future__ import annotations

import hashlib
from types import SimpleNamespace

import pytest

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core import processes
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.run.freed_cores import FreedCores, physics_allowance, take_freed_cores
from bullet_transfer.sim import parallel


@pytest.fixture
def physics():
    yield parallel.set_physics_workers
    parallel.set_physics_workers(0)
    parallel.shutdown()


def test_the_allowance_is_the_cores_left_per_unfinished_job():
    assert physics_allowance(3, True, cpus=2) == 0  # seeds fill both cores
    assert physics_allowance(2, True, cpus=2) == 0
    assert physics_allowance(1, True, cpus=2) == 1  # the last seed: the other core
    assert physics_allowance(0, True, cpus=2) == 1
    assert physics_allowance(2, True, cpus=8) == 3
    assert physics_allowance(1, False, cpus=2) == 0  # --sim-workers 0, or a short budget


def test_a_worker_takes_only_more_physics_workers_than_it_has(physics, monkeypatch):
    monkeypatch.setattr(processes, "_pool_value", None)
    assert take_freed_cores() is False and parallel.physics_workers() == 0  # not a pool's worker
    shared = SimpleNamespace(value=0)
    monkeypatch.setattr(processes, "_pool_value", shared)
    assert take_freed_cores() is False and parallel.physics_workers() == 0
    shared.value = 1
    assert take_freed_cores() is True and parallel.physics_workers() == 1
    assert take_freed_cores() is False  # already there
    shared.value = 0
    assert take_freed_cores() is False and parallel.physics_workers() == 1  # never fewer


def _digest(trainer: Trainer, rows: list[dict]) -> str:
    params = b"".join(p.detach().numpy().tobytes() for p in trainer.model.parameters())
    clean = [{k: v for k, v in r.items() if "seconds" not in k} for r in rows]
    return hashlib.sha256(params + repr(clean).encode()).hexdigest()


def test_a_batch_moved_onto_a_physics_worker_mid_pretraining_changes_no_number(physics, monkeypatch):
    # 4 worlds a batch, so that a physics worker takes 2 of them
    cfg = with_overrides(load_config("smoke"), {"physics.bodies_per_client": 16})

    def pretrain(switch_after: int | None) -> str:
        trainer = Trainer(cfg, 0, seed_everything(0, 1))
        rows = []
        try:
            for k in range(4):
                rows.append(trainer.iterate())
                if k == switch_after:
                    monkeypatch.setattr(processes, "_pool_value", SimpleNamespace(value=1))
                    assert FreedCores()(rows[-1], trainer) is False  # never asks to stop
                    assert parallel.physics_workers() == 1
                    assert any(place is not None for place in parallel.place_worlds(len(trainer.grid.batch.worlds)))
                    assert trainer.grid.batch._remote_parts  # the new batch's worlds are in the worker
            return _digest(trainer, rows)
        finally:
            trainer.close()

    here = pretrain(None)
    assert pretrain(switch_after=1) == here
