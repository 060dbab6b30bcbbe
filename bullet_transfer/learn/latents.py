"""How a (task, hardware) cell maps to embedding ids and latents, for every model variant.

- ``separate`` (the method): z = [z_t ; z_e] from a task embedding and a hardware embedding.
- ``combined`` (Hausman et al. 2018): one embedding per (task, hardware) pair; z_t is empty
  and "z_e" carries the cell, so a new robot trained on one task has no latent for the others.
- ``no_hardware``: only the task embedding; one policy must cope with every sensor.
- ``oracle``: z_e is the TRUE sensor bias (fixed, not learned): an upper bound on transfer.

Everything else (rollouts, PPO, transfer, evaluation) works on full latents z and ids, so the
variants share all of it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.learn.networks import LOG_STD_MIN, ModelSpec, SkillModel

def spec_for_variant(variant: str, obs_size: int, n_tasks: int, n_hw: int, z_task_dim: int, z_hw_dim: int,
                     **kw) -> ModelSpec:
    if variant == "combined":
        return ModelSpec(obs_size, 1, n_tasks * n_hw, 0, z_task_dim + z_hw_dim, variant=variant,
                         grid_tasks=n_tasks, grid_hardware=n_hw, **kw)
    if variant == "no_hardware":
        return ModelSpec(obs_size, n_tasks, 1, z_task_dim, 0, variant=variant,
                         grid_tasks=n_tasks, grid_hardware=n_hw, **kw)
    if variant == "oracle":
        return ModelSpec(obs_size, n_tasks, n_hw, z_task_dim, 2, variant=variant,
                         grid_tasks=n_tasks, grid_hardware=n_hw, **kw)
    return ModelSpec(obs_size, n_tasks, n_hw, z_task_dim, z_hw_dim, variant="separate",
                     grid_tasks=n_tasks, grid_hardware=n_hw, **kw)


def embedding_ids(spec: ModelSpec, task_i: torch.Tensor, hw_j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Grid positions (task index, hardware index) -> (task embedding id, hw embedding id)."""
    if spec.variant == "combined":
        return torch.zeros_like(task_i), task_i * spec.grid_hardware + hw_j
    if spec.variant == "no_hardware":
        return task_i, torch.zeros_like(hw_j)
    return task_i, hw_j


def oracle_latent(profile: HardwareProfile) -> torch.Tensor:
    return torch.tensor(profile.sensor.bias, dtype=torch.float32)


def fix_oracle_embedding(model: SkillModel, profiles: list[HardwareProfile]) -> None:
    """Set the hardware means to the true biases with the smallest std, and freeze them."""
    with torch.no_grad():
        model.hw_embedding.mean.copy_(torch.stack([oracle_latent(p) for p in profiles]))
        model.hw_embedding.log_std.fill_(LOG_STD_MIN)
    model.hw_embedding.requires_grad_(False)


def cell_latents(model: SkillModel, n_tasks: int, hw_latents: torch.Tensor | None = None) -> torch.Tensor:
    """Mean latents (T, E, z_dim) for grid tasks 0..T-1 and either the pretrained hardware
    (``hw_latents=None``) or the given new hardware latents (E, z_hw_dim)."""
    spec = model.spec
    t_mean = model.task_embedding.mean.detach()
    h_mean = model.hw_embedding.mean.detach()
    if hw_latents is None:
        E = spec.grid_hardware
        t = torch.arange(n_tasks).repeat_interleave(E)
        h = torch.arange(E).repeat(n_tasks)
        ti, hi = embedding_ids(spec, t, h)
        return torch.cat([t_mean[ti], h_mean[hi]], -1).reshape(n_tasks, E, -1)
    E = hw_latents.shape[0]
    ti, _ = embedding_ids(spec, torch.arange(n_tasks), torch.zeros(n_tasks, dtype=torch.long))
    zt = t_mean[ti][:, None].expand(n_tasks, E, -1)
    return torch.cat([zt, hw_latents[None].expand(n_tasks, E, -1)], -1)


def grid_task_index(cfg: Config, task: int) -> int:
    """Config task index -> position in the pretraining grid (the task embedding id)."""
    return list(cfg.pretrain.tasks).index(task)


def task_latent(model: SkillModel, cfg: Config, task: int, n: int) -> torch.Tensor:
    """The mean z_t of config task ``task``, repeated for ``n`` slots."""
    ti, _ = embedding_ids(model.spec, torch.tensor([grid_task_index(cfg, task)]), torch.tensor([0]))
    return model.task_embedding.mean.detach()[ti[0]].expand(n, -1)


def same_drive_rows(latents: torch.Tensor, pretrained: Sequence[HardwareProfile],
                    profile: HardwareProfile) -> torch.Tensor:
    """The rows of per-profile ``latents`` (grid order) whose profile has ``profile``'s drive
    type; all rows when none has it."""
    same = [j for j, p in enumerate(pretrained) if p.drive == profile.drive]
    return latents[same] if same and len(pretrained) == latents.shape[0] else latents
