"""Our own thin PyBullet client: ``BulletClient(DIRECT)`` without PyBullet's stray output."""

from __future__ import annotations

import os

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
