"""Our own thin PyBullet client: ``BulletClient(DIRECT)`` without PyBullet's stray output."""

from __future__ import annotations

import contextlib
import os
import sys

import pybullet
from pybullet_utils import bullet_client


def direct_client() -> bullet_client.BulletClient:
    """A ``BulletClient`` connected in DIRECT mode.

    Equivalent to ``BulletClient(pybullet.DIRECT)`` but connects without the ``options``
    argument, which makes PyBullet print a stray ``argv[0]=`` line on every connect.
    """
    c = bullet_client.BulletClient.__new__(bullet_client.BulletClient)
    c._shapes = {}
    c._pid = os.getpid()
    c._client = -1
    c._client = pybullet.connect(pybullet.DIRECT)
    if c._client < 0:
        raise RuntimeError("pybullet.connect(DIRECT) failed")
    return c


_loaded_before: set[str] = set()


def load_urdf(client: bullet_client.BulletClient, path: str, **kwargs) -> int:
    """``client.loadURDF(path, **kwargs)``, with the URDF importer's warnings (printed by
    PyBullet's C code, e.g. Husky's "No inertial data for link" for 6 links) shown for the
    first load of each file in this process only: a batch of 500 robots printed them 500 times.
    A failed load still raises ``pybullet.error``."""
    if path not in _loaded_before:
        body = client.loadURDF(path, **kwargs)
        _loaded_before.add(path)
        return body
    with quiet_c_output():
        return client.loadURDF(path, **kwargs)


@contextlib.contextmanager
def quiet_c_output(keep_first_load_warnings: bool = False):
    """stdout and stderr of PyBullet's C code (and everything else) sent to /dev/null. With
    ``keep_first_load_warnings`` the URDFs loaded inside still count as never loaded, so their
    first real load shows the importer's warnings (the config loader's probe, sim/probe.py)."""
    before = set(_loaded_before)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        if keep_first_load_warnings:
            _loaded_before.intersection_update(before)
