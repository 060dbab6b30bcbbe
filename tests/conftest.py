"""Test-session set-up shared by every test file."""

import os

import pytest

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
