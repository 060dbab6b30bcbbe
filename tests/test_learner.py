"""The learner: real entropy gradients, a causal inference window, sampled-z training,
determinism, checkpoints, and that training on the smoke config actually learns."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.checkpoint import CheckpointError, load_model, save_checkpoint
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.ppo import Trainer, embedding_loss, grid_slots, model_spec, train
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.seeding import seed_everything

TIMING = {"wall_seconds", "sim_seconds", "update_seconds"}


@pytest.fixture(scope="module")
def smoke():
    return load_config("smoke")


def _trainer(cfg, seed=0) -> Trainer:
    return Trainer(cfg, seed, seed_everything(seed))


def test_grid_slots_are_balanced():
    t, h = grid_slots(4, 4, 1000)
    counts = np.zeros((4, 4), int)
    np.add.at(counts, (t, h), 1)
    assert counts.min() == counts.max() == 63


def test_embedding_entropy_term_has_real_gradient(smoke):
    model = SkillModel(model_spec(smoke))
    ids = torch.tensor([0, 1])
    z = torch.zeros(2, model.spec.z_dim)
    zero_adv = torch.zeros(2)
    loss = embedding_loss(model.task_embedding, model.hw_embedding, ids, ids, z, torch.zeros(2), zero_adv,
                          clip=0.2, alpha1=0.1)
    loss.backward()
    # With zero advantage only the alpha1 entropy term remains: d/d log_std = -alpha1 / n_ids.
    for emb in (model.task_embedding, model.hw_embedding):
        assert torch.allclose(emb.log_std.grad, torch.full_like(emb.log_std, -0.1 / 2))
    # The policy-gradient part reaches the means too.
    model.zero_grad()
    embedding_loss(model.task_embedding, model.hw_embedding, ids, ids, z + 0.3, torch.zeros(2),
                   torch.tensor([1.0, -1.0]), clip=0.2, alpha1=0.0).backward()
    assert model.task_embedding.mean.grad.abs().sum() > 0 and model.hw_embedding.mean.grad.abs().sum() > 0


def test_policy_entropy_bonus_has_real_gradient(smoke):
    model = SkillModel(model_spec(smoke))
    obs = torch.zeros(3, model.spec.obs_size)
    z = torch.zeros(3, model.spec.z_dim)
    (-model.action_dist(obs, z).entropy().sum(-1).mean()).backward()
    assert torch.all(model.policy_log_std.grad != 0)


def test_inference_window_is_causal(smoke):
    """Change the actions from step k on: q's input before step k must not change."""
    seed_everything(0)
    model = SkillModel(model_spec(smoke))
    k, n = 6, 4
    z = torch.zeros(n, model.spec.z_dim)

    def rollout(perturb: bool):
        batch = NavBatch(smoke, [smoke.pretrain_profiles[0]] * n, rng=np.random.default_rng(1))
        original = model.action_dist

        def action_dist(obs, zz):
            d = original(obs, zz)
            late = (obs[:, -1:] >= k / batch.episode_length) & perturb
            return torch.distributions.Normal(d.mean + 0.7 * late, d.stddev)

        model.action_dist = action_dist
        try:
            return run_episodes(model, batch, np.zeros(n, int), z, deterministic=True)
        finally:
            del model.action_dist
            batch.close()

    a, b = rollout(False), rollout(True)
    assert torch.equal(a.q_input[:k], b.q_input[:k])
    assert not torch.equal(a.q_input[k], b.q_input[k])  # a_k itself is part of q's input at k


def test_policy_is_trained_on_the_sampled_latent_not_its_mean(smoke, monkeypatch):
    trainer = _trainer(smoke)
    seen: list[torch.Tensor] = []
    original = SkillModel.action_dist

    def spy(self, obs, z):
        seen.append(z.detach().clone())
        return original(self, obs, z)

    monkeypatch.setattr(SkillModel, "action_dist", spy)
    trainer.iterate()
    trainer.close()
    T, B = smoke.episode_length, len(trainer.task_idx)
    acting = torch.stack(seen[:T])  # one call per rollout step, then the PPO minibatches
    assert torch.equal(acting[0], acting[-1])  # z held for the whole episode
    means = torch.cat([trainer.model.task_embedding.mean[trainer.task_idx],
                       trainer.model.hw_embedding.mean[trainer.hw_idx]], -1).detach()
    assert not torch.allclose(acting[0], means, atol=1e-3)
    sampled = set(map(tuple, acting[0].numpy().round(6).tolist()))
    for z in seen[T:]:
        assert set(map(tuple, z.numpy().round(6).tolist())) <= sampled


def test_same_seed_gives_identical_metrics(smoke):
    cfg = with_overrides(smoke, {"learner.max_env_steps": 3000})

    def metrics():
        tr = _trainer(cfg, seed=3)
        rows = []
        train(tr, lambda row, _: rows.append({k: v for k, v in row.items() if k not in TIMING}))
        tr.close()
        return rows

    a, b = metrics(), metrics()
    assert len(a) >= 3 and a == b
    c_tr = _trainer(cfg, seed=4)
    c = c_tr.iterate()
    c_tr.close()
    assert {k: v for k, v in c.items() if k not in TIMING} != a[0]


def test_smoke_training_improves_success_over_untrained(smoke):
    tr = _trainer(smoke, seed=0)
    before = tr.evaluate(episodes=32, seed=99).mean()
    last = train(tr)
    after = tr.evaluate(episodes=32, seed=99).mean()
    tr.close()
    assert after >= before + 0.3, (before, after, last)


def test_checkpoint_roundtrip_and_refuses_code(tmp_path, smoke):
    model = SkillModel(model_spec(smoke))
    path = save_checkpoint(tmp_path / "c.pt", model, {"seed": 1})
    loaded, payload = load_model(path)
    assert payload["seed"] == 1
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    evil = tmp_path / "evil.pt"
    torch.save({"format": "bullet-transfer/skill-model", "x": Exploit()}, evil, pickle_module=pickle)
    with pytest.raises(CheckpointError, match="refused"):
        load_model(evil)
    assert not (tmp_path / "pwned").exists()
    (tmp_path / "trunc.pt").write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_model(tmp_path / "trunc.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_evaluation_is_deterministic_for_a_seed(smoke):
    model = SkillModel(model_spec(smoke))
    args = (model, smoke, [0, 1], list(smoke.pretrain_profiles), cell_latents(model, 2), 8)
    a, b, c = evaluate_cells(*args, seed=5), evaluate_cells(*args, seed=5), evaluate_cells(*args, seed=6)
    np.testing.assert_array_equal(a.final_distance, b.final_distance)
    assert not np.array_equal(a.final_distance, c.final_distance)
