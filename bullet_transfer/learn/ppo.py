"""Grid pretraining of the embedding method with PPO on batched PyBullet envs.

Reads top to bottom:

1. every iteration, each of B episode slots has a fixed (task, hardware) cell, so the batch is
   balanced over the grid; z = [z_t ; z_e] is sampled from p_phi(z_t | t), p_omega(z_e | e)
   once per episode and held for the whole episode;
2. roll out all B episodes in PyBullet (``rollout.run_episodes``);
3. shaped reward r + alpha2 * log q(z | a, s^H)  (log q clipped), GAE on a privileged critic;
4. PPO step for the policy and critic, evaluated on the SAME sampled z the actions came from,
   with alpha3 * H[pi] as the entropy bonus (pi's std is state independent, so the entropy
   term of the reward has the same gradient as this bonus);
5. the embeddings' own clipped policy-gradient step: their "action" is z, the advantage the
   episode's shaped return normalised within its cell, plus alpha1 * H[p(z | id)] with the
   analytic Gaussian entropy (real gradient into the log-stds);
6. the inference network's own maximum-likelihood fit of the sampled z (several epochs: it
   collapses to the prior mean when trained only inside the joint update);
7. log metrics; every ``eval_every`` iterations evaluate with mean latents and deterministic
   actions and stop when every cell reaches the target (``stopping_check``: a screen on few
   episodes, then more episodes for the doubtful cells only).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from bullet_transfer.config import Config
from bullet_transfer.envs.nav_batch import NavBatch, observation_size
from bullet_transfer.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.latents import cell_latents, embedding_ids, fix_oracle_embedding, spec_for_variant
from bullet_transfer.learn.networks import GaussianEmbedding, ModelSpec, SkillModel, critic_input
from bullet_transfer.learn.rollout import Rollout, run_episodes

VALUE_COEF = 0.5


class NonFiniteError(FloatingPointError):
    """Training produced NaN or inf; the message names the iteration and the quantity."""


def model_spec(cfg: Config) -> ModelSpec:
    L = cfg.learner
    return spec_for_variant(L.variant, observation_size(cfg.observation_window), len(cfg.pretrain.tasks),
                            len(cfg.pretrain.hardware), L.z_task_dim, L.z_hw_dim, hidden=L.hidden,
                            inference_window=min(L.inference_window, cfg.observation_window),
                            init_log_std=L.init_log_std, embedding_init_spread=L.embedding_init_spread,
                            embedding_init_std=L.embedding_init_std,
                            critic_heading=any(p.drive == "differential" for p in cfg.pretrain_profiles))


def grid_slots(n_tasks: int, n_hw: int, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Slot -> (task index, hardware index), every cell the same number of times."""
    cells = n_tasks * n_hw
    per_cell = max(1, -(-episodes // cells))
    slot = np.arange(cells * per_cell)
    return (slot // n_hw) % n_tasks, slot % n_hw


def gae(rewards: torch.Tensor, values: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns for (T, B) episodes that all end after step T (time is part of
    the state, so the last step is terminal: no bootstrap)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        next_v = values[t + 1] if t + 1 < T else torch.zeros_like(last)
        delta = rewards[t] + gamma * next_v - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


def sample_latents(task_emb: GaussianEmbedding, hw_emb: GaussianEmbedding, task_idx: torch.Tensor,
                   hw_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """z = [z_t ; z_e] drawn once per episode, and log p(z | t, e) at drawing time."""
    with torch.no_grad():
        dt, de = task_emb.dist(task_idx), hw_emb.dist(hw_idx)
        zt, ze = dt.sample(), de.sample()
        return torch.cat([zt, ze], -1), dt.log_prob(zt).sum(-1) + de.log_prob(ze).sum(-1)


def embedding_loss(task_emb: GaussianEmbedding | None, hw_emb: GaussianEmbedding, task_idx: torch.Tensor,
                   hw_idx: torch.Tensor, z: torch.Tensor, old_logp: torch.Tensor, advantage: torch.Tensor,
                   clip: float, alpha1: float) -> torch.Tensor:
    """Clipped episode-level policy gradient on z plus alpha1 * analytic entropy of the
    embeddings being trained (``task_emb=None``: only the hardware embedding learns, e.g. the
    new p_rho during transfer; the frozen task embedding's log-prob is a constant then)."""
    cut = z.shape[1] - hw_emb.mean.shape[1]
    zt, ze = z[:, :cut], z[:, cut:]
    logp = hw_emb.dist(hw_idx).log_prob(ze).sum(-1)
    entropy = hw_emb.entropy().mean()
    if task_emb is not None:
        logp = logp + task_emb.dist(task_idx).log_prob(zt).sum(-1)
        entropy = entropy + task_emb.entropy().mean()
    ratio = torch.exp(logp - old_logp)
    surrogate = torch.min(ratio * advantage, ratio.clamp(1 - clip, 1 + clip) * advantage)
    return -surrogate.mean() - alpha1 * entropy


def normalise_within_groups(x: torch.Tensor, groups: torch.Tensor) -> torch.Tensor:
    out = torch.zeros_like(x)
    for g in torch.unique(groups):
        m = groups == g
        out[m] = (x[m] - x[m].mean()) / (x[m].std(unbiased=False) + 1e-8)
    return out


def r_squared(pred: torch.Tensor, target: torch.Tensor) -> float:
    if target.numel() == 0:
        return float("nan")  # the variant has no such latent
    ss_res = ((pred - target) ** 2).sum()
    ss_tot = ((target - target.mean(0)) ** 2).sum()
    return float(1.0 - ss_res / ss_tot.clamp_min(1e-12))


def check_finite(iteration: int, **values: torch.Tensor | float) -> None:
    for name, v in values.items():
        t = torch.as_tensor(v)
        if not torch.isfinite(t).all():
            raise NonFiniteError(f"iteration {iteration}: {name} is not finite; training stopped "
                                 f"(the last checkpoint written is the last good one)")


@dataclass
class Trainer:
    """State of one pretraining run; ``iterate()`` performs one iteration."""

    cfg: Config
    seed: int
    rng: np.random.Generator
    model: SkillModel = field(init=False)
    iteration: int = 0
    env_steps: int = 0
    eval_env_steps: int = 0  # spent by the stopping rule's evaluations (not training)
    wall_seconds: float = 0.0

    def __post_init__(self) -> None:
        L = self.cfg.learner
        self.model = SkillModel(model_spec(self.cfg))
        m = self.model
        if m.spec.variant == "oracle":
            fix_oracle_embedding(m, list(self.cfg.pretrain_profiles))
        self.opt = torch.optim.Adam([*m.policy.parameters(), m.policy_log_std, *m.critic.parameters()], lr=L.lr)
        emb_params = [p for e in (m.task_embedding, m.hw_embedding) for p in e.parameters() if p.requires_grad]
        self.emb_opt = torch.optim.Adam(emb_params, lr=L.embedding_lr)
        self.q_opt = torch.optim.Adam(m.inference.parameters(), lr=L.inference_lr)
        tasks, hws = grid_slots(len(self.cfg.pretrain.tasks), len(self.cfg.pretrain.hardware), L.episodes_per_iter)
        self.grid_task, self.grid_hw = torch.from_numpy(tasks), torch.from_numpy(hws)
        self.task_idx, self.hw_idx = embedding_ids(m.spec, self.grid_task, self.grid_hw)  # embedding ids
        self.cell = self.grid_task * len(self.cfg.pretrain.hardware) + self.grid_hw
        profiles = self.cfg.pretrain_profiles
        self.batch = NavBatch(self.cfg, [profiles[h] for h in hws], rng=self.rng)
        self.env_task_ids = np.array(self.cfg.pretrain.tasks)[tasks]
        self.task_onehot = nn.functional.one_hot(self.grid_task, m.spec.grid_tasks).float()
        self.hw_onehot = nn.functional.one_hot(self.grid_hw, m.spec.grid_hardware).float()
        self.eval_pool = BatchPool(self.cfg)

    def state(self) -> dict[str, Any]:
        return {"optimizers": {"policy": self.opt.state_dict(), "embedding": self.emb_opt.state_dict(),
                               "inference": self.q_opt.state_dict()},
                "iteration": self.iteration, "env_steps": self.env_steps, "eval_env_steps": self.eval_env_steps,
                "wall_seconds": self.wall_seconds,
                "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()}}

    def load_state(self, payload: dict[str, Any]) -> None:
        self.model.load_state_dict(payload["model"])
        self.opt.load_state_dict(payload["optimizers"]["policy"])
        self.emb_opt.load_state_dict(payload["optimizers"]["embedding"])
        self.q_opt.load_state_dict(payload["optimizers"]["inference"])
        self.iteration, self.env_steps = payload["iteration"], payload["env_steps"]
        self.eval_env_steps = payload.get("eval_env_steps", 0)
        self.wall_seconds = payload["wall_seconds"]
        self.rng.bit_generator.state = payload["rng"]["numpy"]
        torch.set_rng_state(payload["rng"]["torch"])

    # ------------------------------------------------------------------ one iteration
    def iterate(self) -> dict[str, Any]:
        L, m = self.cfg.learner, self.model
        start = time.perf_counter()
        self.iteration += 1
        # Parameters first: a NaN weight would otherwise surface as a ValueError from
        # torch.distributions' argument checks instead of this guard's message.
        check_finite(self.iteration, **{f"parameter {k}": p.detach() for k, p in m.named_parameters()})
        z, z_logp_old = sample_latents(m.task_embedding, m.hw_embedding, self.task_idx, self.hw_idx)
        ro = run_episodes(m, self.batch, self.env_task_ids, z)
        self.env_steps += ro.env_steps
        check_finite(self.iteration, observation=ro.obs, reward=ro.rewards)
        t_update = time.perf_counter()

        T, B = ro.rewards.shape
        z_steps = z.expand(T, B, -1)
        with torch.no_grad():
            lo, hi = L.log_q_clip
            log_q = m.inference_dist(ro.q_input).log_prob(z_steps).sum(-1).clamp(lo, hi)
            shaped = ro.rewards + L.alpha2 * log_q
            time_frac = (torch.arange(T, dtype=torch.float32) / T)[:, None, None].expand(T, B, 1)
            heading = torch.from_numpy(ro.true_heading[:-1]).float() if m.spec.critic_heading else None
            crit_in = critic_input(torch.from_numpy(ro.true_xy[:-1]).float(), time_frac,
                                   self.task_onehot.expand(T, B, -1), self.hw_onehot.expand(T, B, -1), z_steps,
                                   heading)
            values = m.value(crit_in)
        adv, returns = gae(shaped, values, L.gamma, L.gae_lambda)
        if L.advantage_norm == "cell":
            adv = normalise_within_groups(adv.T, self.cell).T  # (B, T) rows grouped by cell

        progress = min(1.0, self.env_steps / L.max_env_steps)
        for group in self.opt.param_groups:  # linear annealing (constant when the fraction is 1)
            group["lr"] = L.lr * (1.0 - (1.0 - L.lr_final_fraction) * progress)
        stats = self._ppo_update(ro, z_steps, crit_in, adv, returns)
        stats["lr"] = self.opt.param_groups[0]["lr"]
        stats.update(self._embedding_update(z, z_logp_old, shaped.sum(0)))
        stats.update(self._inference_update(ro, z_steps))
        check_finite(self.iteration, **{k: v for k, v in stats.items() if k.endswith("loss")})

        done = time.perf_counter()
        self.wall_seconds += done - start
        return self._log_row(ro, stats, sim=ro.sim_seconds + ro.policy_seconds, update=done - t_update)

    def _ppo_update(self, ro: Rollout, z, crit_in, adv, returns) -> dict[str, float]:
        L, m = self.cfg.learner, self.model
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731
        obs, act, logp_old, zf, cin = flat(ro.obs), flat(ro.actions), flat(ro.logp), flat(z), flat(crit_in)
        advf, retf = flat(adv), flat(returns)
        n = obs.shape[0]
        mb = min(L.minibatch, n)
        for _ in range(L.epochs):
            for idx in torch.randperm(n).split(mb):
                dist = m.action_dist(obs[idx], zf[idx])  # the z actually used, never its mean
                logp = dist.log_prob(act[idx]).sum(-1)
                a = advf[idx]
                if L.advantage_norm == "batch":
                    a = (a - a.mean()) / (a.std() + 1e-8)
                ratio = torch.exp(logp - logp_old[idx])
                pg_loss = -torch.min(ratio * a, ratio.clamp(1 - L.clip, 1 + L.clip) * a).mean()
                v_loss = ((m.value(cin[idx]) - retf[idx]) ** 2).mean()
                entropy = dist.entropy().sum(-1).mean()
                loss = pg_loss + VALUE_COEF * v_loss - L.alpha3 * entropy
                check_finite(self.iteration, ppo_loss=loss.detach())
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], L.max_grad_norm)
                self.opt.step()
                check_finite(self.iteration, **{f"parameter {k}": p.detach() for k, p in m.policy.named_parameters()})
        return {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(), "policy_entropy": entropy.item(),
                "policy_std": m.policy_log_std.exp().mean().item()}

    def _embedding_update(self, z, z_logp_old, episode_return) -> dict[str, float]:
        L, m = self.cfg.learner, self.model
        adv = normalise_within_groups(episode_return, self.cell)
        for _ in range(L.epochs):
            loss = embedding_loss(m.task_embedding, m.hw_embedding, self.task_idx, self.hw_idx, z,
                                  z_logp_old, adv, L.clip, L.alpha1)
            self.emb_opt.zero_grad()
            loss.backward()
            self.emb_opt.step()
        return {"embedding_loss": loss.item()}

    def _inference_update(self, ro: Rollout, z_steps) -> dict[str, Any]:
        L, m = self.cfg.learner, self.model
        q_in, target = ro.q_input.reshape(-1, ro.q_input.shape[-1]), z_steps.reshape(-1, z_steps.shape[-1])
        n = q_in.shape[0]
        for _ in range(L.inference_epochs):
            for idx in torch.randperm(n).split(min(L.minibatch, n)):
                loss = -m.inference_dist(q_in[idx]).log_prob(target[idx]).sum(-1).mean()
                self.q_opt.zero_grad()
                loss.backward()
                self.q_opt.step()
        with torch.no_grad():
            # R^2 at the last step of each episode, where q has seen the most history.
            pred = m.inference_dist(ro.q_input[-1]).mean
        dt = m.spec.z_task_dim
        return {"inference_loss": loss.item(), "inference_r2_task": r_squared(pred[:, :dt], z_steps[-1, :, :dt]),
                "inference_r2_hw": r_squared(pred[:, dt:], z_steps[-1, :, dt:])}

    def _log_row(self, ro: Rollout, stats: dict[str, Any], sim: float, update: float) -> dict[str, Any]:
        m = self.model
        row: dict[str, Any] = {"iteration": self.iteration, "env_steps": self.env_steps,
                               "wall_seconds": round(self.wall_seconds, 3), "sim_seconds": round(sim, 3),
                               "update_seconds": round(update, 3)}
        succ = torch.from_numpy(ro.success.astype(np.float32))
        for c in range(int(self.cell.max()) + 1):
            t, h = divmod(c, m.spec.grid_hardware)
            row[f"train_success_t{t}_h{h}"] = round(float(succ[self.cell == c].mean()), 4)
        row["train_success_mean"] = round(float(succ.mean()), 4)
        row.update({k: round(v, 6) for k, v in stats.items()})
        for name, emb in (("task", m.task_embedding), ("hw", m.hw_embedding)):
            for i in range(emb.mean.shape[0]):
                for d in range(emb.mean.shape[1]):
                    row[f"{name}{i}_mean{d}"] = round(emb.mean[i, d].item(), 5)
                    row[f"{name}{i}_std{d}"] = round(emb.log_std[i, d].exp().item(), 5)
        return row

    def evaluate(self, episodes: int, seed: int, cells: np.ndarray | None = None) -> np.ndarray:
        """Success rates (tasks x hardware) with mean latents and deterministic actions.

        ``cells``: a boolean (tasks x hardware) mask; only those cells are run (the others
        are NaN). Evaluation episodes are counted in ``eval_env_steps``.
        """
        tasks, profiles = list(self.cfg.pretrain.tasks), list(self.cfg.pretrain_profiles)
        latents = cell_latents(self.model, len(tasks))
        T = self.batch.episode_length
        if cells is None:
            res = evaluate_cells(self.model, self.cfg, tasks, profiles, latents, episodes, seed, pool=self.eval_pool)
            self.eval_env_steps += res.success.size * T
            return res.success.mean(-1)
        rates = np.full(cells.shape, np.nan)
        for j in np.flatnonzero(cells.any(0)):  # one call per profile, for its selected tasks
            rows = np.flatnonzero(cells[:, j])
            res = evaluate_cells(self.model, self.cfg, [tasks[i] for i in rows], [profiles[j]],
                                 latents[rows][:, [j]], episodes, seed=seed * 1000 + int(j), pool=self.eval_pool)
            rates[rows, j] = res.success[:, 0].mean(-1)
            self.eval_env_steps += res.success.size * T
        return rates

    def close(self) -> None:
        self.batch.close()
        self.eval_pool.close()


def stopping_check(trainer: Trainer, seed: int) -> dict[str, Any]:
    """Is every pretraining cell at the success target? Two stages, both on fresh episodes.

    1. Screen every cell on ``eval_episodes``. A cell at >= target + margin passes.
    2. If no cell is below target - margin, the cells in between are run for another
       ``eval_confirm_episodes`` and pass when the pooled rate is >= target + margin / 2.

    Why: one threshold on few episodes gets stricter the more cells there are. With 64 cells at
    a true 0.975, some cell falls below 0.97 on 100 episodes in nearly every evaluation, so a
    large grid kept training long after it was solved. The second stage measures only the
    doubtful cells, on as many episodes as the final evaluation uses (100 + 400 = 500).
    """
    L = trainer.cfg.learner
    target, margin = L.success_target, L.eval_margin
    screen = trainer.evaluate(L.eval_episodes, seed)
    out: dict[str, Any] = {"eval_success_min": round(float(screen.min()), 4),
                           "eval_success_mean": round(float(screen.mean()), 4)}
    doubtful = screen < min(1.0, target + margin)
    solved = not doubtful.any()
    if not solved and L.eval_confirm_episodes and screen.min() >= target - margin:
        more = trainer.evaluate(L.eval_confirm_episodes, seed + 1, cells=doubtful)
        n0, n1 = L.eval_episodes, L.eval_confirm_episodes
        pooled = (screen[doubtful] * n0 + more[doubtful] * n1) / (n0 + n1)
        out["eval_confirmed_cells"] = int(doubtful.sum())
        out["eval_confirmed_min"] = round(float(pooled.min()), 4)
        solved = bool(pooled.min() >= min(1.0, target + margin / 2))
    out["solved"] = solved
    out["eval_env_steps"] = trainer.eval_env_steps
    return out


def train(trainer: Trainer, on_iteration: Callable[[dict[str, Any], Trainer], None] | None = None) -> dict[str, Any]:
    """Iterate until every cell reaches the target (``stopping_check``) or the env-step budget ends."""
    L = trainer.cfg.learner
    row: dict[str, Any] = {}
    while trainer.env_steps < L.max_env_steps:
        row = trainer.iterate()
        if trainer.iteration % L.eval_every == 0 and row["train_success_mean"] >= L.eval_min_train_success:
            row.update(stopping_check(trainer, seed=trainer.seed * 100_003 + trainer.iteration))
        if on_iteration is not None:
            on_iteration(row, trainer)
        if row.get("solved"):
            break
    return row
