"""The learner: real entropy gradients, a causal inference window, sampled-z training,
determinism, checkpoints, and that training on the smoke config actually learns."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.checkpoint import CheckpointError, load_model, save_checkpoint
from bullet_transfer.learn.networks import SkillModel, critic_input
from bullet_transfer.learn.losses import embedding_loss
from bullet_transfer.learn.ppo import Trainer, grid_slots, model_spec, train
from bullet_transfer.learn.stopping import stopping_check
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.core.seeds import seed_everything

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


def test_hardware_embedding_std_floor_holds_in_sampling_and_checkpoints(tmp_path, smoke):
    """learner.hw_embedding_min_std: the z_e each episode samples spreads at least that much around
    its profile's mean, whatever the learned log-std; the task embedding and the default (0) keep
    the networks' clamp, and a floor travels in the checkpoint's spec (absent at 0, as before)."""
    floored = with_overrides(smoke, {"learner.hw_embedding_min_std": 0.3})
    assert floored.hash() != smoke.hash() and "hw_embedding_min_std" not in smoke.to_dict()["learner"]
    ids = torch.tensor([0, 1])
    for cfg, floor in ((smoke, None), (floored, 0.3)):
        model = SkillModel(model_spec(cfg))
        with torch.no_grad():
            model.hw_embedding.log_std.fill_(-4.0)
            model.task_embedding.log_std.fill_(-4.0)
        hw_std = model.hw_embedding.dist(ids).stddev
        assert torch.allclose(hw_std, torch.full_like(hw_std, floor or np.exp(-4.0)))
        assert torch.allclose(model.task_embedding.dist(ids).stddev, torch.full((2, model.spec.z_task_dim), np.exp(-4.0)))
        path = save_checkpoint(tmp_path / f"{floor}.pt", model, {"seed": 0})
        loaded, payload = load_model(path)
        assert loaded.spec == model.spec and ("hw_min_std" in payload["spec"]) == (floor is not None)
        assert torch.allclose(loaded.hw_embedding.dist(ids).stddev, hw_std)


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
    T, B = smoke.episode_length, len(trainer.grid.task_idx)
    acting = torch.stack(seen[:T])  # one call per rollout step, then the PPO minibatches
    assert torch.equal(acting[0], acting[-1])  # z held for the whole episode
    means = torch.cat([trainer.model.task_embedding.mean[trainer.grid.task_idx],
                       trainer.model.hw_embedding.mean[trainer.grid.hw_idx]], -1).detach()
    assert not torch.allclose(acting[0], means, atol=1e-3)
    sampled = set(map(tuple, acting[0].numpy().round(6).tolist()))
    for z in seen[T:]:
        assert set(map(tuple, z.numpy().round(6).tolist())) <= sampled


def test_same_seed_gives_identical_metrics(smoke):
    cfg = with_overrides(smoke, {"learner.max_env_steps": 3000})

    def metrics():
        tr = _trainer(cfg, seed=3)
        rows = []
        train(tr, [lambda row, _: rows.append({k: v for k, v in row.items() if k not in TIMING})])
        tr.close()
        return rows

    a, b = metrics(), metrics()
    assert len(a) >= 3 and a == b
    c_tr = _trainer(cfg, seed=4)
    c = c_tr.iterate()
    c_tr.close()
    assert {k: v for k, v in c.items() if k not in TIMING} != a[0]


def test_update_threads_give_the_numbers_of_the_serial_update(smoke):
    """The critic's backward pass, q's fit and the embeddings' step in threads beside the
    policy's pass: every metric, weight and optimizer moment as in one thread, bit for bit."""
    def trained(threads: bool):
        tr = _trainer(smoke)
        tr.update_threads = threads
        try:
            rows = [{k: v for k, v in tr.iterate().items() if k not in TIMING} for _ in range(3)]
            weights = [p.detach().numpy().tobytes() for p in tr.model.parameters()]
            moments = [torch.as_tensor(t).numpy().tobytes() for opt in (tr.opt, tr.emb_opt, tr.q_opt)
                       for state in opt.state_dict()["state"].values() for t in state.values()]
            return rows, weights, moments, tr._threads is not None
        finally:
            tr.close()

    serial, threaded = trained(False), trained(True)
    assert threaded[3] and not serial[3]
    assert threaded[:3] == serial[:3]


def test_an_error_in_an_update_thread_is_raised_by_iterate(smoke, monkeypatch):
    tr = _trainer(smoke)
    tr.update_threads = True

    def fails(*args, **kwargs):
        raise RuntimeError("q's fit failed")

    monkeypatch.setattr(tr, "_inference_update", fails)
    try:
        with pytest.raises(RuntimeError, match="q's fit failed"):
            tr.iterate()
    finally:
        tr.close()
    assert tr._threads is None
    tr.close()  # idempotent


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


def test_a_checkpoint_read_again_is_a_fresh_copy_of_what_the_file_holds_now(tmp_path, smoke):
    """Reads are cached by the file's content: a copy handed out may be changed without touching the
    next read, and a file rewritten in place (same path, same size) is read anew."""
    from bullet_transfer.learn.checkpoint import load_payload

    model = SkillModel(model_spec(smoke))
    path = save_checkpoint(tmp_path / "c.pt", model, {"seed": 1})
    first = load_payload(path)
    name = next(iter(first["model"]))
    first["model"][name].add_(1.0)
    first["spec"]["edited"] = True
    first.pop("seed")
    second = load_payload(path)
    assert second["seed"] == 1 and "edited" not in second["spec"]
    assert torch.equal(second["model"][name], model.state_dict()[name])
    assert type(second["model"]) is type(torch.load(path, weights_only=True)["model"])
    size = path.stat().st_size
    save_checkpoint(path, model, {"seed": 2})
    assert path.stat().st_size == size and load_payload(path)["seed"] == 2


def test_evaluation_is_deterministic_for_a_seed(smoke):
    model = SkillModel(model_spec(smoke))
    args = (model, smoke, [0, 1], list(smoke.pretrain_profiles), cell_latents(model, 2), 8)
    a, b, c = evaluate_cells(*args, seed=5), evaluate_cells(*args, seed=5), evaluate_cells(*args, seed=6)
    np.testing.assert_array_equal(a.final_distance, b.final_distance)
    assert not np.array_equal(a.final_distance, c.final_distance)


# --------------------------------------------------------------------------- stopping rule
class _ScriptedTrainer:
    """Stands in for Trainer in stopping_check: evaluate() returns scripted success rates."""

    def __init__(self, cfg, screen, confirm=None):
        self.cfg, self.eval_env_steps = cfg, 0
        self._answers = [np.asarray(screen, float)] + ([np.asarray(confirm, float)] if confirm is not None else [])
        self.calls = []

    def evaluate(self, episodes, seed, cells=None):
        self.calls.append((episodes, None if cells is None else cells.copy()))
        self.eval_env_steps += episodes
        return self._answers[len(self.calls) - 1]


@pytest.fixture
def rule_cfg(smoke):
    # target 0.9, margin 0.02: pass at >= 0.92 on screen, confirm band [0.88, 0.92), pooled >= 0.91
    return with_overrides(smoke, {"learner.eval_margin": 0.02, "learner.eval_episodes": 100,
                                  "learner.eval_confirm_episodes": 400})


def test_stopping_rule_screen_pass_needs_no_confirmation(rule_cfg):
    tr = _ScriptedTrainer(rule_cfg, [[0.95, 0.92], [1.0, 0.93]])
    out = stopping_check(tr, seed=1)
    assert out["solved"] and len(tr.calls) == 1 and "eval_confirmed_cells" not in out


def test_stopping_rule_confirms_only_the_doubtful_cells(rule_cfg):
    screen = [[0.95, 0.89], [1.0, 0.90]]
    # pooled = (0.89 * 100 + 0.92 * 400) / 500 = 0.914 and (0.90 * 100 + 0.93 * 400) / 500 = 0.924
    tr = _ScriptedTrainer(rule_cfg, screen, confirm=[[np.nan, 0.92], [np.nan, 0.93]])
    out = stopping_check(tr, seed=1)
    episodes, cells = tr.calls[1]
    assert episodes == 400 and cells.tolist() == [[False, True], [False, True]]
    assert out["solved"] and out["eval_confirmed_cells"] == 2
    assert out["eval_confirmed_min"] == pytest.approx(0.914)
    assert out["eval_env_steps"] == 500


def test_stopping_rule_rejects_a_weak_pooled_cell_and_skips_hopeless_screens(rule_cfg):
    tr = _ScriptedTrainer(rule_cfg, [[0.95, 0.89], [1.0, 0.95]], confirm=[[np.nan, 0.90], [np.nan, np.nan]])
    out = stopping_check(tr, seed=1)  # pooled (89 + 360) / 500 = 0.898 < 0.91
    assert not out["solved"] and out["eval_confirmed_min"] == pytest.approx(0.898)
    tr = _ScriptedTrainer(rule_cfg, [[0.95, 0.87], [1.0, 0.95]])  # 0.87 < target - margin: no confirmation
    out = stopping_check(tr, seed=1)
    assert not out["solved"] and len(tr.calls) == 1
    off = with_overrides(rule_cfg, {"learner.eval_confirm_episodes": 0})
    tr = _ScriptedTrainer(off, [[0.95, 0.91], [1.0, 0.95]])
    assert not stopping_check(tr, seed=1)["solved"] and len(tr.calls) == 1


def test_trainer_evaluates_a_subset_of_cells(smoke):
    tr = _trainer(smoke)
    try:
        cells = np.array([[False, True], [False, False]])
        rates = tr.evaluate(8, seed=3, cells=cells)
        assert np.isnan(rates[~cells]).all() and 0.0 <= rates[0, 1] <= 1.0
        assert tr.eval_env_steps == 8 * smoke.tasks[0].episode_length
    finally:
        tr.close()


def test_learning_rate_anneals_linearly_over_the_budget(smoke):
    cfg = with_overrides(smoke, {"learner.lr_final_fraction": 0.25})
    tr = _trainer(cfg)
    try:
        row = tr.iterate()
        progress = tr.env_steps / cfg.learner.max_env_steps
        assert row["lr"] == pytest.approx(cfg.learner.lr * (1 - 0.75 * progress), abs=1e-6)  # logged to 6 places
        assert row["lr"] < cfg.learner.lr - 1e-5
    finally:
        tr.close()
    tr = _trainer(smoke)  # the default fraction 1.0 keeps lr constant
    try:
        assert tr.iterate()["lr"] == pytest.approx(smoke.learner.lr)
    finally:
        tr.close()


def test_critic_sees_the_heading_only_on_grids_with_differential_robots(smoke):
    assert not model_spec(smoke).critic_heading
    mixed = load_config("mixed")
    spec = model_spec(mixed)
    assert spec.critic_heading
    model = SkillModel(spec)
    T, B = 3, 2
    heading = torch.tensor([[0.0, np.pi / 2]] * T)
    args = (torch.zeros(T, B, 2), torch.zeros(T, B, 1), torch.zeros(T, B, spec.grid_tasks),
            torch.zeros(T, B, spec.grid_hardware), torch.zeros(T, B, spec.z_dim))
    x = critic_input(*args, heading, position_scale=spec.position_scale)
    assert x.shape[-1] == model.critic[0].in_features
    assert torch.allclose(x[..., -2:], torch.stack([torch.cos(heading), torch.sin(heading)], -1))
    assert critic_input(*args, position_scale=spec.position_scale).shape[-1] == x.shape[-1] - 2


def test_cell_advantage_normalisation_standardises_each_cell(smoke):
    from bullet_transfer.learn.losses import normalise_within_groups

    adv = torch.randn(6, 5) * torch.tensor([1.0, 1.0, 10.0, 10.0, 0.1, 0.1])[:, None] + 3.0
    cells = torch.tensor([0, 0, 1, 1, 2, 2])
    out = normalise_within_groups(adv, cells)
    for c in range(3):
        rows = out[cells == c]
        assert rows.mean().abs() < 1e-5 and (rows.std(unbiased=False) - 1).abs() < 1e-4
    tr = _trainer(with_overrides(smoke, {"learner.advantage_norm": "cell"}))
    try:
        row = tr.iterate()
        assert np.isfinite(row["policy_loss"]) and np.isfinite(row["value_loss"])
    finally:
        tr.close()


def test_seeding_turns_on_deterministic_algorithms_without_importing_the_compiler():
    """The private switch is torch.use_deterministic_algorithms(True) minus its import of
    torch._inductor, a second or two of every process's start."""
    code = ("import sys, torch; from bullet_transfer.core.seeds import seed_everything; "
            "assert not torch.are_deterministic_algorithms_enabled(); seed_everything(3); "
            "assert torch.are_deterministic_algorithms_enabled(); "
            "assert not torch.is_deterministic_algorithms_warn_only_enabled(); "
            "assert 'torch._inductor' not in sys.modules, 'the compiler was imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
