"""The paper's transfer (``transfer.adapter: none``): train only a NEW embedding p_rho(z_e | e)
on one task.

Every pretrained network (policy, inference, critic, both embeddings) is frozen; the only
trainable parameters are p_rho's mean and log-std. Each iteration runs B episodes on the new
robot: ``transfer.probe_episodes`` of them act with p_rho's mean (their success is the
stopping test), the others sample z_e ~ p_rho and give the episode-level clipped policy
gradient (the same ``embedding_loss`` as in pretraining). Every env step on the new robot
counts toward the budget, probes included. Identification without training: search.py, online.py.
"""

from __future__ import annotations

import numpy as np
import torch

from bullet_transfer.adapt.base import Adaptation, AdaptContext
from bullet_transfer.adapt.probe import ProbeBudget, new_embedding
from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.learn.adam import Adam
from bullet_transfer.learn.latents import grid_task_index, task_latent
from bullet_transfer.learn.losses import embedding_loss, normalised_returns
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.rollout import run_episodes


class PaperAdapter:
    """p_rho alone, by the paper's episode-level policy gradient."""

    needs_estimator = False
    freezes_pretrained = True

    def adapt(self, ctx: AdaptContext) -> Adaptation:
        """Torch draws from its own stream seeded with ``ctx.seed`` (the caller's torch generator
        state is restored afterwards)."""
        with torch.random.fork_rng():
            torch.manual_seed(ctx.seed)
            return _adapt(ctx)


def transfer(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int, seed: int,
             progress=None) -> Adaptation:
    """Train p_rho for ``profile`` on ``task`` (the paper's transfer, outside a run folder)."""
    return PaperAdapter().adapt(AdaptContext(model, cfg, profile, task, seed, progress=progress))


def _adapt(ctx: AdaptContext) -> Adaptation:
    model, cfg, profile, task = ctx.model, ctx.cfg, ctx.profile, ctx.task
    tc, L = cfg.transfer, cfg.learner
    probe = tc.probe_episodes
    model.requires_grad_(False)
    emb = new_embedding(model, profile, grid_task_index(cfg, task), cfg.pretrain_profiles, tc.init_std_floor)
    # Without a learnable hardware latent (oracle: the bias is given; no_hardware: there is
    # none) transfer is only the probe evaluation of the first iteration.
    trainable = model.spec.variant not in ("oracle", "no_hardware")
    opt = Adam(emb.parameters(), lr=tc.embedding_lr) if trainable else None
    n = tc.episodes_per_iter + probe
    batch = ctx.make_batch(n, np.random.default_rng(seeds.transfer_rollouts(ctx.seed)))
    zt = task_latent(model, cfg, task, n)
    ids = torch.zeros(n - probe, dtype=torch.long)
    budget, solved = ProbeBudget(ctx), False
    try:
        while budget.fits(n):
            with torch.no_grad():
                dist = emb.dist(ids)
                ze = torch.cat([emb.mean.expand(probe, -1), dist.sample()])
                old_logp = dist.log_prob(ze[probe:]).sum(-1)
            ro = run_episodes(model, batch, np.full(n, task), torch.cat([zt, ze], -1), deterministic=True)
            budget.spend(ro.env_steps)
            probe_success = float(ro.success[:probe].mean())
            adv = normalised_returns(ro.rewards[:, probe:].sum(0))
            z_full = torch.cat([zt[probe:], ze[probe:]], -1)
            for _ in range(tc.embedding_epochs if trainable else 0):
                loss = embedding_loss(None, emb, ids, ids, z_full, old_logp, adv, L.clip, L.alpha1)
                opt.zero_grad()
                loss.backward()
                opt.step()
            budget.record({"iteration": len(budget.history) + 1, "env_steps": budget.steps,
                           "probe_success": probe_success, "sample_success": float(ro.success[probe:].mean()),
                           **{f"z_e{d}": emb.mean[0, d].item() for d in range(emb.mean.shape[1])},
                           **{f"z_e_std{d}": emb.log_std[0, d].exp().item() for d in range(emb.mean.shape[1])}})
            if budget.reached(probe_success) or not trainable:
                solved = probe_success >= L.success_target
                break
    finally:
        batch.close()
    return Adaptation(emb, budget.steps, solved, history=budget.history)
