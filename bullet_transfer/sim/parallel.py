"""Physics workers: BatchedWorlds stepped in other processes, so one run uses every core.

A NavBatch holds its robots in several PyBullet clients (``physics.bodies_per_client`` robots
each). With :func:`set_physics_workers` > 0, some of those clients live in spawned worker
processes instead of this one: each control step the batch sends their commands, steps its
own clients meanwhile, then collects their poses (:class:`RemoteGroup`: all the clients one
worker holds for a batch, stepped with one message each way).

Why the numbers do not change: a client holds exactly the same robots wherever it runs, and
PyBullet is deterministic per client; the sensor noise, the policy and everything else stay
in the calling process and draw from the same generators in the same order. So a run gives
bit-identical results with 0, 1 or more physics workers (tests/test_sim_workers.py),
and the worker count is a machine setting, not a config field.

A worker is ``python -c`` on this module (not multiprocessing's spawn, which would re-import
the caller's main module, torch included): numpy, pybullet and this package's ``sim`` layer. It
exits when its pipe closes (the parent ended or was killed) and on Linux also dies with its
parent. The CLI sets the count (``--sim-workers``); a library caller uses 0 until it says otherwise.
"""

from __future__ import annotations

import atexit
import itertools
import os
import pickle
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from .world import BatchedWorld

__all__ = ["PhysicsWorkerError", "RemoteClient", "RemoteGroup", "physics_workers", "place_worlds", "set_physics_workers", "shutdown"]

class PhysicsWorkerError(RuntimeError):
    """A physics worker failed (its exception text is in the message) or died."""


def _serve(conn: Any) -> None:
    """A worker's loop: build, reset, step and close world groups on request, in message order.

    Every message is bytes: an op code, then for "step" the group key and the raw float64
    commands of all its robots (reply: their raw poses, or an error), else a pickle."""
    if sys.platform.startswith("linux"):
        try:  # die with the parent even if it is SIGKILLed before closing the pipe
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:  # pragma: no cover - no libc: the closed pipe still ends the loop
            pass
    groups: dict[int, list[tuple[BatchedWorld, slice]]] = {}
    n_robots: dict[int, int] = {}
    deferred: str | None = None  # an error of a message that has no reply (reset, close)
    while True:
        try:
            _spin(conn)
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            break
        op = msg[:1]
        try:
            if op == _STEP:
                if deferred is not None:
                    raise PhysicsWorkerError(deferred)
                key = int.from_bytes(msg[1:9], "little")
                cmd = np.frombuffer(msg, dtype=np.float64, offset=9).reshape(n_robots[key], 2)
                poses = np.empty((n_robots[key], 3))
                for world, part in groups[key]:
                    world.apply_commands(cmd[part])
                    world.step()
                    poses[part] = world.poses()
                conn.send_bytes(_OK + poses.tobytes())
                continue
            args = pickle.loads(msg[1:])
            if op == _CREATE:
                key, specs = args
                worlds, start = [], 0
                try:
                    for spec in specs:
                        worlds.append((BatchedWorld(**spec), slice(start, start + int(spec["n"]))))
                        start += int(spec["n"])
                except BaseException:
                    for world, _ in worlds:
                        world.close()
                    raise
                groups[key], n_robots[key] = worlds, start
                conn.send_bytes(_OK)
            elif op == _RESET:
                key, world_index, slots, poses = args
                groups[key][world_index][0].reset(slots, poses)
            elif op == _CLOSE:
                for world, _ in groups.pop(args, []):
                    world.close()
            elif op == _EXIT:
                break
        except Exception as exc:  # sent back to the caller, which raises it
            message = f"{type(exc).__name__}: {exc}"
            if op in (_CREATE, _STEP):
                deferred = None
                conn.send_bytes(_ERROR + message.encode())
            else:
                deferred = message
    for worlds in groups.values():
        for world, _ in worlds:
            world.close()


_CREATE, _STEP, _RESET, _CLOSE, _EXIT = b"c", b"s", b"r", b"x", b"q"
_OK, _ERROR = b"k", b"e"

# Waking a process blocked on a pipe costs ~100-400 us on a VM, as much as stepping a whole
# client; both ends therefore poll for up to SPIN_SECONDS first (a control step's reply comes
# within ~2 ms), and only then block, so an idle worker still sleeps.
SPIN_SECONDS = 0.005


def _spin(conn: Any) -> None:
    deadline = time.perf_counter() + SPIN_SECONDS
    while not conn.poll(0) and time.perf_counter() < deadline:
        pass


@dataclass
class _Worker:
    process: Any
    conn: Any


_workers: list[_Worker] = []
_wanted = 0
_ids = itertools.count()


def set_physics_workers(n: int) -> None:
    """Use ``n`` physics worker processes for batches made from now on (0: all physics in this
    process). Workers start on first use and are reused by every later batch; batches made
    before keep theirs. :func:`shutdown` stops them."""
    global _wanted
    if int(n) < 0:
        raise ValueError(f"physics workers must be >= 0, got {n}")
    _wanted = int(n)


def physics_workers() -> int:
    """The number of physics workers batches use now."""
    return _wanted


def place_worlds(n_worlds: int) -> list[int | None]:
    """Where each of a batch's ``n_worlds`` clients runs: None = this process, k = worker k.

    The clients are shared out evenly, this process taking the larger share: it also runs the
    policy, the sensors and the observation window, but a worker pays for the messages. On the
    2-core VM, 2 + 2 clients of 64 holonomic robots step in 2.1-2.3 ms, 1 + 3 in 3.1 ms, all 4
    here in 3.5 ms (measured with benchmarks/iteration.py's physics-worker rows).

    They are dealt in turn (here, worker 0, ..., here, ...) because a batch lists its clients
    grouped by drive and body, whose costs differ: the mixed grid's 6 clients, 3 holonomic then
    3 differential, took 1.71-1.94 s an iteration with the last 3 in the worker and 1.51-1.55 s
    dealt in turn (the paper grid's 4 alike clients: 0.54-0.62 s and 0.49-0.60 s)."""
    workers = min(_wanted, n_worlds - 1)
    if workers <= 0:
        return [None] * n_worlds
    return [None if i % (workers + 1) == 0 else i % (workers + 1) - 1 for i in range(n_worlds)]


# PyBullet's C module prints its build time on stderr when imported (before any bullet_transfer
# import, which imports it): the worker imports it with fd 2 on /dev/null, as the CLI does.
_WORKER_CODE = ("import os, signal\n"
                "signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; this dies with it\n"
                "null, saved = os.open(os.devnull, os.O_WRONLY), os.dup(2)\n"
                "os.dup2(null, 2)\n"
                "import pybullet\n"
                "os.dup2(saved, 2); os.close(null); os.close(saved)\n"
                "from bullet_transfer.sim.parallel import _main\n"
                "_main()\n")


class _Process:
    """A physics worker's process: ``python -c`` on this module, its end of a socket pair as a
    multiprocessing Connection. Not multiprocessing's spawn: that re-imports the parent's main
    module in the child (the CLI's, which imports torch: ~1 s and ~200 MB per worker)."""

    def __init__(self, name: str):
        self.name = name
        parent, child = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "PYTHONPATH": os.pathsep.join([package_root, *filter(None, [os.environ.get("PYTHONPATH")])])}
        try:
            self._popen = subprocess.Popen(
                [sys.executable, "-c", _WORKER_CODE, str(child.fileno())],
                pass_fds=[child.fileno()], env=env, stdin=subprocess.DEVNULL)
        finally:
            child.close()
        self.conn = Connection(parent.detach())
        self.pid = self._popen.pid

    def is_alive(self) -> bool:
        return self._popen.poll() is None

    @property
    def exitcode(self) -> int | None:
        return self._popen.poll()

    def join(self, timeout: float | None = None) -> None:
        try:
            self._popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pass

    def kill(self) -> None:
        self._popen.kill()


def _main() -> None:
    """Entry point of a physics worker process (see _Process)."""
    _serve(Connection(int(sys.argv[1])))


def _worker(k: int) -> _Worker:
    while len(_workers) <= k:
        process = _Process(f"physics-{len(_workers)}")
        _workers.append(_Worker(process, process.conn))
    return _workers[k]


class RemoteGroup:
    """Clients (BatchedWorld arguments ``specs``) in physics worker ``k``, stepped together as
    one batch of robots: the concatenation of the clients' robots, in order. ``submit`` sends
    a step's commands and returns at once; ``collect`` waits for the poses. ``reset`` one
    client, ``close`` all, as on BatchedWorld."""

    def __init__(self, k: int, specs: list[dict[str, Any]]):
        self.n = sum(int(spec["n"]) for spec in specs)
        self._worker = _worker(k)
        self._key = next(_ids)
        self._header = _STEP + self._key.to_bytes(8, "little")
        self._closed = False
        self._send(_CREATE, (self._key, specs))
        self._reply()

    def _send(self, op: bytes, args: Any) -> None:
        self._send_bytes(op + pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL))

    def _send_bytes(self, msg: bytes) -> None:
        try:
            self._worker.conn.send_bytes(msg)
        except (BrokenPipeError, OSError) as exc:
            raise PhysicsWorkerError(f"physics worker {self._worker.process.name} is gone ({exc})") from None

    def _reply(self) -> bytes:
        try:
            _spin(self._worker.conn)
            msg = self._worker.conn.recv_bytes()
        except (EOFError, OSError):
            code = self._worker.process.exitcode
            raise PhysicsWorkerError(f"physics worker {self._worker.process.name} died (exit code {code})") from None
        if msg[:1] == _ERROR:
            raise PhysicsWorkerError(msg[1:].decode())
        return msg[1:]

    def reset(self, world_index: int, slots, poses) -> None:
        self._send(_RESET, (self._key, world_index, np.asarray(slots), np.asarray(poses)))

    def client(self, world_index: int) -> "RemoteClient":
        return RemoteClient(self, world_index)

    def submit(self, cmd: np.ndarray) -> None:
        self._send_bytes(self._header + np.ascontiguousarray(cmd, dtype=np.float64).tobytes())

    def collect(self) -> np.ndarray:
        return np.frombuffer(self._reply(), dtype=np.float64).reshape(self.n, 3)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._worker.process.is_alive():
            try:
                self._send(_CLOSE, self._key)
            except PhysicsWorkerError:
                pass


@dataclass(frozen=True)
class RemoteClient:
    """One client of a RemoteGroup, for a batch's per-client resets."""

    group: RemoteGroup
    index: int

    def reset(self, slots, poses) -> None:
        self.group.reset(self.index, slots, poses)


def shutdown(keep: int = 0) -> None:
    """Stop the workers beyond the first ``keep`` (their worlds are gone with them)."""
    while len(_workers) > keep:
        w = _workers.pop()
        try:
            w.conn.send_bytes(_EXIT)
        except (BrokenPipeError, OSError):
            pass
        w.conn.close()
        w.process.join(timeout=5)
        if w.process.is_alive():  # pragma: no cover - a worker stuck in PyBullet
            w.process.kill()


atexit.register(shutdown)
