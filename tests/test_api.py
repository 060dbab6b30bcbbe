"""bullet_transfer.api on a finished calibrated smoke run: the policy and the Gymnasium env act
as the pipeline's evaluation does (same corrected observations, success within the cell's CI),
RecordVideo records it, and a robot described in Python is adapted with any adapter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.utils import seeding

from bullet_transfer.api import load_run
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.envs.wrappers import CorrectedObservation
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.run.runner import Runner


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "run"
    cfg = with_overrides(load_config("smoke"), {"evaluation.episodes_per_cell": 48, "transfer.adapter": "calibration",
                                                "identification.methods": ["online"],
                                                "identification.online_episodes": 8})
    Runner(cfg, out, seeds=(0,), progress=False).run()
    return load_run(out)


def test_load_run_gives_config_seeds_and_summary(run, tmp_path):
    assert run.seeds == (0,) and run.cfg.transfer.adapter == "calibration"
    assert run.summary["config"] == "smoke" and run.summary["cells"]
    with pytest.raises(ValueError, match="neither pretrained"):
        run.policy("nobody", task=0)
    from bullet_transfer.core.io import OutputError
    with pytest.raises(OutputError):
        load_run(tmp_path / "missing")


def test_the_wrapped_env_sees_what_the_pipelines_rollout_sees(run):
    """Same noise stream, same policy: the corrected observations are bit-identical to
    run_episodes' with the stored correction (the one ObservationCorrection both apply)."""
    env = run.make_env("new", task=1)
    assert isinstance(env, CorrectedObservation) and env.correction.offset is not None
    policy = run.policy("new", task=1)
    obs, _ = env.reset(seed=11)
    seen = [obs]
    for _ in range(run.cfg.episode_length - 1):
        obs, *_ = env.step(policy(obs))
        seen.append(obs)
    env.close()
    batch = NavBatch(run.cfg, [run.cfg.profile("new")])
    try:
        ro = run_episodes(policy.model, batch, np.array([1]), policy.z, deterministic=True,
                          seed=seeding.np_random(11)[0], correction=env.correction)
    finally:
        batch.close()
    np.testing.assert_array_equal(np.stack(seen), ro.obs[:, 0].numpy())


def test_evaluate_policy_matches_the_pipelines_cell_and_record_video_writes_it(run, tmp_path):
    from gymnasium.wrappers import RecordVideo
    from stable_baselines3.common.evaluation import evaluate_policy

    cell = next(c for c in run.summary["cells"] if c["stage"] == "transfer" and c["task_id"] == 1)
    successes = []

    def count(local, _globals):
        if local["done"]:
            successes.append(bool(local["info"]["success"]))

    env = run.make_env("new", task=1)
    try:
        evaluate_policy(run.policy("new", task=1), env, n_eval_episodes=48, deterministic=True, callback=count,
                        warn=False)
    finally:
        env.close()
    rate = float(np.mean(successes))
    assert len(successes) == 48 and cell["low"] <= rate <= cell["high"], (rate, cell)

    video = RecordVideo(run.make_env("new", task=1, render_mode="rgb_array"), str(tmp_path / "video"),
                        episode_trigger=lambda e: True, disable_logger=True)
    policy = run.policy("new", task=1)
    obs, _ = video.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, _ = video.step(policy(obs))
        done = terminated or truncated
    video.close()
    files = list((tmp_path / "video").glob("*.mp4"))
    assert files and files[0].stat().st_size > 1000


def test_adapt_a_robot_described_in_python(run):
    robot = run.adapt({"name": "mine", "drive": "holonomic", "sensor": {"bias": [0.4, 0.9]}}, adapter="none")
    assert robot.adaptation.env_steps > 0 and robot.adaptation.correction is None
    assert torch.isfinite(robot.adaptation.z_e).all()
    env = run.make_env("mine", task=0)
    obs, _ = env.reset(seed=0)
    action = run.policy("mine", task=0).predict(obs[None])[0]
    assert action.shape == (1, 2) and np.isfinite(action).all()
    env.close()
    calibrated = run.adapt({"name": "mine_cal", "drive": "holonomic", "sensor": {"bias": [2.0, -1.0]}})
    assert calibrated.adaptation.correction is not None
    with pytest.raises(ConfigError, match="already a profile"):
        run.adapt({"name": "mine", "drive": "holonomic"})
    with pytest.raises(ConfigError, match="drive"):
        run.adapt({"name": "bad", "drive": "hovercraft"})


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")  # the correction is a wrapper by design
def test_the_transferred_robot_is_a_registered_gymnasium_env_that_passes_check_env(run):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("BulletTransfer/Transferred-v0", run=str(run.path), hardware="new", task=1)
    try:
        from bullet_transfer.envs.gym_env import NavEnv

        assert isinstance(env.unwrapped, NavEnv)
        check_env(env, skip_render_check=True)  # through the correction wrapper
        obs, _ = env.reset(seed=3)
        policy = run.policy("new", task=1)
        direct = run.make_env("new", task=1)
        try:
            first, _ = direct.reset(seed=3)
            np.testing.assert_array_equal(obs, first)  # the correction is applied through make too
            np.testing.assert_array_equal(env.step(policy(obs))[0], direct.step(policy(first))[0])
        finally:
            direct.close()
    finally:
        env.close()
