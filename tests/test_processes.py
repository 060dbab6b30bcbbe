"""core/processes.py's worker pools: on Linux their workers are forks of one fork server, started
once per process; each must still see what a spawned worker saw (its pool creator's environment
and thread count, not the server's from its start). Killed-parent and Ctrl-C behaviour is
tests/test_crash_safety.py's and tests/test_robustness.py's."""

from __future__ import annotations

import os
import sys

import pytest

from bullet_transfer.core import processes


def _torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def test_a_worker_has_the_environment_of_its_pool_not_of_the_server(monkeypatch):
    with processes.worker_threads(1), processes.process_pool(1, 1) as pool:
        assert pool.submit(os.getenv, "BT_PROCESSES_TEST").result() is None  # the server is up now
    monkeypatch.setenv("BT_PROCESSES_TEST", "set after the server started")
    with processes.worker_threads(2), processes.process_pool(1, 2) as pool:
        assert pool.submit(os.getenv, "BT_PROCESSES_TEST").result() == "set after the server started"
        assert pool.submit(os.getenv, "OMP_NUM_THREADS").result() == "2"
        assert pool.submit(_torch_threads).result() == 2
    monkeypatch.delenv("BT_PROCESSES_TEST")
    with processes.worker_threads(1), processes.process_pool(1, 1) as pool:
        assert pool.submit(os.getenv, "BT_PROCESSES_TEST").result() is None
        assert pool.submit(_torch_threads).result() == 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the fork server is used on Linux")
def test_workers_are_forks_of_one_server_not_children_of_this_process():
    pids = set()
    for _ in range(2):
        with processes.worker_threads(1), processes.process_pool(1, 1) as pool:
            pids.add(pool.submit(os.getppid).result())
    assert len(pids) == 1 and os.getpid() not in pids  # the same server both times
