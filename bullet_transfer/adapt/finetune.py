"""The fine-tune-everything baseline (adapter ``finetune``): PPO on one cell (the transfer task
under the new hardware) starting from a pretrained model, every network trainable.

It is a :class:`~bullet_transfer.learn.ppo.Trainer` with another model and a one-cell grid:
the pretrained model plus a new hardware row (started where transfer starts p_rho) and a
fresh critic (the critic is not part of the skill).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from bullet_transfer.adapt.base import Adaptation, AdaptContext
from bullet_transfer.adapt.probe import ProbeBudget, new_embedding
from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.networks import GaussianEmbedding, SkillModel
from bullet_transfer.learn.ppo import Trainer, TrainingGrid


def finetune_model(cfg: Config, pretrained: SkillModel, profile: HardwareProfile | None = None) -> SkillModel:
    """The pretrained model with one more hardware row for the new robot (default: the
    transfer target), critic re-initialised."""
    src, E = pretrained, pretrained.spec.num_hardware
    profile = profile or cfg.profile(cfg.transfer.hardware)
    spec = dataclasses.replace(src.spec, num_hardware=E + 1, grid_hardware=E + 1)
    model = SkillModel(spec)
    state = {k: v for k, v in src.state_dict().items() if not k.startswith(("critic.", "hw_embedding."))}
    model.load_state_dict(state, strict=False)
    with torch.no_grad():
        row = new_embedding(src, profile, grid_task_index(cfg, cfg.transfer.task),
                            cfg.pretrain_profiles, cfg.transfer.init_std_floor)
        model.hw_embedding.mean.copy_(torch.cat([src.hw_embedding.mean, row.mean]))
        model.hw_embedding.log_std.copy_(torch.cat([src.hw_embedding.log_std, row.log_std]))
    model.requires_grad_(True)
    return model


def finetune_trainer(cfg: Config, seed: int, rng: np.random.Generator, pretrained: SkillModel,
                     profile: HardwareProfile | None = None) -> Trainer:
    """A Trainer whose every slot is (transfer task, new hardware), ``transfer.episodes_per_iter`` of them."""
    profile = profile or cfg.profile(cfg.transfer.hardware)
    model = finetune_model(cfg, pretrained, profile)
    n, new_hw = cfg.transfer.episodes_per_iter, model.spec.num_hardware - 1
    grid = TrainingGrid.build(cfg, model.spec, rng, np.full(n, grid_task_index(cfg, cfg.transfer.task)),
                              np.full(n, new_hw), np.zeros(n, dtype=np.int64),
                              [profile] * n)
    return Trainer(cfg, seed, rng, model=model, grid=grid)


def tune_until_solved(tuner: Trainer, ctx: AdaptContext) -> ProbeBudget:
    """Iterate until the training success reaches the target or the transfer budget
    (``transfer.max_env_steps``) would be exceeded; the tuned model is ``tuner.model``."""
    budget = ProbeBudget(ctx, tuner.env_steps)
    while budget.fits(tuner.grid.batch.n):
        row = budget.record(tuner.iterate())
        budget.steps = tuner.env_steps
        if row["train_success_mean"] >= ctx.cfg.learner.success_target:
            break
    return budget


class FinetuneAdapter:
    """Every network trained (a baseline: it does not keep the pretrained model frozen, so it is
    not a ``transfer.adapter``). Its Adaptation carries the tuned ``model``; z_e is the new row."""

    needs_estimator = False
    freezes_pretrained = False

    def adapt(self, ctx: AdaptContext, rng: np.random.Generator | None = None) -> Adaptation:
        """Torch draws from a stream seeded with ``ctx.seed``, the rollouts from ``rng``
        (default: one seeded with ``ctx.seed``)."""
        with torch.random.fork_rng():
            torch.manual_seed(ctx.seed)
            tuner = finetune_trainer(ctx.cfg, ctx.seed, np.random.default_rng(ctx.seed) if rng is None else rng,
                                     ctx.model, ctx.profile)
            try:
                budget = tune_until_solved(tuner, ctx)
            finally:
                tuner.close()
            model = tuner.model
            E = model.spec.num_hardware - 1
            emb = GaussianEmbedding(1, model.spec.z_hw_dim, init_log_std=0.0, init_scale=0.0)  # the new row
            with torch.no_grad():
                emb.mean.copy_(model.hw_embedding.mean[E:E + 1])
                emb.log_std.copy_(model.hw_embedding.log_std[E:E + 1])
        solved = bool(budget.history) and budget.history[-1]["train_success_mean"] >= ctx.cfg.learner.success_target
        return Adaptation(emb, tuner.env_steps, solved, history=budget.history, model=model)


def new_row_latents(model: SkillModel, n_tasks: int) -> torch.Tensor:
    """(tasks, 1, z) latents of the fine-tuned model's new hardware row (its last)."""
    E = model.spec.num_hardware - 1
    return cell_latents(model, n_tasks, model.hw_embedding.mean.detach()[E:E + 1])
