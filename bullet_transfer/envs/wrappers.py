"""Gymnasium wrappers over ``BulletTransfer/Nav-v0``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from bullet_transfer.envs.correction import CorrectionFilter, ObservationCorrection


class CorrectedObservation(gym.Wrapper):
    """Applies an adapter's :class:`ObservationCorrection` to every observation of a
    :class:`~bullet_transfer.envs.gym_env.NavEnv`, as the pipeline's rollouts do: the offset,
    the innovation filter (its odometry follows the actions passed to ``step``) and the heading.
    Rewards, termination and ``info`` (true positions, success) are the env's own."""

    def __init__(self, env: gym.Env, correction: ObservationCorrection):
        super().__init__(env)
        if not isinstance(correction, ObservationCorrection):
            raise TypeError(f"correction must be an ObservationCorrection, got {type(correction).__name__}")
        self.correction = correction
        self._filter: CorrectionFilter | None = None

    def _batch(self):
        return self.env.unwrapped._batch  # the NavBatch of one robot behind the env

    def _corrected(self, obs: np.ndarray) -> np.ndarray:
        t = torch.from_numpy(np.array(obs, copy=True)[None])
        return self._filter.apply(t)[0].numpy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._filter = CorrectionFilter(self.correction, self._batch())
        self._filter.start(self._batch())
        return self._corrected(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._filter.step(np.asarray(action, dtype=np.float32).reshape(1, 2), self._batch())
        return self._corrected(obs), reward, terminated, truncated, info
