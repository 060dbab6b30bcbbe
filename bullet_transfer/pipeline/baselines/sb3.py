"""From-scratch baseline with Stable-Baselines3 PPO (optional extra ``bullet-transfer[sb3]``).

What a user would try instead of transfer: one fresh policy for the new robot, with the task
id (one-hot) appended to the observation, trained on all tasks until it solves every one.
It runs on the same PyBullet envs through a thin SB3 ``VecEnv`` over :class:`NavBatch`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("the from-scratch baseline needs Stable-Baselines3: pip install 'bullet-transfer[sb3]'") from exc


class NavBatchVecEnv(VecEnv):
    """SB3 VecEnv: N robots of one profile, each episode on a random task (one-hot in obs)."""

    render_mode = None  # SB3 reads it from every VecEnv (and warns without it); nothing renders here

    def __init__(self, cfg: Config, profile: HardwareProfile, n: int, seed: int):
        self.tasks = list(cfg.pretrain.tasks)
        noise, tasks, _ = seeds.sb3_streams(seed)
        self.batch = NavBatch(cfg, [profile] * n, rng=np.random.default_rng(noise))
        self.task_rng = np.random.default_rng(tasks)
        size = self.batch.obs_size + len(self.tasks)
        obs_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        super().__init__(n, obs_space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
        self.current = np.zeros(n, dtype=np.int64)
        self._actions: np.ndarray | None = None

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        onehot = np.eye(len(self.tasks), dtype=np.float32)[self.current]
        return np.concatenate([obs, onehot], axis=1)

    def reset(self) -> np.ndarray:
        self.current = self.task_rng.integers(len(self.tasks), size=self.num_envs)
        return self._obs(self.batch.reset(np.array(self.tasks)[self.current]))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, truncated, info = self.batch.step(self._actions)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if truncated.all():  # episodes are synchronous: all end together
            final = self._obs(obs)
            for i in range(self.num_envs):
                infos[i] = {"terminal_observation": final[i], "TimeLimit.truncated": True,
                            "is_success": bool(info["success"][i])}
            return self.reset(), reward.astype(np.float32), truncated, infos
        return self._obs(obs), reward.astype(np.float32), truncated, infos

    def close(self) -> None:
        self.batch.close()

    # Unused parts of the VecEnv interface.
    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * self.num_envs

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


def evaluate_sb3(model: "PPO", cfg: Config, profile: HardwareProfile, episodes: int, seed: int) -> np.ndarray:
    """Deterministic success per task (len(tasks),) on ``episodes`` episodes each."""
    env = NavBatchVecEnv(cfg, profile, episodes * len(cfg.pretrain.tasks), seed)
    try:
        env.current = np.repeat(np.arange(len(env.tasks)), episodes)
        obs = env._obs(env.batch.reset(np.array(env.tasks)[env.current]))
        for _ in range(env.batch.episode_length):
            action, _ = model.predict(obs, deterministic=True)
            raw, _, _, info = env.batch.step(action)
            obs = env._obs(raw)
        return info["success"].reshape(len(env.tasks), episodes).mean(1)
    finally:
        env.close()


def from_scratch(cfg: Config, profile: HardwareProfile, seed: int, budget: int, check_every: int = 100_000,
                 n_envs: int = 256, eval_episodes: int = 100, progress=None) -> dict[str, Any]:
    """Train SB3 PPO until every task reaches the success target, or the budget runs out."""
    env = NavBatchVecEnv(cfg, profile, n_envs, seed)
    L = cfg.learner  # the method's own PPO settings, so the comparison is at equal tuning
    model = PPO("MlpPolicy", env, n_steps=cfg.episode_length, batch_size=L.minibatch, n_epochs=L.epochs,
                learning_rate=L.lr, gamma=L.gamma, gae_lambda=L.gae_lambda, clip_range=L.clip,
                vf_coef=L.value_coef, max_grad_norm=L.max_grad_norm, seed=seed, verbose=0, device="cpu",
                policy_kwargs={"net_arch": list(L.hidden), "log_std_init": L.init_log_std})
    # A logger that writes nothing: SB3's default makes an empty tempdir/SB3-<time> folder on every
    # learn() call and leaves it behind; the run's own records are the history below.
    model.set_logger(Logger(folder=None, output_formats=[]))
    history: list[dict[str, Any]] = []
    solved_at = None
    try:
        while model.num_timesteps < budget:
            model.learn(check_every, reset_num_timesteps=False)
            success = evaluate_sb3(model, cfg, profile, eval_episodes, seeds.sb3_streams(seed)[2])
            history.append({"env_steps": int(model.num_timesteps), "success": success.tolist()})
            if progress:
                progress(history[-1])
            if success.min() >= cfg.learner.success_target:
                solved_at = int(model.num_timesteps)
                break
    finally:
        env.close()
    return {"solved_at": solved_at, "budget": budget, "history": history}
