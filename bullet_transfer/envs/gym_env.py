"""Gymnasium front-ends over :class:`NavBatch`: one env (``gymnasium.make``) and a vector env
(``gymnasium.make_vec``), both registered as ``BulletTransfer/Nav-v0``.

Both follow Gymnasium's conventions: ``reset(seed=)`` seeds ``self.np_random`` and every later
random draw (sensor noise, faults) comes from it; spaces are float32 Boxes; ``close()`` may be
called any number of times. Episodes end by truncation after the task's episode length.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from bullet_transfer.config import Config, load_config
from bullet_transfer.envs.nav_batch import POSITION_LIMIT, NavBatch, observation_size


def _spaces(cfg: Config) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    size = observation_size(cfg.observation_window)
    low = np.tile(np.array([-POSITION_LIMIT, -POSITION_LIMIT, -1.0, -1.0], np.float32), cfg.observation_window)
    obs = gym.spaces.Box(np.append(low, 0.0).astype(np.float32), np.append(-low, 1.0).astype(np.float32),
                         shape=(size,), dtype=np.float32)
    act = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return obs, act


def _as_config(config: Config | str) -> Config:
    return config if isinstance(config, Config) else load_config(config)


def _hardware_index(cfg: Config, hardware: str | int) -> str:
    return cfg.hardware[hardware].name if isinstance(hardware, int) else cfg.profile(hardware).name


class NavEnv(gym.Env):
    """Drive one PyBullet robot from (0, 0) to the task's goal through its biased sensor.

    ``config``: a Config, a path, or the name of a shipped config ("paper", "smoke", "mixed").
    ``task``: task index; ``hardware``: profile name or index. ``reset(options={"task": i})``
    switches the task for the next episode.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: Config | str = "paper", task: int = 0, hardware: str | int = 0):
        self.cfg = _as_config(config)
        if not 0 <= task < len(self.cfg.tasks):
            raise ValueError(f"task {task} out of range [0, {len(self.cfg.tasks) - 1}]")
        self.task = task
        self.profile = self.cfg.profile(_hardware_index(self.cfg, hardware))
        self.observation_space, self.action_space = _spaces(self.cfg)
        self._batch = NavBatch(self.cfg, [self.profile])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "task" in options:
            self.task = int(options["task"])
        obs = self._batch.reset([self.task], seed=self.np_random)
        return obs[0], {"task": self.task, "hardware": self.profile.name}

    def step(self, action):
        obs, reward, truncated, info = self._batch.step(np.asarray(action)[None])
        single = {k: v[0] for k, v in info.items()}
        return obs[0], float(reward[0]), False, bool(truncated[0]), single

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
        self.num_envs = num_envs
        grid_hw, grid_tasks = self.cfg.pretrain.hardware, self.cfg.pretrain.tasks
        names = [grid_hw[i % len(grid_hw)] for i in range(num_envs)] if hardware is None else \
            [_hardware_index(self.cfg, h) for h in hardware]
        self.env_tasks = np.array(tasks if tasks is not None else
                                  [grid_tasks[(i // len(grid_hw)) % len(grid_tasks)] for i in range(num_envs)])
        if len(names) != num_envs or len(self.env_tasks) != num_envs:
            raise ValueError("tasks and hardware must have num_envs entries")
        self._batch = NavBatch(self.cfg, [self.cfg.profile(n) for n in names])
        self.single_observation_space, self.single_action_space = _spaces(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._needs_reset[:] = False
        return self._batch.reset(self.env_tasks, seed=self.np_random), {}

    def step(self, actions):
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
