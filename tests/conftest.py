"""Test-session set-up shared by every test file."""

import os

# The CLI gives each command physics worker processes on the cores beyond its own
# (sim/parallel.py). pytest-xdist already fills the cores with test workers, so commands run by
# the tests keep all physics in-process; tests/test_physics_workers.py turns the workers on
# explicitly (they change no number, only the wall time).
os.environ.setdefault("BULLET_TRANSFER_SIM_WORKERS", "0")
