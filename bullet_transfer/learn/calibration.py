"""Transfer beyond the pretrained range (``transfer.adapter: calibration``): identify the sensor
online first, then train only hardware-specific parameters on one task.

Per new robot, besides p_rho (the paper's new hardware embedding: 2 means + 2 log-stds for
z_e of size 2), a reading calibration: a 2-D offset subtracted from every position reading the
policy sees (2 numbers; its sampling distribution adds 2 log-stds while it is trained).
Nothing shared is trained: policy, critic, task embedding and q stay frozen. Fixed from the
identification, not trained: the noise-matching gain and the heading bias of learn/reading.py
(a noisier or correlated sensor, a differential robot's biased heading).

Why: the policy only ever saw z_e inside the range of the pretrained sensors, so a bias
outside it needs a z_e the policy never learned to use and p_rho alone fails (0.01-0.08 on
task 0 at the corners of [-1, 2]^2 after 92,160 env steps). The estimator (learn/estimator.py)
reads the bias from a few episodes; its in-range part goes to p_rho's mean through the
bias -> z_e map, its out-of-range part into the offset, which makes the robot look like one
inside the range (the convex hull of the pretrained biases). Then the paper's probe rule;
only if the probes fail do p_rho and the offset train together by the same clipped
episode-level policy gradient as the paper's transfer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.estimator import BiasToLatent, HardwareEstimator, centroid_prior
from bullet_transfer.learn.latents import grid_task_index
from bullet_transfer.learn.networks import GaussianEmbedding, SkillModel
from bullet_transfer.learn.online import run_online
from bullet_transfer.learn.reading import (ReadingCorrection, heading_bias_estimate, noise_gain, pretrained_covariance,
                                           residual_covariance)
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.learn.transfer import new_embedding, task_latent


@dataclass
class CalibratedTransferResult:
    embedding: GaussianEmbedding     # p_rho
    offset: GaussianEmbedding        # the reading offset's distribution; its mean is used at test
    bias_estimate: list[float]       # the online identification's pooled bias estimate
    env_steps: int                   # on the new robot: identification, probes and training
    solved: bool
    noise_covariance: list[list[float]]  # the sensor noise covariance identified online
    reading_correction: ReadingCorrection | None     # noise matching (learn/reading.py); None: not needed
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def reading_offset(self) -> torch.Tensor:
        return self.offset.mean.detach()[0]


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
                    heading_bias=np.full(n, heading_bias) if heading_bias else None)
    precision = ro.posterior.precision.sum(0) - (n - 1) * prior.precision[0]
    eta = ro.posterior.eta.sum(0) - (n - 1) * prior.eta[0]
    residuals = ro.features[..., :2].double().numpy() * estimator.position_scale
    return eta / precision, residual_covariance(residuals), ro.env_steps


def transfer_calibrated(model: SkillModel, cfg: Config, profile: HardwareProfile, task: int, seed: int,
                        estimator: HardwareEstimator, progress=None) -> CalibratedTransferResult:
    """Identify, split the bias between p_rho and the offset, then probe / train until the
    probes reach the success target or the budget (every env step on the robot counted) ends."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return _transfer_calibrated(model, cfg, profile, task, seed, estimator, progress)


def _transfer_calibrated(model, cfg, profile, task, seed, estimator, progress) -> CalibratedTransferResult:
    tc, L = cfg.transfer, cfg.learner
    model.requires_grad_(False)
    rng = np.random.default_rng(seeds.transfer_rollouts(seed))
    emb = new_embedding(model, profile, grid_task_index(cfg, task), cfg.pretrain_profiles, tc.init_std_floor)
    offset = GaussianEmbedding(1, 2, init_log_std=math.log(tc.calibration_init_std), init_scale=0.0)
    probe, batch = NavBatch(cfg, [profile] * tc.probe_episodes, rng=rng), None
    steps, history, solved = 0, [], False
    try:
        scout = NavBatch(cfg, [profile] * tc.identify_episodes, rng=rng)
        try:
            heading = 0.0
            if profile.drive == "differential":  # every episode starts at heading 0: read it standing
                scout.reset(np.full(scout.n, task))
                heading = heading_bias_estimate(scout.reading[:, 2])
            bias, noise_cov, steps = identify_bias(model, cfg, estimator, profile, task, scout, heading)
        finally:
            scout.close()
        gain = noise_gain(noise_cov, pretrained_covariance(cfg.pretrain_profiles, profile.drive), tc.noise_tolerance)
        reading_correction = None
        if gain is not None or heading:
            reading_correction = ReadingCorrection(np.eye(2) if gain is None else gain, bias.double().numpy(),
                                                   cfg.estimator.diff_accel_limit, heading)
        to_latent = BiasToLatent(model, list(cfg.pretrain_profiles))
        with torch.no_grad():
            emb.mean.copy_(to_latent(bias[None], profile.drive, profile.body))
            emb.log_std.fill_(math.log(tc.calibration_init_std))
            offset.mean.copy_((bias - to_latent.clip(bias, profile.drive))[None])
        # history.csv: numbers only, one row per iteration; the first is the identification.
        history.append({"iteration": 1, "env_steps": steps, **_numbered("bias_estimate", bias.tolist()),
                        "heading_bias": heading, **_numbered("noise_gain", [] if gain is None else gain.ravel())})
        opt = torch.optim.Adam([*emb.parameters(), *offset.parameters()], lr=tc.embedding_lr)
        T, n = cfg.episode_length, tc.episodes_per_iter
        while steps + tc.probe_episodes * T <= tc.max_env_steps:
            k = tc.probe_episodes
            ro = run_episodes(model, probe, np.full(k, task),
                              torch.cat([task_latent(model, cfg, task, k), emb.mean.detach().expand(k, -1)], -1),
                              deterministic=True, reading_offset=offset.mean.detach().expand(k, -1),
                              reading_correction=reading_correction)
            steps += ro.env_steps
            row = {"iteration": len(history) + 1, "env_steps": steps, "probe_success": float(ro.success.mean()),
                   **_numbered("z_e", emb.mean.detach()[0].tolist()),
                   **_numbered("offset", offset.mean.detach()[0].tolist())}
            history.append(row)
            if progress is not None:
                progress(row)
            probes = len(history) - 1  # rows after the identification's
            if row["probe_success"] >= L.success_target and probes >= tc.min_iterations:
                solved = True
                break
            if steps + n * T > tc.max_env_steps:
                break
            batch = batch or NavBatch(cfg, [profile] * n, rng=rng)
            steps += _policy_gradient_step(model, cfg, task, emb, offset, opt, batch, reading_correction)
    finally:
        probe.close()
        if batch is not None:
            batch.close()
    return CalibratedTransferResult(emb, offset, bias.tolist(), steps, solved, noise_cov.tolist(), reading_correction, history)


def _numbered(name: str, values) -> dict[str, float]:
    """A vector as numbered columns: name0, name1, ..."""
    return {f"{name}{i}": float(v) for i, v in enumerate(values)}


def _policy_gradient_step(model, cfg, task, emb, offset, opt, batch, reading_correction) -> int:
    """One iteration of the clipped episode-level policy gradient on (p_rho, offset), both
    sampled per episode; the advantage is the episode return normalised over the batch."""
    L, n = cfg.learner, batch.n
    ids = torch.zeros(n, dtype=torch.long)
    with torch.no_grad():
        z_e, c = emb.dist(ids).sample(), offset.dist(ids).sample()
        old = _log_prob(emb, z_e) + _log_prob(offset, c)
    ro = run_episodes(model, batch, np.full(n, task), torch.cat([task_latent(model, cfg, task, n), z_e], -1),
                      deterministic=True, reading_offset=c, reading_correction=reading_correction)
    ret = ro.rewards.sum(0)
    adv = (ret - ret.mean()) / (ret.std(unbiased=False) + 1e-8)
    for _ in range(cfg.transfer.embedding_epochs):
        ratio = torch.exp(_log_prob(emb, z_e) + _log_prob(offset, c) - old)
        surrogate = torch.min(ratio * adv, ratio.clamp(1 - L.clip, 1 + L.clip) * adv)
        loss = -surrogate.mean() - L.alpha1 * (emb.entropy().mean() + offset.entropy().mean())
        opt.zero_grad()
        loss.backward()
        opt.step()
    return ro.env_steps
