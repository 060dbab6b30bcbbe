"""Navigation envs on PyBullet: Gymnasium conformance, determinism and solvability."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bullet_transfer  # noqa: F401  (registers the env)
from bullet_transfer.config import load_config
from bullet_transfer.envs import ENV_ID
from bullet_transfer.envs.nav_batch import NavBatch


@pytest.mark.parametrize("config,hardware", [("paper", "sensor3"), ("mixed", "diff1")])
def test_check_env_passes_with_warnings_as_errors(config, hardware):
    env = gym.make(ENV_ID, config=config, task=1, hardware=hardware)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_close_is_idempotent():
    env = gym.make(ENV_ID, config="smoke")
    env.reset(seed=0)
    env.close()
    env.close()


def test_episode_truncates_at_length_and_info_has_true_and_observed_state():
    env = gym.make(ENV_ID, config="paper", task=0, hardware="sensor3")
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
        steps += 1
        assert not terminated
        assert reward == pytest.approx(-0.2 * info["distance"] + 0.5 * info["success"])
        assert info["distance"] == pytest.approx(np.linalg.norm(info["true_position"] - [3.5, 3.5]))
        if truncated:
            break
    assert steps == 40
    assert set(info) >= {"true_position", "observed_position", "distance", "success"}
    env.close()


def _rollout(seed: int, steps: int = 30) -> np.ndarray:
    env = gym.make(ENV_ID, config="mixed", task=2, hardware="diff1")
    obs, _ = env.reset(seed=seed)
    out = [obs]
    act_rng = np.random.default_rng(123)
    for _ in range(steps):
        obs, *_ = env.step(act_rng.uniform(-1, 1, 2).astype(np.float32))
        out.append(obs)
    env.close()
    return np.array(out)


def test_same_seed_same_trajectory_different_seed_differs():
    a, b, c = _rollout(5), _rollout(5), _rollout(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_make_vec_steps_and_autoresets_16_envs():
    envs = gym.make_vec(ENV_ID, num_envs=16, config="paper")
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (16, envs.single_observation_space.shape[0])
    for step in range(40):
        obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
        assert trunc.all() == (step == 39)
    # Next step: every env restarts, reward 0, observation back at t = 0.
    obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
    assert np.all(reward == 0.0) and not trunc.any()
    assert np.all(obs[:, -1] == 0.0)
    obs, *_ = envs.step(envs.action_space.sample())
    assert np.allclose(obs[:, -1], 1 / 40)
    envs.close()
    envs.close()


def _controller_success(cfg, hardware: str, task: int, know_bias: bool, episodes: int, seed: int) -> float:
    """Proportional controller on the newest reading (minus the bias if it is told it)."""
    prof = cfg.profile(hardware)
    batch = NavBatch(cfg, [prof] * episodes, rng=np.random.default_rng(seed))
    obs = batch.reset(np.full(episodes, task))
    bias = np.array(prof.sensor.bias) if know_bias else np.zeros(2)
    goal = np.array(cfg.tasks[task].goal)
    max_step = prof.actuator.max_speed * cfg.physics.control_dt
    for _ in range(batch.episode_length):
        xy = obs[:, :-1].reshape(episodes, -1, 4)[:, -1, :2]  # newest reading
        # A low gain averages the noise over ~10 steps; saturating the move's norm (not each
        # axis) keeps the heading straight while far from the goal.
        move = 0.1 * (goal - (xy - bias))
        move *= np.minimum(1.0, max_step / np.maximum(np.linalg.norm(move, axis=1, keepdims=True), 1e-9))
        obs, _, trunc, info = batch.step(move / max_step)
    assert trunc.all()
    batch.close()
    return float(info["success"].mean())


def test_paper_cells_are_solvable_when_the_bias_is_known_and_not_otherwise():
    cfg = load_config("paper")
    for hw in [h.name for h in cfg.hardware]:
        for task in range(4):
            rate = _controller_success(cfg, hw, task, know_bias=True, episodes=100, seed=task)
            assert rate >= 0.95, (hw, task, rate)
    for hw in ("sensor1", "sensor3"):
        rate = _controller_success(cfg, hw, 0, know_bias=False, episodes=100, seed=0)
        assert rate < 0.5, (hw, rate)
