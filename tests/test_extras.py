"""The from-scratch SB3 baseline and the transfer map, on the smoke config."""

from __future__ import annotations

import json
import tempfile

import numpy as np
import pytest

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.run.runner import Runner


def test_sb3_from_scratch_runs_on_the_batched_pybullet_env(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger makes its folders
    from bullet_transfer.pipeline.baselines.sb3 import NavBatchVecEnv, from_scratch

    cfg = load_config("smoke")
    env = NavBatchVecEnv(cfg, cfg.profile("new"), 8, seed=0)
    obs = env.reset()
    assert obs.shape == (8, env.batch.obs_size + 2)
    np.testing.assert_array_equal(obs[:, -2:].sum(1), 1.0)  # task one-hot
    for _ in range(cfg.episode_length):
        env.step_async(np.zeros((8, 2), np.float32))
        obs, rew, done, infos = env.step_wait()
    assert done.all() and "terminal_observation" in infos[0]
    env.close()
    res = from_scratch(cfg, cfg.profile("new"), seed=0, budget=4000, check_every=2000, n_envs=64, eval_episodes=8)
    # one entry per check until solved (then solved_at is set) or the budget is spent
    if res["solved_at"] is None:
        assert len(res["history"]) == 2 and res["history"][-1]["env_steps"] >= 4000
    else:
        assert res["solved_at"] == res["history"][-1]["env_steps"] and len(res["history"]) <= 2
    assert all(0.0 <= s <= 1.0 for s in res["history"][-1]["success"])
    assert list(scratch.glob("SB3-*")) == []  # no empty SB3-<time> log folder left behind per learn()


def test_transfer_map_covers_the_grid(tmp_path):
    cfg = with_overrides(load_config("smoke"), {
        "evaluation.episodes_per_cell": 8, "transfer_map.low": 0.0, "transfer_map.high": 0.6,
        "transfer_map.step": 0.3, "transfer_map.episodes": 8})
    Runner(cfg, tmp_path, seeds=(0,), transfer_map=True, progress=False).run()
    tm = json.loads((tmp_path / "transfer_map" / "summary.json").read_text())
    assert tm["xs"] == tm["ys"] == [0.0, 0.3, 0.6]
    s = np.array(tm["success"])
    assert s.shape == (3, 3) and np.all((0 <= s) & (s <= 1))
    assert np.all(np.array(tm["transfer_env_steps"]) > 0)
    assert (tmp_path / "figures" / "transfer_map.png").exists()
    # Damaged: `report` refuses it in one line (exit 2), `run` moves it aside and rebuilds it.
    from bullet_transfer.cli import main
    path = tmp_path / "transfer_map" / "summary.json"
    for damage in ('{"xs": [0.0, 0.3, 0.6]', json.dumps({**tm, "success": [[2.0]]}),
                   json.dumps({k: v for k, v in tm.items() if k != "provenance"})):
        path.write_text(damage)
        assert main(["report", str(tmp_path)]) == 2
    Runner(cfg, tmp_path, seeds=(0,), transfer_map=True, progress=False).run()
    assert json.loads(path.read_text())["success"] == tm["success"]
    assert list((tmp_path / "transfer_map").glob("summary.json.corrupt-*"))


def test_finetune_map_trains_every_network_at_each_point(tmp_path):
    """transfer_map.compare_finetune: the fine-tune-everything baseline mapped beside the
    config's adapter, within the transfer budget, drawn as its own figure; the pretrained
    model is left untouched."""
    import torch

    from bullet_transfer.pipeline.artifacts import load_seed
    from bullet_transfer.pipeline.transfer_map import transfer_map
    cfg = with_overrides(load_config("smoke"), {
        "evaluation.episodes_per_cell": 8, "transfer_map.low": 0.0, "transfer_map.high": 0.5,
        "transfer_map.step": 0.5, "transfer_map.episodes": 8, "transfer_map.compare_finetune": True,
        "transfer.max_env_steps": 3000})
    Runner(cfg, tmp_path, seeds=(0,), transfer_map=True, progress=False).run()
    ft = json.loads((tmp_path / "transfer_map" / "finetune.json").read_text())
    assert ft["adapter"] == "finetune" and ft["xs"] == [0.0, 0.5]
    steps = np.array(ft["transfer_env_steps"])
    assert np.all((steps > 0) & (steps <= 3000))
    assert (tmp_path / "figures" / "transfer_map_finetune.png").exists()
    model, cfg2, seed = load_seed(tmp_path / "seed_0")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    again = transfer_map(model, cfg2, seed, "finetune", progress=False)
    assert again["success"] == ft["success"]  # a point's seed fixes its numbers
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
