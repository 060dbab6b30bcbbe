"""Gymnasium front-ends over :class:`NavBatch`: one env (``gymnasium.make``) and a vector env
(``gymnasium.make_vec``), both registered as ``BulletTransfer/Nav-v0``.

Both follow Gymnasium's conventions: ``reset(seed=)`` seeds ``self.np_random`` and every later
random draw (sensor noise, faults) comes from it; spaces are float32 Boxes; ``close()`` may be
called any number of times. Episodes end by truncation after the task's episode length.
"""

from __future__ import annotations

import operator
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from bullet_transfer.config import Config, load_config
from bullet_transfer.envs.nav_batch import POSITION_LIMIT, NavBatch, observation_size
from bullet_transfer.sim.render import GOAL_RGBA, ROBOT_RGBA, TopDownScene, tint, view_of


def _spaces(cfg: Config) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    size = observation_size(cfg.observation_window)
    low = np.tile(np.array([-POSITION_LIMIT, -POSITION_LIMIT, -1.0, -1.0], np.float32), cfg.observation_window)
    obs = gym.spaces.Box(np.append(low, 0.0).astype(np.float32), np.append(-low, 1.0).astype(np.float32),
                         shape=(size,), dtype=np.float32)
    act = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return obs, act


def _as_config(config: Config | str) -> Config:
    return config if isinstance(config, Config) else load_config(config)


def _index(value: Any, what: str, count: int) -> int:
    """An integer index in [0, count - 1]; ValueError (naming the range) otherwise. Negative
    indices are refused: -1 would silently pick the last entry."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{what} must be an integer, got {value!r}")
    try:
        i = operator.index(value)
    except TypeError:
        raise ValueError(f"{what} must be an integer, got {type(value).__name__}") from None
    if not 0 <= i < count:
        raise ValueError(f"{what} {i} out of range [0, {count - 1}]")
    return i


def _hardware_index(cfg: Config, hardware: str | int) -> str:
    """A profile name, from a name or an index into ``cfg.hardware``."""
    names = [h.name for h in cfg.hardware]
    if isinstance(hardware, str):
        if hardware not in names:
            raise ValueError(f"hardware {hardware[:80]!r} is not a profile of this config; defined: {names}")
        return hardware
    return names[_index(hardware, "hardware index", len(names))]


def _action(action: Any) -> np.ndarray:
    """One env's action as a (1, 2) float64 array for the batch (which checks finiteness)."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"action must be 2 numbers, got {type(action).__name__} ({exc})") from None
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,), got {a.shape}")
    return a[None]


RESET_OPTIONS = ("task",)


def _check_options(options: Any) -> None:
    """reset's ``options``: None or a dict whose keys are RESET_OPTIONS (ValueError otherwise:
    a misspelt key silently ignored would run the wrong task)."""
    if options is None:
        return
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict such as {{'task': 1}} or None, got {type(options).__name__}")
    unknown = sorted(str(k)[:40] for k in options if k not in RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; allowed: {list(RESET_OPTIONS)}")


def _check_started(batch: NavBatch) -> None:
    if not batch.started:
        raise gym.error.ResetNeeded("Cannot call env.step() before calling env.reset()")


class NavEnv(gym.Env):
    """Drive one PyBullet robot from (0, 0) to the task's goal through its biased sensor.

    ``config``: a Config, a path, or the name of a shipped config ("paper", "smoke", "mixed").
    ``task``: task index; ``hardware``: profile name or index. ``reset(options={"task": i})``
    switches the task for the next episode. ``render_mode="rgb_array"``: :meth:`render` returns a
    top-down (RENDER_SIZE, RENDER_SIZE, 3) uint8 frame (PyBullet's TinyRenderer) of a fixed view
    over the start and every task's goal, the current goal marked; nothing else changes.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    RENDER_SIZE = 256

    def __init__(self, config: Config | str = "paper", task: int = 0, hardware: str | int = 0,
                 render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.cfg = _as_config(config)
        # one frame per control step
        self.metadata = {**NavEnv.metadata, "render_fps": 1.0 / self.cfg.physics.control_dt}
        self.task = _index(task, "task", len(self.cfg.tasks))
        self.profile = self.cfg.profile(_hardware_index(self.cfg, hardware))
        self.observation_space, self.action_space = _spaces(self.cfg)
        self._batch = NavBatch(self.cfg, [self.profile], visual_shapes=render_mode is not None)
        self._scene: TopDownScene | None = None  # made on the first render()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        _check_options(options)  # before the reset changes anything
        if options and "task" in options:
            task = _index(options["task"], "options['task']", len(self.cfg.tasks))
        else:
            task = self.task
        super().reset(seed=seed)
        self.task = task
        obs = self._batch.reset([self.task], seed=self.np_random)
        return obs[0], {"task": self.task, "hardware": self.profile.name}

    def step(self, action):
        _check_started(self._batch)
        obs, reward, truncated, info = self._batch.step(_action(action))
        single = {k: v[0] for k, v in info.items()}
        return obs[0], float(reward[0]), False, bool(truncated[0]), single

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        world = self._batch.worlds[0][0]
        if self._scene is None:
            center, extent = view_of([(0.0, 0.0), *(t.goal for t in self.cfg.tasks)],
                                     margin=max(t.success_radius for t in self.cfg.tasks) + 0.5)
            self._scene = TopDownScene(world.client, center, extent, self.RENDER_SIZE, self.RENDER_SIZE)
            for robot in world.robots:
                tint(world.client, robot.body, ROBOT_RGBA)
        task = self.cfg.tasks[self.task]
        self._scene.set_goals([(task.goal, task.success_radius, GOAL_RGBA)])
        return self._scene.frame()

    def close(self) -> None:
        self._batch.close()


class NavVectorEnv(VectorEnv):
    """``num_envs`` robots in batched PyBullet worlds, auto-reset on the next step.

    By default env i gets hardware ``pretrain.hardware[i % E]`` and task
    ``pretrain.tasks[(i // E) % T]``, so 16 envs of the paper config cover its 4 x 4 grid.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 16, config: Config | str = "paper",
                 tasks: list[int] | None = None, hardware: list[str | int] | None = None,
                 task: int | None = None):
        del task  # accepted so make_vec's single-env kwargs also work here
        self.cfg = _as_config(config)
        if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer of at least 1, got {num_envs!r}")
        self.num_envs = num_envs = int(num_envs)
        grid_hw, grid_tasks = self.cfg.pretrain.hardware, self.cfg.pretrain.tasks
        names = [grid_hw[i % len(grid_hw)] for i in range(num_envs)] if hardware is None else \
            [_hardware_index(self.cfg, h) for h in hardware]
        self.env_tasks = np.array([grid_tasks[(i // len(grid_hw)) % len(grid_tasks)] for i in range(num_envs)]
                                  if tasks is None else
                                  [_index(t, f"tasks[{j}]", len(self.cfg.tasks)) for j, t in enumerate(tasks)],
                                  dtype=np.int64)
        if len(names) != num_envs or len(self.env_tasks) != num_envs:
            raise ValueError(f"tasks and hardware must have num_envs = {num_envs} entries, "
                             f"got {len(self.env_tasks)} and {len(names)}")
        self._batch = NavBatch(self.cfg, [self.cfg.profile(n) for n in names])
        self.single_observation_space, self.single_action_space = _spaces(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options:  # the vector env takes its tasks at construction
            raise ValueError(f"NavVectorEnv.reset takes no options (its tasks are set at construction), got {options!r:.80}")
        super().reset(seed=seed)
        self._needs_reset[:] = False
        return self._batch.reset(self.env_tasks, seed=self.np_random), {}

    def step(self, actions):
        _check_started(self._batch)
        done_before = self._needs_reset.copy()
        obs, reward, truncated, info = self._batch.step(actions)
        if done_before.any():
            # NEXT_STEP autoreset: envs that ended last step restart now and ignore the action.
            slots = np.flatnonzero(done_before)
            obs = self._batch.reset(self.env_tasks[slots], slots)
            reward = np.where(done_before, 0.0, reward)
            truncated = np.where(done_before, False, truncated)
        self._needs_reset = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=bool)
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self._batch.close()
