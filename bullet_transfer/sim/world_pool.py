"""Closed worlds kept for the next world of the same shape, in this process.

Connecting a DIRECT client and loading the ground and the robots' URDFs is most of what a small
world costs: a client's first allocations fault in about 30 MB of fresh memory (connect about
20 ms, the ground plane 13 ms), then 1.5-6 ms per robot. The commands of a run build and close
worlds of the same few shapes again and again (each evaluation, identification and estimator
round), so a closed world is kept here instead of disconnected, and the next world asking for the
same drive, size, physics settings and body takes it over. It is reset like a new one: a world
already gives every episode the numbers of a fresh world after a reset (robots lifted clear of
the ground, contact manifolds emptied; sim/world.py), and tests/test_sim.py checks that a
world taken from here gives the trajectories of a new one bit for bit.

Only worlds without visual shapes are kept (rendering tints the robots), only finite ones, and at
most ``MAX_WORLDS`` worlds of ``MAX_ROBOTS`` robots in all (the oldest go first): a kept client
holds 29-40 MB (measured with 16 to 256 robots), so the pool holds at most about 160 MB. Each
process has its own; a forked child never uses its parent's clients.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any

MAX_WORLDS = 4
MAX_ROBOTS = 1024

_lock = threading.Lock()
_pid = os.getpid()
_kept: OrderedDict[int, tuple[Hashable, int, Any]] = OrderedDict()  # ticket -> (key, robots, parts)
_ticket = 0


def take(key: Hashable) -> Any | None:
    """The parts of a kept world of ``key`` (the newest), removed from the pool; None if none."""
    with _lock:
        _forget_if_forked()
        for ticket in reversed(_kept):
            if _kept[ticket][0] == key:
                return _kept.pop(ticket)[2]
    return None


def free(parts: Any) -> None:
    """Disconnect a world's client (``parts[0]``)."""
    try:
        parts[0].disconnect()
    except Exception:  # pragma: no cover - already gone (interpreter shutdown)
        pass


def keep(key: Hashable, robots: int, parts: Any) -> None:
    """Keep ``parts`` (client, ground, robots) of a closed world of ``key`` with ``robots`` robots;
    a world that does not fit is freed, and so are those it pushes out."""
    global _ticket
    evicted = []
    with _lock:
        _forget_if_forked()
        if robots > MAX_ROBOTS:
            evicted.append(parts)
        else:
            _ticket += 1
            _kept[_ticket] = (key, robots, parts)
            while len(_kept) > MAX_WORLDS or sum(n for _, n, _ in _kept.values()) > MAX_ROBOTS:
                evicted.append(_kept.popitem(last=False)[1][2])
    for old in evicted:
        free(old)


def clear(disconnect=free) -> int:
    """Free every kept world (``disconnect(parts)`` each); returns how many there were."""
    with _lock:
        _forget_if_forked()
        gone = [parts for _, _, parts in _kept.values()]
        _kept.clear()
    for parts in gone:
        disconnect(parts)
    return len(gone)


def kept_robots() -> int:
    with _lock:
        _forget_if_forked()
        return sum(n for _, n, _ in _kept.values())


def _forget_if_forked() -> None:
    """In a forked child the parent's clients are not this process's: drop them unused."""
    global _pid
    if os.getpid() != _pid:
        _kept.clear()
        _pid = os.getpid()
