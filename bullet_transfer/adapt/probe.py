"""What every adapter shares: where a new p_rho starts, and the probe budget on the new robot
("probe until solved or out of budget": the paper's transfer, the calibration adapter and the
fine-tune-everything baseline all stop by it)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import torch

from bullet_transfer.adapt.base import AdaptContext
from bullet_transfer.config import HardwareProfile
from bullet_transfer.learn.latents import cell_latents, oracle_latent, same_drive_rows
from bullet_transfer.learn.networks import LOG_STD_MIN, GaussianEmbedding, SkillModel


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
            emb = blank_embedding(2)
            emb.mean.copy_(oracle_latent(profile)[None])
            emb.log_std.fill_(LOG_STD_MIN)
            return emb
        means = cell_latents(model, model.spec.grid_tasks)[task_pos, :, model.spec.z_task_dim:]
        if pretrained is not None:
            means = same_drive_rows(means, pretrained, profile)
        emb = blank_embedding(means.shape[1])
        emb.mean.copy_(means.mean(0, keepdim=True))
        many = means.shape[0] > 1 and means.shape[1] > 0  # no_hardware: a 0-dim latent
        spread = means.std(0, unbiased=False) if many else torch.ones(means.shape[1])
        emb.log_std.copy_(spread.clamp_min(std_floor).log()[None])
    return emb


def blank_embedding(dim: int) -> GaussianEmbedding:
    """One id, to be overwritten by the caller. Its constructor's random init is still drawn:
    the seeded torch stream that then samples z_e is the one every recorded run used."""
    return GaussianEmbedding(1, dim, init_log_std=0.0, init_scale=0.1)


class ProbeBudget:
    """Env steps spent on the new robot against ``transfer.max_env_steps`` (every step counts,
    probes included), the per-iteration history and the stopping test: the probes' success at
    ``learner.success_target`` after at least ``transfer.min_iterations`` iterations."""

    def __init__(self, ctx: AdaptContext, steps: int = 0):
        self.ctx = ctx
        self.limit = ctx.cfg.transfer.max_env_steps
        self.episode_length = ctx.cfg.episode_length
        self.steps = steps
        self.history: list[dict[str, Any]] = []

    def fits(self, episodes: int) -> bool:
        """Whether ``episodes`` more episodes stay within the budget."""
        return self.steps + episodes * self.episode_length <= self.limit

    def spend(self, env_steps: int) -> None:
        self.steps += env_steps

    def record(self, row: dict[str, Any]) -> dict[str, Any]:
        """A history row (also shown as progress)."""
        self.history.append(row)
        self.ctx.report(row)
        return row

    def reached(self, success: float, iterations: int | None = None) -> bool:
        """The stopping test after ``iterations`` (default: rows so far) probe iterations."""
        done = len(self.history) if iterations is None else iterations
        return success >= self.ctx.cfg.learner.success_target and done >= self.ctx.cfg.transfer.min_iterations


def numbered(name: str, values: Iterable[float]) -> dict[str, float]:
    """A vector as numbered history columns: name0, name1, ..."""
    return {f"{name}{i}": float(v) for i, v in enumerate(values)}
