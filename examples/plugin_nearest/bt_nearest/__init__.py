"""An example plug-in for bullet-transfer: the nearest pretrained sensor.

Scout a few episodes on the new robot with the policy acting at the same-drive centroid of the
pretrained hardware latents, read the sensor residual (reading - dead reckoning from the
robot's own commands, which starts at the known origin), and pick the pretrained profile whose
sensor bias explains the residuals best (least squares). Its hardware latent is the new
robot's z_e. Nothing is trained; every pretrained network stays frozen.

As an adapter (``transfer.adapter: nearest``) it returns an Adaptation; as an identifier
(``identification.methods: [..., nearest]``) the same estimate as one point of a curve.
"""

from __future__ import annotations

import numpy as np
import torch

from bullet_transfer.adapt import Adaptation, AdaptContext, Estimate, Identification, latent_distribution
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.learn.latents import same_drive_rows, task_latent

__version__ = "0.2.0"


@torch.no_grad()
def scout(ctx: AdaptContext, episodes: int) -> tuple[int, np.ndarray, int]:
    """(index of the nearest pretrained profile, mean residual (2,), env steps used)."""
    model, cfg, profiles = ctx.model, ctx.cfg, list(ctx.cfg.pretrain_profiles)
    hw = model.hw_embedding.mean.detach()[:len(profiles)]
    z_e = same_drive_rows(hw, profiles, ctx.profile).mean(0)
    z = torch.cat([task_latent(model, cfg, ctx.task, episodes), z_e.expand(episodes, -1)], -1)
    batch = ctx.make_batch(episodes, np.random.default_rng(ctx.seed))
    residuals = []
    try:
        obs = batch.reset(np.full(episodes, ctx.task))
        odometry = CommandOdometry(batch, cfg.estimator.diff_accel_limit)
        odometry.start(batch.reading[:, 2])
        for _ in range(batch.episode_length):
            action = model.action_dist(torch.from_numpy(obs), z).mean.numpy()
            obs = batch.step(action)[0]
            odometry.step(action, batch.reading[:, 2])
            residuals.append(batch.reading[:, :2] - odometry.xy)
    finally:
        batch.close()
    r = np.concatenate(residuals)                       # (T * episodes, 2)
    biases = np.array([p.sensor.bias for p in profiles])  # (E, 2)
    cost = ((r[None] - biases[:, None]) ** 2).sum((1, 2))
    same = [j for j, p in enumerate(profiles) if p.drive == ctx.profile.drive] or list(range(len(profiles)))
    best = min(same, key=lambda j: cost[j])
    return best, r.mean(0), episodes * batch.episode_length


class NearestAdapter:
    """``transfer.adapter: nearest`` (option ``episodes``: scout episodes, default 16)."""

    needs_estimator = False
    freezes_pretrained = True

    def __init__(self, episodes: int = 16):
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a whole number >= 1, got {episodes!r}")
        self.episodes = episodes

    def adapt(self, ctx: AdaptContext) -> Adaptation:
        best, residual, steps = scout(ctx, self.episodes)
        hw = ctx.model.hw_embedding
        emb = latent_distribution(hw.mean.detach()[best], hw.log_std.detach()[best].exp())
        name = ctx.cfg.pretrain.hardware[best]
        row = {"iteration": 1, "env_steps": steps, "residual_x": float(residual[0]), "residual_y": float(residual[1])}
        ctx.report(row)
        # solved: whether probes reached the target; this method runs none, so it does not claim it.
        return Adaptation(emb, steps, solved=False, history=[row],
                          details={"nearest_profile": name, "mean_residual": residual.tolist()})


class NearestIdentifier:
    """``identification.methods: [..., nearest]``: the same scouting, one estimate (option
    ``episodes`` in ``identification.method_options.nearest``, default 16)."""

    needs_estimator = False
    label = "nearest pretrained sensor (plug-in)"

    def __init__(self, episodes: int = 16):
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a whole number >= 1, got {episodes!r}")
        self.episodes = episodes

    def identify(self, ctx: AdaptContext) -> Identification:
        best, _, steps = scout(ctx, self.episodes)
        hw = ctx.model.hw_embedding
        return Identification([Estimate(steps, hw.mean.detach()[best], hw.log_std.detach()[best].exp())])
