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
7. log metrics (``metrics.iteration_row``); callbacks see every row: the stopping rule
   (learn/stopping.py: every ``eval_every`` iterations, evaluate with mean latents and
   deterministic actions, stop when every cell reaches the target) always runs first, then
   the caller's (e.g. the pipeline's metrics and checkpoint writer).

With ``learner.policy_lag: 1`` step 2 gives the rollout acted with the weights before the last
update, while the next one starts beside this update (learn/lagged.py), and steps 4-5 clip
against the policy as the update starts, weighted by pi_proximal / pi_behaviour (decoupled PPO).

Steps 4-6 touch disjoint parameters: when a core is idle during the update (a physics worker
waits for the next rollout), the critic's backward pass and steps 5-6 run in threads beside the
policy's pass (``Trainer._update_threads``). Every pass's permutation is drawn first, in the
serial order, so the numbers are bit-identical either way (tests/test_learner.py).

Who owns what: :class:`TrainingGrid` (learn/grid.py) is the batch layout (slot -> cell, ids, one-hots, env);
:class:`Trainer` holds model and optimizers and performs the three updates; :func:`train` is
the loop. The fine-tuning baseline (adapt/finetune.py) is a Trainer with another model and a
one-cell grid.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent import futures
from typing import Any

import numpy as np
import torch
from torch import nn

from bullet_transfer.config import Config
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch, observation_size
from bullet_transfer.learn.adam import Adam
from bullet_transfer.learn.evaluate import BatchPool, ProfileJob, evaluate_cells, evaluate_jobs
from bullet_transfer.learn.grid import TrainingGrid, grid_slots
from bullet_transfer.learn.lagged import LaggedRollouts, proximal
from bullet_transfer.learn.latents import cell_latents, fix_oracle_embedding, spec_for_variant
from bullet_transfer.learn.losses import (NonFiniteError, check_finite, clipped_surrogate, embedding_loss, gae,
                                          normalise_within_groups, r_squared, sample_latents)
from bullet_transfer.learn.metrics import iteration_row
from bullet_transfer.learn.networks import ModelSpec, SkillModel, critic_input
from bullet_transfer.learn.rollout import Rollout, run_episodes
from bullet_transfer.learn.stopping import StoppingRule
from bullet_transfer.sim import parallel

__all__ = ["Callback", "NonFiniteError", "Trainer", "TrainingGrid", "grid_slots", "model_spec",
           "pretraining_model", "train"]

# A callback sees every iteration's metrics row (and may add to it); True stops training.
Callback = Callable[[dict[str, Any], "Trainer"], "bool | None"]


def model_spec(cfg: Config) -> ModelSpec:
    L = cfg.learner
    return spec_for_variant(L.variant, observation_size(cfg.observation_window), len(cfg.pretrain.tasks),
                            len(cfg.pretrain.hardware), L.z_task_dim, L.z_hw_dim, hidden=L.hidden,
                            inference_window=min(L.inference_window, cfg.observation_window),
                            init_log_std=L.init_log_std, embedding_init_spread=L.embedding_init_spread,
                            embedding_init_std=L.embedding_init_std, position_scale=L.position_scale,
                            hw_min_std=L.hw_embedding_min_std,
                            critic_heading=any(p.drive == "differential" for p in cfg.pretrain_profiles))


def pretraining_model(cfg: Config) -> SkillModel:
    """A fresh model for the config's grid (oracle: hardware means fixed to the true biases)."""
    model = SkillModel(model_spec(cfg))
    if model.spec.variant == "oracle":
        fix_oracle_embedding(model, list(cfg.pretrain_profiles))
    return model


class Trainer:
    """State of one training run; ``iterate()`` performs one iteration.

    ``model`` and ``grid`` default to pretraining on the config's grid; the fine-tuning
    baseline passes its own. Optimizers cover whatever parameters require gradients.
    """

    def __init__(self, cfg: Config, seed: int, rng: np.random.Generator, model: SkillModel | None = None,
                 grid: TrainingGrid | None = None):
        L = cfg.learner
        self.cfg, self.seed, self.rng = cfg, seed, rng
        self.model = m = model if model is not None else pretraining_model(cfg)
        self.opt = Adam([*m.policy.parameters(), m.policy_log_std, *m.critic.parameters()], lr=L.lr)
        emb_params = [p for e in (m.task_embedding, m.hw_embedding) for p in e.parameters() if p.requires_grad]
        self.emb_opt = Adam(emb_params, lr=L.embedding_lr)
        self.q_opt = Adam(m.inference.parameters(), lr=L.inference_lr)
        self.grid = grid if grid is not None else TrainingGrid.pretraining(cfg, m.spec, rng)
        # Pretraining only: the fine-tuning baseline's one-cell grid stays on-policy.
        self.lag = LaggedRollouts(cfg, m.spec, seed, self.grid) if L.policy_lag and grid is None else None
        self.eval_pool: BatchPool | None = None  # made on the first stopping-rule evaluation
        # Threads for the update's parts that share nothing (_update_threads); None: used when a
        # core is idle during the update. The numbers are the same either way.
        self.update_threads: bool | None = None
        self._threads: futures.ThreadPoolExecutor | None = None
        self.iteration = self.env_steps = 0
        self.eval_env_steps = 0  # spent by the stopping rule's evaluations (not training)
        self.wall_seconds = 0.0

    def state(self) -> dict[str, Any]:
        return {"optimizers": {"policy": self.opt.state_dict(), "embedding": self.emb_opt.state_dict(),
                               "inference": self.q_opt.state_dict()},
                "iteration": self.iteration, "env_steps": self.env_steps, "eval_env_steps": self.eval_env_steps,
                "wall_seconds": self.wall_seconds,
                "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
                **({"lagged_rollout": self.lag.state()} if self.lag is not None else {})}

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
        if self.lag is not None:
            self.lag.load_state(payload.get("lagged_rollout"))

    # ------------------------------------------------------------------ one iteration
    def iterate(self) -> dict[str, Any]:
        L, m, g = self.cfg.learner, self.model, self.grid
        start = time.perf_counter()
        self.iteration += 1
        # Parameters first: a NaN weight would otherwise surface as a ValueError from
        # torch.distributions' argument checks instead of this guard's message.
        check_finite(self.iteration, **{f"parameter {k}": p.detach() for k, p in m.named_parameters()})
        step_weight = z_weight = None  # on-policy: no importance weights
        if self.lag is None:
            z, z_logp_old = sample_latents(m.task_embedding, m.hw_embedding, g.task_idx, g.hw_idx)
            ro = run_episodes(m, g.batch, g.env_task_ids, z)
        else:  # acted with the weights before the last update; the next one acts beside this update
            lagged = self.lag.take(m)
            self.lag.launch(m)
            z, (ro, step_weight, z_logp_old, z_weight) = lagged.z, proximal(m, lagged, g.task_idx, g.hw_idx)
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
                                   g.task_onehot.expand(T, B, -1), g.hw_onehot.expand(T, B, -1), z_steps,
                                   heading, position_scale=m.spec.position_scale)
            values = m.value(crit_in)
        adv, returns = gae(shaped, values, L.gamma, L.gae_lambda)
        if L.advantage_norm == "cell":
            adv = normalise_within_groups(adv.T, g.cell).T  # (B, T) rows grouped by cell

        progress = min(1.0, self.env_steps / L.max_env_steps)
        for group in self.opt.param_groups:  # linear annealing (constant when the fraction is 1)
            group["lr"] = L.lr * (1.0 - (1.0 - L.lr_final_fraction) * progress)
        # The permutations of every pass, drawn here in the order the passes have always drawn
        # them (PPO's, then q's): the inference fit and the embeddings' step then need no shared
        # generator and may run beside PPO's step (their parameters and inputs are their own).
        n = T * B
        ppo_order = [torch.randperm(n) for _ in range(L.epochs)]
        q_order = [torch.randperm(n) for _ in range(L.inference_epochs)]
        side = lambda: {**self._embedding_update(z, z_logp_old, shaped.sum(0), z_weight),  # noqa: E731
                        **self._inference_update(ro, z_steps, q_order)}
        threads = self._update_threads()
        aside = threads.submit(side) if threads is not None else None
        try:
            stats = self._ppo_update(ro, z_steps, crit_in, adv, returns, ppo_order, step_weight, threads)
        finally:
            if aside is not None:  # never left changing the model after an error here
                futures.wait([aside])
        stats["lr"] = self.opt.param_groups[0]["lr"]
        stats.update(aside.result() if aside is not None else side())
        check_finite(self.iteration, **{k: v for k, v in stats.items() if k.endswith("loss")})

        done = time.perf_counter()
        self.wall_seconds += done - start
        return iteration_row(self, ro, stats, sim=ro.sim_seconds + ro.policy_seconds, update=done - t_update)

    def _ppo_update(self, ro: Rollout, z, crit_in, adv, returns, order, weight=None,
                    threads: futures.Executor | None = None) -> dict[str, float]:
        """PPO's passes over the minibatches of ``order``. The critic's loss has parameters of its
        own, so its backward pass runs apart from the policy's (in ``threads`` when given): the
        gradients are those of the summed loss, bit for bit, and one clipped step takes both."""
        L, m = self.cfg.learner, self.model
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731
        obs, act, logp_old, zf, cin = flat(ro.obs), flat(ro.actions), flat(ro.logp), flat(z), flat(crit_in)
        advf, retf = flat(adv), flat(returns)
        n = obs.shape[0]
        mb = min(L.minibatch, n)
        params = [p for g in self.opt.param_groups for p in g["params"]]

        def critic_step(idx) -> torch.Tensor:
            v_loss = ((m.value(cin[idx]) - retf[idx]) ** 2).mean()
            (L.value_coef * v_loss).backward()
            return v_loss

        for perm in order:
            for idx in perm.split(mb):
                self.opt.zero_grad()
                critic = threads.submit(critic_step, idx) if threads is not None else None
                try:
                    dist = m.action_dist(obs[idx], zf[idx])  # the z actually used, never its mean
                    logp = dist.log_prob(act[idx]).sum(-1)
                    a = advf[idx]
                    if L.advantage_norm == "batch":
                        a = (a - a.mean()) / (a.std() + 1e-8)
                    ratio = torch.exp(logp - logp_old[idx])
                    surrogate = clipped_surrogate(ratio, a, L.clip)
                    if weight is not None:  # a lagged rollout: pi_proximal / pi_behaviour, truncated
                        surrogate = surrogate * weight.reshape(-1)[idx]
                    pg_loss = -surrogate.mean()
                    entropy = dist.entropy().sum(-1).mean()
                    (pg_loss - L.alpha3 * entropy).backward()
                finally:
                    if critic is not None:
                        futures.wait([critic])
                v_loss = critic.result() if critic is not None else critic_step(idx)
                nn.utils.clip_grad_norm_(params, L.max_grad_norm)
                self.opt.step()
        loss = pg_loss + L.value_coef * v_loss - L.alpha3 * entropy
        # Once per update, not per minibatch: a non-finite loss or step leaves the weights
        # non-finite, so the last minibatch shows it, and nothing is written before this check.
        check_finite(self.iteration, ppo_loss=loss.detach(),
                     **{f"parameter {k}": p.detach() for k, p in m.policy.named_parameters()})
        return {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(), "policy_entropy": entropy.item(),
                "policy_std": m.policy_log_std.exp().mean().item()}

    def _embedding_update(self, z, z_logp_old, episode_return, weight=None) -> dict[str, float]:
        L, m = self.cfg.learner, self.model
        adv = normalise_within_groups(episode_return, self.grid.cell)
        if weight is not None:  # a lagged rollout's latents: p_proximal / p_behaviour, truncated
            adv = adv * weight
        for _ in range(L.epochs):
            loss = embedding_loss(m.task_embedding, m.hw_embedding, self.grid.task_idx, self.grid.hw_idx, z,
                                  z_logp_old, adv, L.clip, L.alpha1)
            self.emb_opt.zero_grad()
            loss.backward()
            self.emb_opt.step()
        return {"embedding_loss": loss.item()}

    def _inference_update(self, ro: Rollout, z_steps, order) -> dict[str, Any]:
        L, m = self.cfg.learner, self.model
        q_in, target = ro.q_input.reshape(-1, ro.q_input.shape[-1]), z_steps.reshape(-1, z_steps.shape[-1])
        n = q_in.shape[0]
        for perm in order:
            for idx in perm.split(min(L.minibatch, n)):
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

    def evaluate(self, episodes: int, seed: int, cells: np.ndarray | None = None) -> np.ndarray:
        """Success rates (tasks x hardware) with mean latents and deterministic actions.

        ``cells``: a boolean (tasks x hardware) mask; only those cells are run (the others
        are NaN). Evaluation episodes are counted in ``eval_env_steps``.
        """
        tasks, profiles = list(self.cfg.pretrain.tasks), list(self.cfg.pretrain_profiles)
        latents = cell_latents(self.model, len(tasks))
        T = self.grid.batch.episode_length
        if cells is None:
            res = evaluate_cells(self.model, self.cfg, tasks, profiles, latents, episodes, seed, pool=self._eval_pool())
            self.eval_env_steps += res.success.size * T
            return res.success.mean(-1)
        rates = np.full(cells.shape, np.nan)
        cols = np.flatnonzero(cells.any(0))  # one job per profile, for its selected tasks
        rows = [np.flatnonzero(cells[:, j]) for j in cols]
        jobs = [ProfileJob(tuple(tasks[i] for i in r), profiles[j], latents[r, j].numpy(), episodes,
                           seeds.profile_stream(seeds.cell_subset(seed, int(j)), 0)) for j, r in zip(cols, rows)]
        for j, r, res in zip(cols, rows, evaluate_jobs(self.model, self.cfg, jobs, pool=self._eval_pool())):
            rates[r, j] = res.success.mean(-1)
            self.eval_env_steps += res.success.size * T
        return rates

    def _update_threads(self) -> futures.ThreadPoolExecutor | None:
        """Two threads for the critic's backward pass and for q's fit and the embeddings' step,
        beside the policy's pass here, when a core is idle during the update (a physics worker
        waits for the next rollout; a lagged rollout would run there instead). Threads, not
        processes: the model is shared, and torch releases the GIL inside each operation."""
        use = self.update_threads
        if use is None:
            use = self.lag is None and parallel.physics_workers() > 0
        if not use:
            return None
        if self._threads is None:
            self._threads = futures.ThreadPoolExecutor(2, thread_name_prefix="update")
        return self._threads

    def _eval_pool(self) -> BatchPool:
        if self.eval_pool is None:
            self.eval_pool = BatchPool(self.cfg)
        return self.eval_pool

    def renew_batch(self) -> None:
        """Build the training batch anew, as a resumed pretraining does: after the physics
        workers' setting changed (sim/parallel.py), its worlds are placed by the new one. Every
        iteration resets every robot and draws from ``self.rng`` alone, so no number changes."""
        old = self.grid.batch
        old.close()  # first: the new batch takes over its closed worlds (sim/world_pool.py)
        self.grid.batch = NavBatch(self.cfg, old.profiles, rng=self.rng)

    def close(self) -> None:
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None
        if self.lag is not None:
            self.lag.close()
        self.grid.batch.close()
        if self.eval_pool is not None:
            self.eval_pool.close()


def train(trainer: Trainer, callbacks: Sequence[Callback] = ()) -> dict[str, Any]:
    """Iterate until a callback says stop or the env-step budget ends; returns the last row.
    The stopping rule (every cell at the target, learn/stopping.py) runs before ``callbacks``,
    so they see its evaluation in the row."""
    rules = [StoppingRule(), *callbacks]
    row: dict[str, Any] = {}
    while trainer.env_steps < trainer.cfg.learner.max_env_steps:
        row = trainer.iterate()
        stop = [bool(rule(row, trainer)) for rule in rules]
        if any(stop):
            break
    return row
