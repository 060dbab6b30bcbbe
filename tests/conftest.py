"""Test-session set-up shared by every test file."""

import os

# The CLI gives each command simulation workers on the cores beyond its own (physics workers,
# an evaluation worker, stages aside: sim/parallel.py, learn/eval_workers.py, run/overlap.py).
# pytest-xdist already fills the cores with test workers, so commands run by the tests keep
# everything in-process; tests/test_sim_workers.py turns the workers on explicitly (they
# change no number, only the wall time).
os.environ.setdefault("BULLET_TRANSFER_SIM_WORKERS", "0")
