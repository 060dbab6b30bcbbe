"""A sweep on a 2-node Ray cluster survives SIGKILL of its second node (issue #19):
``benchmarks/ray_node_kill.py`` starts both nodes on this machine, kills the second one while a
run's task runs on it, and checks that every run completes through the sweep's retry with an
aggregate summary.json identical to a local sweep's. 52-78 s on the project's 2 shared cores:
over a minute, so marked ``slow`` (skipped by the README command and CI; ``python -m pytest -q -m slow``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "ray_node_kill.py"


@pytest.mark.slow
def test_sweep_survives_losing_a_ray_node(tmp_path):
    if not os.environ.get("CI"):
        pytest.importorskip("ray")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run([sys.executable, str(BENCH), "--seeds", "0-2", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=900, env={**env, "MPLBACKEND": "Agg"})
    result = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert result and "node_killed=True" in result[0] and "runs_ok=3/3" in result[0], proc.stdout[-3000:]
    assert "identical=True" in result[0] and "retries=0" not in result[0], result[0]
    assert "NodeDiedError" in proc.stdout  # the lost run failed as a lost node, then was retried
