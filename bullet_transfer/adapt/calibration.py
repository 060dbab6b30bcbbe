"""Transfer beyond the pretrained range (``transfer.adapter: calibration``): identify the sensor
online first, then train only hardware-specific parameters on one task.

Per new robot, besides p_rho (the paper's new hardware embedding: 2 means + 2 log-stds for
z_e of size 2), a reading calibration: a 2-D offset subtracted from every position reading the
policy sees (2 numbers; its sampling distribution adds 2 log-stds while it is trained).
Nothing shared is trained: policy, critic, task embedding and q stay frozen. Fixed from the
identification, not trained: the noise-matching gain and the heading bias of adapt/sensor_fit.py
(a noisier or correlated sensor, a differential robot's biased heading).

Why: the policy only ever saw z_e inside the range of the pretrained sensors, so a bias
outside it needs a z_e the policy never learned to use and p_rho alone fails (0.01-0.08 on
task 0 at the corners of [-1, 2]^2 after 92,160 env steps). The estimator (adapt/estimator.py)
reads the bias from a few episodes; its in-range part goes to p_rho's mean through the
bias -> z_e map, its out-of-range part into the offset, which makes the robot look like one
inside the range (the convex hull of the pretrained biases). Then the paper's probe rule;
only if the probes fail do p_rho and the offset train together by the same clipped
episode-level policy gradient as the paper's transfer.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from bullet_transfer.adapt.base import Adaptation, AdaptContext
from bullet_transfer.adapt.estimator import BiasToLatent, HardwareEstimator, centroid_prior
from bullet_transfer.adapt.online import run_online
from bullet_transfer.adapt.probe import ProbeBudget, new_embedding, numbered
from bullet_transfer.adapt.sensor_fit import heading_bias_estimate, noise_gain, pretrained_covariance, residual_covariance
from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.adam import Adam
from bullet_transfer.learn.latents import grid_task_index, task_latent
from bullet_transfer.learn.losses import clipped_surrogate, normalised_returns
from bullet_transfer.learn.networks import GaussianEmbedding, SkillModel
from bullet_transfer.learn.rollout import run_episodes


class CalibrationAdapter:
    """Identify online, split the bias between p_rho and a reading offset, then probe / train
    both until the probes reach the success target or the budget (every env step on the robot
    counted) ends. Its Adaptation's details: the bias and noise covariance estimates."""

    needs_estimator = True
    freezes_pretrained = True
    calibrates_online = True  # online identification in such a run takes the out-of-range part off too

    def adapt(self, ctx: AdaptContext) -> Adaptation:
        with torch.random.fork_rng():
            torch.manual_seed(ctx.seed)
            return _adapt(ctx, ctx.estimator())


def transfer_calibrated(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int, seed: int,
                        estimator: HardwareEstimator, progress=None) -> Adaptation:
    """The calibration adapter outside a run folder, with a given estimator."""
    ctx = AdaptContext(model, cfg, profile, task, seed, estimator_loader=lambda: estimator, progress=progress)
    return CalibrationAdapter().adapt(ctx)


def _log_prob(dist_of: GaussianEmbedding, x: torch.Tensor) -> torch.Tensor:
    return dist_of.dist(torch.zeros(len(x), dtype=torch.long)).log_prob(x).sum(-1)


def identify_bias(model: SkillModel, cfg: Config, estimator: HardwareEstimator, profile: HardwareProfile,
                  task: int, batch: NavBatch, heading_bias: float = 0.0) -> tuple[torch.Tensor, np.ndarray, int]:
    """The bias estimate pooled over ``batch.n`` online episodes on ``task`` (the product of
    their posteriors, with the shared prior counted once), the noise covariance of their
    residuals (reading - odometry) and the env steps used. ``heading_bias``: already identified,
    subtracted from the headings the odometry and the policy see."""
    pretrained, n = list(cfg.pretrain_profiles), batch.n
    prior = centroid_prior(pretrained, [profile.drive] * n, cfg.estimator.prior_std_scale)
    ro = run_online(model, batch, np.full(n, task), task_latent(model, cfg, task, n), estimator,
                    BiasToLatent(model, pretrained), prior, cfg.estimator.diff_accel_limit,
                    correction=ObservationCorrection(heading_bias=heading_bias) if heading_bias else None)
    precision = ro.posterior.precision.sum(0) - (n - 1) * prior.precision[0]
    eta = ro.posterior.eta.sum(0) - (n - 1) * prior.eta[0]
    residuals = ro.features[..., :2].double().numpy() * estimator.position_scale
    return eta / precision, residual_covariance(residuals), ro.env_steps


def _scout(ctx: AdaptContext, estimator: HardwareEstimator, rng) -> tuple[torch.Tensor, np.ndarray, float, int]:
    """The identification episodes: (bias estimate, noise covariance, heading bias, env steps)."""
    scout = ctx.make_batch(ctx.cfg.transfer.identify_episodes, rng)
    try:
        heading = 0.0
        if ctx.profile.drive == "differential":  # every episode starts at heading 0: read it standing
            scout.reset(np.full(scout.n, ctx.task))
            heading = heading_bias_estimate(scout.reading[:, 2])
        bias, noise_cov, steps = identify_bias(ctx.model, ctx.cfg, estimator, ctx.profile, ctx.task, scout, heading)
    finally:
        scout.close()
    return bias, noise_cov, heading, steps


def _adapt(ctx: AdaptContext, estimator: HardwareEstimator) -> Adaptation:
    model, cfg, profile, task = ctx.model, ctx.cfg, ctx.profile, ctx.task
    tc = cfg.transfer
    model.requires_grad_(False)
    rng = np.random.default_rng(seeds.transfer_rollouts(ctx.seed))
    emb = new_embedding(model, profile, grid_task_index(cfg, task), cfg.pretrain_profiles, tc.init_std_floor)
    offset = GaussianEmbedding(1, 2, init_log_std=math.log(tc.calibration_init_std), init_scale=0.0)
    probe, batch = ctx.make_batch(tc.probe_episodes, rng), None
    solved = False
    try:
        bias, noise_cov, heading, steps = _scout(ctx, estimator, rng)
        gain = noise_gain(noise_cov, pretrained_covariance(cfg.pretrain_profiles, profile.drive), tc.noise_tolerance,
                          tc.noise_max_gain)
        fixed = ObservationCorrection()
        if gain is not None or heading:
            fixed = ObservationCorrection(gain=np.eye(2) if gain is None else gain, bias=bias.double().numpy(),
                                          diff_accel_limit=cfg.estimator.diff_accel_limit, heading_bias=heading)
        to_latent = BiasToLatent(model, list(cfg.pretrain_profiles))
        with torch.no_grad():
            emb.mean.copy_(to_latent(bias[None], profile.drive, profile.body))
            emb.log_std.fill_(math.log(tc.calibration_init_std))
            offset.mean.copy_((bias - to_latent.clip(bias, profile.drive))[None])
        budget = ProbeBudget(ctx, steps)
        # history.csv: numbers only, one row per iteration; the first is the identification.
        budget.history.append({"iteration": 1, "env_steps": steps, **numbered("bias_estimate", bias.tolist()),
                               "heading_bias": heading, **numbered("noise_gain", [] if gain is None else gain.ravel())})
        opt = Adam([*emb.parameters(), *offset.parameters()], lr=tc.embedding_lr)
        n, k = tc.episodes_per_iter, tc.probe_episodes
        while budget.fits(k):
            ro = run_episodes(model, probe, np.full(k, task),
                              torch.cat([task_latent(model, cfg, task, k), emb.mean.detach().expand(k, -1)], -1),
                              deterministic=True, correction=fixed.with_offset(offset.mean.detach().expand(k, -1)))
            budget.spend(ro.env_steps)
            row = budget.record({"iteration": len(budget.history) + 1, "env_steps": budget.steps,
                                 "probe_success": float(ro.success.mean()),
                                 **numbered("z_e", emb.mean.detach()[0].tolist()),
                                 **numbered("offset", offset.mean.detach()[0].tolist())})
            if budget.reached(row["probe_success"], len(budget.history) - 1):  # rows after the identification's
                solved = True
                break
            if not budget.fits(n):
                break
            batch = batch or ctx.make_batch(n, rng)
            budget.spend(_policy_gradient_step(model, cfg, task, emb, offset, opt, batch, fixed))
    finally:
        probe.close()
        if batch is not None:
            batch.close()
    correction = fixed.with_offset(offset.mean.detach()[0])
    stored = correction.to_payload()
    details = {"reading_offset": stored["reading_offset"], "bias_estimate": bias.tolist(),
               "noise_covariance_estimate": noise_cov.tolist(), "reading_correction": stored["reading_correction"]}
    return Adaptation(emb, budget.steps, solved, correction, budget.history, details)


def _policy_gradient_step(model, cfg, task, emb, offset, opt, batch, fixed: ObservationCorrection) -> int:
    """One iteration of the clipped episode-level policy gradient on (p_rho, offset), both
    sampled per episode; the advantage is the episode return normalised over the batch."""
    L, n = cfg.learner, batch.n
    ids = torch.zeros(n, dtype=torch.long)
    with torch.no_grad():
        z_e, c = emb.dist(ids).sample(), offset.dist(ids).sample()
        old = _log_prob(emb, z_e) + _log_prob(offset, c)
    ro = run_episodes(model, batch, np.full(n, task), torch.cat([task_latent(model, cfg, task, n), z_e], -1),
                      deterministic=True, correction=fixed.with_offset(c))
    adv = normalised_returns(ro.rewards.sum(0))
    for _ in range(cfg.transfer.embedding_epochs):
        ratio = torch.exp(_log_prob(emb, z_e) + _log_prob(offset, c) - old)
        loss = -clipped_surrogate(ratio, adv, L.clip).mean() - L.alpha1 * (emb.entropy().mean() + offset.entropy().mean())
        opt.zero_grad()
        loss.backward()
        opt.step()
    return ro.env_steps
