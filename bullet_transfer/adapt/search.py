"""Identifying a new robot without gradient training, as success vs env steps spent on it:
``identify_by_inference`` (q's z_e estimate pooled over probe episodes, round by round) and
``identify_by_cem`` (a cross-entropy search over z_e on the transfer task's return), registered
as the identifiers ``q_pooling`` and ``cem``. Their settings are ``cfg.identification``."""

from __future__ import annotations

import math

import numpy as np
import torch

from bullet_transfer.adapt.base import AdaptContext, Estimate, Identification
from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import same_drive_rows, task_latent
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.rollout import run_episodes


def identify_by_inference(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int,
                          seed: int) -> list[tuple[int, torch.Tensor]]:
    """z_e from q, no gradient step: each round runs K probe episodes acting with the current
    estimate (first round: the centroid of the pretrained z_e of the same drive type) and takes q's z_e estimate at
    the last step of each episode (most history seen), averaged over the K episodes. Acting
    with the estimate moves the probes toward the behaviour q was trained on, so the estimate
    sharpens round by round. Returns (cumulative env steps, estimate) after each round."""
    ic = cfg.identification
    k = ic.inference_probes_per_round
    batch = NavBatch(cfg, [profile] * k, rng=np.random.default_rng(seeds.inference_probes(seed)))
    estimate = same_drive_rows(model.hw_embedding.mean.detach(), cfg.pretrain_profiles, profile).mean(0)
    zt = task_latent(model, cfg, task, k)
    out, steps = [], 0
    try:
        for _ in range(ic.inference_rounds):
            ro = run_episodes(model, batch, np.full(k, task), torch.cat([zt, estimate.expand(k, -1)], -1),
                              deterministic=True)
            steps += ro.env_steps
            with torch.no_grad():
                estimate = model.inference_dist(ro.q_input[-1]).mean[:, model.spec.z_task_dim:].mean(0)
            out.append((steps, estimate))
    finally:
        batch.close()
    return out


def identify_by_cem(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int,
                    seed: int) -> list[tuple[int, torch.Tensor]]:
    """Cross-entropy search over z_e on the task's mean return; returns (env steps, mean z_e)
    after each generation."""
    ic = cfg.identification
    population, episodes_per_candidate = ic.cem_population, ic.cem_episodes_per_candidate
    rng = np.random.default_rng(seeds.cem_candidates(seed))
    means = same_drive_rows(model.hw_embedding.mean.detach(), cfg.pretrain_profiles, profile)
    mu = means.mean(0).numpy().astype(np.float64)
    sigma = np.maximum(means.std(0, unbiased=False).numpy(), ic.cem_init_std_floor) * ic.cem_init_std_scale
    n = population * episodes_per_candidate
    batch = NavBatch(cfg, [profile] * n, rng=np.random.default_rng(seeds.cem_rollouts(seed)))
    zt = task_latent(model, cfg, task, n)
    out, steps = [], 0
    n_elite = max(1, math.ceil(ic.cem_elite_fraction * population))
    try:
        for _ in range(ic.cem_iterations):
            cand = mu + sigma * rng.standard_normal((population, len(mu)))
            ze = torch.from_numpy(np.repeat(cand, episodes_per_candidate, axis=0)).float()
            ro = run_episodes(model, batch, np.full(n, task), torch.cat([zt, ze], -1), deterministic=True)
            steps += ro.env_steps
            score = ro.rewards.sum(0).numpy().reshape(population, episodes_per_candidate).mean(1)
            elite = cand[np.argsort(score)[-n_elite:]]
            mu, sigma = elite.mean(0), np.maximum(elite.std(0), ic.cem_min_std)
            out.append((steps, torch.from_numpy(mu).float()))
    finally:
        batch.close()
    return out


class QPoolingIdentifier:
    """Identifier ``q_pooling``: q's z_e estimate pooled over probe episodes, round by round."""

    needs_estimator = False
    eval_seed_offset = 0
    label = "q pooling (last round)"

    def identify(self, ctx: AdaptContext) -> Identification:
        found = identify_by_inference(ctx.model, ctx.cfg, ctx.profile, ctx.task, ctx.seed)
        return Identification([Estimate(steps, z) for steps, z in found])


class CEMIdentifier:
    """Identifier ``cem``: a cross-entropy search over z_e on the training task's return."""

    needs_estimator = False
    eval_seed_offset = seeds.CEM_CURVE_OFFSET
    label = "CEM over z_e (last generation)"

    def identify(self, ctx: AdaptContext) -> Identification:
        found = identify_by_cem(ctx.model, ctx.cfg, ctx.profile, ctx.task, ctx.seed)
        return Identification([Estimate(steps, z) for steps, z in found])
