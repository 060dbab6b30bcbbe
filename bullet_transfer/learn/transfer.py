"""Transfer to a new hardware profile: train only a NEW embedding p_rho(z_e | e) on one task.

Every pretrained network (policy, inference, critic, both embeddings) is frozen; the only
trainable parameters are p_rho's mean and log-std. Each iteration runs B episodes on the new
robot: ``transfer.probe_episodes`` of them act with p_rho's mean (their success is the
stopping test), the others sample z_e ~ p_rho and give the episode-level clipped policy
gradient (the same ``embedding_loss`` as in pretraining). Every env step on the new robot
counts toward the budget, probes included. Identification without training: identify.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import cell_latents, embedding_ids, grid_task_index, oracle_latent
from bullet_transfer.learn.losses import embedding_loss
from bullet_transfer.learn.networks import LOG_STD_MIN, GaussianEmbedding, SkillModel
from bullet_transfer.learn.rollout import run_episodes


@dataclass
class TransferResult:
    embedding: GaussianEmbedding
    env_steps: int
    solved: bool
    history: list[dict[str, Any]] = field(default_factory=list)


def same_drive_rows(latents: torch.Tensor, pretrained: Sequence[HardwareProfile],
                    profile: HardwareProfile) -> torch.Tensor:
    """The rows of per-profile ``latents`` (grid order) whose profile has ``profile``'s drive
    type; all rows when none has it."""
    same = [j for j, p in enumerate(pretrained) if p.drive == profile.drive]
    return latents[same] if same and len(pretrained) == latents.shape[0] else latents


def new_embedding(model: SkillModel, profile: HardwareProfile, task_pos: int = 0,
                  pretrained: Sequence[HardwareProfile] | None = None,
                  std_floor: float = 0.05) -> GaussianEmbedding:
    """p_rho starts at the centroid of the pretrained hardware latents on the training task
    (grid position ``task_pos``), with their spread as its std, so its first samples explore
    the region the policy knows. ``pretrained`` (the grid's profiles, in grid order) narrows
    that to the profiles of the new robot's drive type: in a mixed grid the centroid of all
    of them lies between the drive types' clusters, where the policy drives neither robot
    well (measured: holo_new 0.16 success after transfer from there). For the method the
    latents do not depend on the task; for the combined-id baseline they are that task's
    cells. (Oracle: the true bias.)"""
    with torch.no_grad():
        if model.spec.variant == "oracle":
            emb = _blank_embedding(2)
            emb.mean.copy_(oracle_latent(profile)[None])
            emb.log_std.fill_(LOG_STD_MIN)
            return emb
        means = cell_latents(model, model.spec.grid_tasks)[task_pos, :, model.spec.z_task_dim:]
        if pretrained is not None:
            means = same_drive_rows(means, pretrained, profile)
        emb = _blank_embedding(means.shape[1])
        emb.mean.copy_(means.mean(0, keepdim=True))
        many = means.shape[0] > 1 and means.shape[1] > 0  # no_hardware: a 0-dim latent
        spread = means.std(0, unbiased=False) if many else torch.ones(means.shape[1])
        emb.log_std.copy_(spread.clamp_min(std_floor).log()[None])
    return emb


def _blank_embedding(dim: int) -> GaussianEmbedding:
    """One id, to be overwritten by the caller. Its constructor's random init is still drawn:
    the seeded torch stream that then samples z_e is the one every recorded run used."""
    return GaussianEmbedding(1, dim, init_log_std=0.0, init_scale=0.1)


def task_latent(model: SkillModel, cfg: Config, task: int, n: int) -> torch.Tensor:
    ti, _ = embedding_ids(model.spec, torch.tensor([grid_task_index(cfg, task)]), torch.tensor([0]))
    return model.task_embedding.mean.detach()[ti[0]].expand(n, -1)


def transfer(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int, seed: int,
             progress=None) -> TransferResult:
    """Train p_rho for ``profile`` on ``task``; torch draws from its own stream seeded with
    ``seed`` (the caller's torch generator state is restored afterwards)."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return _transfer(model, cfg, profile, task, seed, progress)


def _transfer(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int, seed: int,
              progress) -> TransferResult:
    tc, L = cfg.transfer, cfg.learner
    probe = tc.probe_episodes
    model.requires_grad_(False)
    emb = new_embedding(model, profile, grid_task_index(cfg, task), cfg.pretrain_profiles, tc.init_std_floor)
    # Without a learnable hardware latent (oracle: the bias is given; no_hardware: there is
    # none) transfer is only the probe evaluation of the first iteration.
    trainable = model.spec.variant not in ("oracle", "no_hardware")
    opt = torch.optim.Adam(emb.parameters(), lr=tc.embedding_lr) if trainable else None
    n = tc.episodes_per_iter + probe
    batch = NavBatch(cfg, [profile] * n, rng=np.random.default_rng(seeds.transfer_rollouts(seed)))
    zt = task_latent(model, cfg, task, n)
    ids = torch.zeros(n - probe, dtype=torch.long)
    result = TransferResult(emb, 0, False)
    try:
        while result.env_steps + n * batch.episode_length <= tc.max_env_steps:
            with torch.no_grad():
                dist = emb.dist(ids)
                ze = torch.cat([emb.mean.expand(probe, -1), dist.sample()])
                old_logp = dist.log_prob(ze[probe:]).sum(-1)
            ro = run_episodes(model, batch, np.full(n, task), torch.cat([zt, ze], -1), deterministic=True)
            result.env_steps += ro.env_steps
            probe_success = float(ro.success[:probe].mean())
            ret = ro.rewards[:, probe:].sum(0)
            adv = (ret - ret.mean()) / (ret.std(unbiased=False) + 1e-8)
            z_full = torch.cat([zt[probe:], ze[probe:]], -1)
            for _ in range(tc.embedding_epochs if trainable else 0):
                loss = embedding_loss(None, emb, ids, ids, z_full, old_logp, adv, L.clip, L.alpha1)
                opt.zero_grad()
                loss.backward()
                opt.step()
            row = {"iteration": len(result.history) + 1, "env_steps": result.env_steps,
                   "probe_success": probe_success, "sample_success": float(ro.success[probe:].mean()),
                   **{f"z_e{d}": emb.mean[0, d].item() for d in range(emb.mean.shape[1])},
                   **{f"z_e_std{d}": emb.log_std[0, d].exp().item() for d in range(emb.mean.shape[1])}}
            result.history.append(row)
            if progress is not None:
                progress(row)
            if (probe_success >= L.success_target and len(result.history) >= tc.min_iterations) or not trainable:
                result.solved = probe_success >= L.success_target
                break
    finally:
        batch.close()
    return result
