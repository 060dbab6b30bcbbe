"""N navigation episodes stepped together in PyBullet: the env the learner trains on.

Each slot is one robot with a fixed hardware profile (drive type, sensor, actuator) and a task
chosen at every reset. Robots of one body (drive type and URDF, ``hardware[i].body``) share
:class:`BatchedWorld` clients of at most ``physics.bodies_per_client`` bodies (more bodies per
client is not always faster).

Observation of a slot (float32, one layout for both drive types)::

    [x, y, cos h, sin h] for each of the last H readings (oldest first), then t / T

where x, y, h are the *observed* position and heading (for a holonomic robot h is constant
0). Reward and success always use the TRUE state: reward = -scale * true distance to the goal,
success = true distance below the task's radius at the end of the episode; optionally a
bonus for every step inside the radius (``reward_inside_bonus``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bullet_transfer.config import Config, HardwareProfile, TaskConfig, sim_body
from bullet_transfer.envs.sensors import SensorArray
from bullet_transfer.sim.parallel import RemoteClient, RemoteGroup, place_worlds
from bullet_transfer.sim.world import BatchedWorld

FRAME = 4  # x, y, cos h, sin h
# Observations are clipped here. It lies beyond every reading a config can make near the start and
# the goals (bias <= 100, goal <= 50, noise std <= 10 by the schema: 210 at 6 std), so the clip
# never hides where a robot is (at 100 a bias of 100 read as the clip at the start).
POSITION_LIMIT = 1000.0


def observation_size(window: int) -> int:
    return FRAME * window + 1


def shift_positions(obs, offset, window: int):
    """Subtract a per-slot position offset (B, 2) from the x, y of every frame of ``obs``
    (B, obs_size), in place: a calibration of the readings the networks see."""
    cols = [FRAME * k + j for k in range(window) for j in (0, 1)]
    obs[:, cols] -= offset.repeat(1, window)
    return obs


class NavBatch:
    """A batch of goal-reaching episodes; all randomness (sensor noise and faults) comes from
    its own generator ``np_random``: the ``rng`` given at construction, or one made from
    ``reset(seed=...)`` as in Gymnasium. ``visual_shapes``: load the robots' visual shapes, for
    a batch that is rendered (gym_env's rgb_array, report/animation.py); simulation needs none."""

    def __init__(self, cfg: Config, profiles: Sequence[HardwareProfile],
                 tasks: Sequence[TaskConfig] | None = None, rng: np.random.Generator | None = None,
                 visual_shapes: bool = False):
        self.cfg = cfg
        self.profiles = list(profiles)
        self.tasks = list(tasks if tasks is not None else cfg.tasks)
        self.n = len(self.profiles)
        self.window = cfg.observation_window
        self.episode_length = self.tasks[0].episode_length
        self.obs_size = observation_size(self.window)
        self.np_random = rng if rng is not None else np.random.default_rng()
        self.sensors = SensorArray(self.profiles)
        self._set_actuators()

        # Group slots into worlds: one body per client, bounded size per client.
        # Some clients may run in physics workers (sim/parallel.py; same numbers either way).
        phys = cfg.physics
        chunks = []
        for drive, body in _bodies(self.profiles):
            slots = np.array([i for i, p in enumerate(self.profiles) if (p.drive, p.body) == (drive, body)],
                             dtype=np.int64)
            chunks += [(drive, body, slots[start:start + phys.bodies_per_client])
                       for start in range(0, len(slots), phys.bodies_per_client)]
        self.worlds: list[tuple[BatchedWorld | RemoteClient, np.ndarray]] = []
        self._local_parts: list[tuple[BatchedWorld, slice | np.ndarray]] = []
        self._remote_parts: list[tuple[RemoteGroup, slice | np.ndarray]] = []
        self._closed = False
        places = place_worlds(len(chunks))  # None: here; k: physics worker k
        specs = [dict(drive=drive, n=len(chunk), timestep=phys.timestep(drive), substeps=phys.substeps(drive),
                      solver_iterations=phys.solver_iterations, body=sim_body(drive, body),
                      visual_shapes=visual_shapes)
                 for drive, body, chunk in chunks]
        try:
            remote: dict[int, RemoteClient] = {}  # chunk index -> its client in a worker's group
            for k in sorted({p for p in places if p is not None}):
                mine = [i for i, p in enumerate(places) if p == k]
                group = RemoteGroup(k, [specs[i] for i in mine])
                self._remote_parts.append((group, _as_slice(np.concatenate([chunks[i][2] for i in mine]))))
                remote.update((i, group.client(j)) for j, i in enumerate(mine))
            for i, (spec, (_, _, chunk)) in enumerate(zip(specs, chunks)):
                world = remote[i] if i in remote else BatchedWorld(**spec)
                self.worlds.append((world, chunk))
                if i not in remote:
                    self._local_parts.append((world, _as_slice(chunk)))
        except BaseException:
            self.close()
            raise
        self.goal = np.zeros((self.n, 2))
        self.radius = np.zeros(self.n)
        self.task_ids = np.zeros(self.n, dtype=np.int64)
        self.t = np.zeros(self.n, dtype=np.int64)
        # The observation is kept ready in float32: each step shifts the window left by one
        # frame and writes the new (clipped) frame and t / T, instead of rebuilding it.
        self._obs = np.zeros((self.n, self.obs_size), dtype=np.float32)
        self.true_pose = np.zeros((self.n, 3))
        self.reading = np.zeros((self.n, 3))
        self.started = False  # set by the first reset(); step() before it is refused
        self._closed = False

    def _set_actuators(self) -> None:
        act = [p.actuator for p in self.profiles]
        self.speed = np.array([a.max_speed * a.gain for a in act])
        self.turn = np.array([a.max_turn_rate * a.gain for a in act])
        self.holonomic = np.array([p.drive == "holonomic" for p in self.profiles])
        # action (a0, a1) -> command: holonomic (vx, vy) = speed * a; differential
        # (v, omega) = (speed * a0, turn rate * a1)
        self.nominal_scale = np.column_stack([self.speed, np.where(self.holonomic, self.speed, self.turn)])
        self.command_scale = self.nominal_scale.copy()
        # Per-episode weakening (ActuatorConfig.speed_jitter / turn_jitter): a holonomic robot's
        # two axes share the speed draw. Only a batch with some jitter draws, so configs without
        # it keep their noise streams and numbers.
        self.jitter = np.array([[a.speed_jitter, a.speed_jitter if h else a.turn_jitter]
                                for a, h in zip(act, self.holonomic)]).reshape(-1, 2)
        self.jittered = bool(self.jitter.any())

    def set_profile(self, slot: int, profile: HardwareProfile) -> None:
        """Swap the hardware of one slot (same drive type and body: the body stays loaded)."""
        self.set_profiles([slot], [profile])

    def set_profiles(self, slots: Sequence[int], profiles: Sequence[HardwareProfile]) -> None:
        """Swap the hardware of several slots at once (checked first; nothing changes on error)."""
        slots = [int(s) for s in slots]
        for slot, profile in zip(slots, profiles, strict=True):
            if profile.drive != self.profiles[slot].drive:
                raise ValueError(f"slot {slot} holds a {self.profiles[slot].drive} robot; "
                                 f"profile {profile.name!r} is {profile.drive}")
            if profile.body != self.profiles[slot].body:
                raise ValueError(f"slot {slot} holds the body of profile {self.profiles[slot].name!r}; "
                                 f"profile {profile.name!r} has another body")
        for slot, profile in zip(slots, profiles):
            self.profiles[slot] = profile
        self.sensors.set_profiles(slots, profiles)
        self._set_actuators()

    # ------------------------------------------------------------------ episode control
    def reset(self, task_ids: Sequence[int] | np.ndarray, slots: np.ndarray | None = None, *,
              seed: int | Sequence[int] | np.random.Generator | None = None) -> np.ndarray:
        """Start episodes in ``slots`` (default all) on the given task indices; returns all obs.

        ``seed``: a new generator for this and every later draw (an int or int sequence for
        ``np.random.default_rng``, or a Generator to draw from, e.g. a Gymnasium env's
        ``np_random``); None keeps the current one."""
        slots, task_ids = self._check_reset(task_ids, slots)  # before anything changes
        if seed is not None:
            self.np_random = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        for world, chunk in self.worlds:
            mask = np.isin(chunk, slots)
            if mask.any():
                local = np.flatnonzero(mask)
                world.reset(local, np.zeros((len(local), 3)))  # every episode starts at (0, 0, 0)
        self.task_ids[slots] = task_ids
        self.goal[slots] = [self.tasks[t].goal for t in task_ids]
        self.radius[slots] = [self.tasks[t].success_radius for t in task_ids]
        self.t[slots] = 0
        self.true_pose[slots] = 0.0
        if self.jittered:  # this episode's drive, before the first reading's noise
            draw = self.np_random.random((len(slots), 2))
            draw[:, 1] = np.where(self.holonomic[slots], draw[:, 0], draw[:, 1])
            self.command_scale[slots] = self.nominal_scale[slots] * (1.0 - self.jitter[slots] * draw)
        first = self.sensors.reset(slots, self.true_pose[slots], self.np_random)
        self.reading[slots] = first
        self._obs[slots, :-1] = np.tile(_frame(first), self.window)
        self._obs[slots, -1] = 0.0
        self.started = True
        return self.observation()

    def _check_reset(self, task_ids, slots) -> tuple[np.ndarray, np.ndarray]:
        """Slots and task indices as int64 arrays, ValueError (nothing changed yet) when a
        slot or task index is out of range or not an integer."""
        slots = np.arange(self.n) if slots is None else _indices(slots, "slots")
        if slots.ndim != 1 or (len(slots) and not (0 <= slots.min() and slots.max() < self.n)):
            raise ValueError(f"slots must be a 1-D array of indices in [0, {self.n - 1}], got {_short(slots)}")
        task_ids = _indices(task_ids, "task_ids")
        try:
            task_ids = np.broadcast_to(task_ids, slots.shape)
        except ValueError:
            raise ValueError(f"task_ids of shape {task_ids.shape} do not match {len(slots)} slots") from None
        if len(task_ids) and not (0 <= task_ids.min() and task_ids.max() < len(self.tasks)):
            raise ValueError(f"task index out of range [0, {len(self.tasks) - 1}]: {_short(task_ids)}")
        return slots, task_ids

    def _check_actions(self, actions) -> np.ndarray:
        """``actions`` as a (N, 2) float64 array; ValueError before anything reaches PyBullet
        when they are not numbers, not of that shape, or not finite (NaN, inf, None). The hot
        path costs one conversion (none for a float64 array) and one isfinite over the batch."""
        if not self.started:
            raise RuntimeError("NavBatch.step() called before reset(): call reset() first")
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"actions must be numbers of shape ({self.n}, 2): {exc}") from None
        if a.shape != (self.n, 2):
            raise ValueError(f"actions must have shape ({self.n}, 2), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
            raise ValueError(f"actions must be finite numbers; NaN, inf or None in slot(s) "
                             f"{bad[:8].tolist()}{' ...' if len(bad) > 8 else ''} (the env is unchanged)")
        return a

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every slot one control step. Returns obs, reward, truncated, info; info has
        the true position and heading, the observed position, the true distance to the goal
        and success (true distance below the radius), one entry per slot."""
        a = self._check_actions(actions)
        cmd = np.minimum(np.maximum(a, -1.0), 1.0) * self.command_scale
        for world, part in self._remote_parts:  # they step while this process steps its own
            world.submit(cmd[part])
        for world, part in self._local_parts:
            world.apply_commands(cmd[part])
            world.step()
            self.true_pose[part] = world.poses()
        for world, part in self._remote_parts:
            self.true_pose[part] = world.collect()
        self.reading = self.sensors.read(self.true_pose, self.np_random)
        self.t += 1
        last = FRAME * (self.window - 1)
        self._obs[:, :last] = self._obs[:, FRAME:last + FRAME].copy()
        self._obs[:, last:last + FRAME] = _frame(self.reading)
        self._obs[:, -1] = self.t / self.episode_length
        offset = self.true_pose[:, :2] - self.goal
        distance = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])
        inside = distance < self.radius
        reward = -self.cfg.reward_distance_scale * distance + self.cfg.reward_inside_bonus * inside
        truncated = self.t >= self.episode_length
        info = {
            "true_position": self.true_pose[:, :2].copy(),
            "true_heading": self.true_pose[:, 2].copy(),
            "observed_position": self.reading[:, :2].copy(),
            "distance": distance,
            "success": inside,
        }
        return self.observation(), reward, truncated, info

    def observation(self) -> np.ndarray:
        """The current observation of every slot, (N, obs_size) float32 (a fresh array)."""
        return self._obs.copy()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for world, _ in self._local_parts:
            world.close()
        for group, _ in self._remote_parts:
            group.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass


def _bodies(profiles: Sequence[HardwareProfile]) -> list[tuple[str, Any]]:
    """The distinct (drive, body) pairs of ``profiles``: holonomic ones first, each drive's
    in the order they first appear (None, the drive's shipped body, like any other)."""
    pairs = list(dict.fromkeys((p.drive, p.body) for p in profiles))
    return sorted(pairs, key=lambda pair: pair[0] != "holonomic")


def _frame(reading: np.ndarray) -> np.ndarray:
    """(k, 3) readings -> (k, FRAME) observation frames, positions clipped to POSITION_LIMIT."""
    frame = np.empty((len(reading), FRAME))
    np.minimum(np.maximum(reading[:, :2], -POSITION_LIMIT), POSITION_LIMIT, out=frame[:, :2])  # = clip
    np.cos(reading[:, 2], out=frame[:, 2])
    np.sin(reading[:, 2], out=frame[:, 3])
    return frame


def _indices(values, what: str) -> np.ndarray:
    """Integer indices as an int64 array; ValueError for floats, bools, None or strings."""
    arr = np.asarray(values)
    if arr.dtype.kind not in "iu":
        if arr.size == 0 and arr.dtype.kind == "f":  # np.asarray([]) is float64
            return arr.astype(np.int64)
        raise ValueError(f"{what} must be integers, got {_short(arr)} ({arr.dtype})")
    return arr.astype(np.int64, copy=False)


def _short(arr: np.ndarray) -> str:
    """A bounded rendering of an index array for messages."""
    flat = np.asarray(arr).ravel()
    return str(flat[:8].tolist())[:-1] + (", ...]" if flat.size > 8 else "]")


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A contiguous index array as a slice (basic indexing: views, no copies), else itself."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index
