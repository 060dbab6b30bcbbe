"""Test-session set-up shared by every test file."""

import os
from pathlib import Path

import pytest
from filelock import FileLock

from bullet_transfer.report.figure_cache import ENV as FIGURE_CACHE_ENV

# The CLI gives each command simulation workers on the cores beyond its own (physics workers,
# an evaluation worker, stages aside: sim/parallel.py, learn/eval_workers.py, run/overlap.py).
# pytest-xdist already fills the cores with test workers, so commands run by the tests keep
# everything in-process; tests/test_sim_workers.py turns the workers on explicitly (they
# change no number, only the wall time).
os.environ.setdefault("BULLET_TRANSFER_SIM_WORKERS", "0")


@pytest.fixture(scope="session", autouse=True)
def shared_figure_cache(request, tmp_path_factory) -> None:
    """One figure cache (report/figure_cache.py) for the whole session, both xdist workers and
    the commands they start: the many smoke runs share most of their figures, which are then
    drawn once (tests/test_report.py checks the drawing itself with the cache off). A cache entry
    is only ever a figure drawn from the same inputs by the same drawing code."""
    base = tmp_path_factory.getbasetemp()
    under_xdist = hasattr(request.config, "workerinput")  # each worker's basetemp is a subfolder of one
    folder = (base.parent if under_xdist else base) / "figure-cache"
    os.environ.setdefault(FIGURE_CACHE_ENV, str(folder))  # a session's temp folder: nothing to undo


# The smoke config with 8 evaluation episodes per cell: the finished run that several modules
# read (crash safety's uninterrupted reference, the locks' and limits' folder, robustness).
SHARED_SMOKE_ARGS = ("run", "smoke", "--quiet", "--set", "evaluation.episodes_per_cell=8")


@pytest.fixture(scope="session")
def shared_smoke_run(request, tmp_path_factory) -> Path:
    """``bullet-transfer run`` of SHARED_SMOKE_ARGS, made once per test session: the first xdist
    worker to take the file lock runs it (in process), the others wait and reuse it (a failed
    attempt is resumed by the next). Read it; a test that changes files copies it first."""
    from bullet_transfer.cli import main

    base = tmp_path_factory.getbasetemp()
    root = base.parent if hasattr(request.config, "workerinput") else base
    out = root / "shared-smoke-run"
    with FileLock(str(root / "shared-smoke-run.lock")):
        if not (out / "index.html").is_file():
            assert main([*SHARED_SMOKE_ARGS, "--out", str(out)]) == 0
    return out
