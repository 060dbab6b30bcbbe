"""Online identification: the policy updates z_e at every step from the hardware estimator's
posterior (adapt/estimator.py), on a new robot, with no gradient step and no reward.

``run_online`` is the one rollout: it serves training the estimator (acting with a z_e that
has nothing to do with the robot, so no action shortcut can be learned), the online mode
(acting with the current estimate) and the no-shortcut test (acting with ANOTHER profile's
z_e). ``train_estimator`` fits the estimator after pretraining, every pretrained network frozen.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.config.identification import DescriptorConfig
from bullet_transfer.core import seeds
from bullet_transfer.adapt.base import AdaptContext, Estimate, Identification
from bullet_transfer.adapt.estimator import (ActingLatent, BiasToLatent, GaussianPosterior, HardwareEstimator,
                                             centroid_prior, jittered, new_estimator, posterior_nll)
from bullet_transfer.adapt.drive_fit import DriveFit, FittedOdometry, body_label
from bullet_transfer.adapt.descriptor_helpers import descriptor_helpers
from bullet_transfer.adapt.heading_fit import PathHeading, heading_reader
from bullet_transfer.adapt.sensor_fit import RunningNoise, pretrained_covariance
from bullet_transfer.envs.correction import CommandOdometry, CorrectionFilter, ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.adam import Adam
from bullet_transfer.learn.latents import task_latent
from bullet_transfer.learn.networks import SkillModel


@dataclass
class OnlineRollout:
    success: np.ndarray          # (B,) true final distance below the radius
    features: torch.Tensor       # (T + 1, B, FEATURE_SIZE) estimator input after each reading
    estimate: torch.Tensor       # (T + 1, B, z_hw_dim) z_e estimate after the reading of step t
    posterior: GaussianPosterior  # after the last reading: carry it into the next episode
    env_steps: int
    heading_bias: np.ndarray | None = None      # (B,) identified (heading_from_start, path_heading), else None
    noise_covariance: np.ndarray | None = None  # (B, 2, 2) at the last reading (noise matching)
    drive_gain: np.ndarray | None = None        # (B,) fitted drive gain at the last reading, NaN where not fitted


def _noise_matching(batch: NavBatch, correction: ObservationCorrection, weight: float | None,
                    diff_accel_limit: float) -> tuple[ObservationCorrection, RunningNoise | None]:
    """run_online's noise matching: a tracking correction (its gain retuned at every step) and
    each slot's running noise estimate; the correction unchanged and None without ``weight``."""
    if weight is None:
        return correction, None
    if correction.gain is None:
        correction = dataclasses.replace(correction, gain=np.eye(2), bias=np.zeros(2), diff_accel_limit=diff_accel_limit)
    pre = [pretrained_covariance(batch.cfg.pretrain_profiles, p.drive) for p in batch.profiles]
    return correction, RunningNoise(np.stack(pre), weight)


def _reheading(view: CorrectionFilter, odometry: CommandOdometry, bias: np.ndarray, batch: NavBatch) -> None:
    """The policy's view and the odometry read the headings with ``bias`` taken off from now on,
    where it changed."""
    if not np.array_equal(np.broadcast_to(view.heading_bias, bias.shape), bias):
        view.reheading(bias, batch)
        odometry.reheading(batch.reading[:, 2] - bias)


def _read(batch: NavBatch, odometry: CommandOdometry, estimator: HardwareEstimator, posterior: GaussianPosterior,
          prior: GaussianPosterior, features: torch.Tensor, t: int) -> np.ndarray:
    """Reading ``t`` into ``features[t]`` and ``posterior``; returns its residual."""
    residual = batch.reading[:, :2] - odometry.xy
    features[t] = estimator.features(residual, t / batch.episode_length, batch.holonomic)
    if hasattr(odometry, "rebuild"):  # every reading so far again: the drive fit's gain or the shadows' path now
        odometry.rebuild(posterior, prior, features, t, estimator)
    else:
        posterior.update(*estimator(features[t]))
    return residual


@torch.no_grad()
def run_online(model: SkillModel, batch: NavBatch, task_ids: np.ndarray, z_task: torch.Tensor,
               estimator: HardwareEstimator, to_latent: BiasToLatent, prior: GaussianPosterior,
               diff_accel_limit: float, acting_z_e: torch.Tensor | None = None,
               correction: ObservationCorrection | None = None, deterministic: bool = True,
               seed: list[int] | None = None, calibrate: bool = False,
               heading_from_start: bool = False, stand_steps: int = 0, heading_z: float = 3.0,
               noise_prior_weight: float | None = None, stand_z: float = 0.0,
               noise_differential: bool = True, drive_fit: DriveFit | None = None,
               path_heading: PathHeading | None = None, odometry: CommandOdometry | None = None,
               anchor: str = "hull", anchor_margin: float = 0.0, body_latent: str = DescriptorConfig.body_latent) -> OnlineRollout:
    """One episode per slot. The posterior over the sensor bias starts at ``prior`` and takes one
    product update per reading (the first, at the known start, included). The policy acts with
    z_e = to_latent(posterior mean) at every step, or with ``acting_z_e`` when given.
    ``correction``: what the POLICY sees is corrected by it (envs/correction.py; its heading bias
    also moves the headings the odometry reads); the estimator always reads the raw sensor.
    ``calibrate``: an offset that follows the estimate, at every step: the part of the bias
    estimate outside the pretrained range (transfer.adapter: calibration, without training).
    ``heading_from_start`` (with ``stand_steps``, ``stand_z``, ``heading_z``) or ``path_heading``
    (adapt/heading_fit.py, on ``batch``): each slot's heading bias read standing at the start
    (heading_fit.StandingHeading) or along its path at every step, taken off the headings the policy
    and the odometry see, on top of ``correction``'s.
    ``noise_prior_weight``: each slot's noise covariance is estimated from its residuals so far
    (sensor_fit.RunningNoise) and matched to the pretrained one at every step (the calibration
    adapter's gain; None: none; ``noise_differential`` False: on holonomic robots only).
    ``drive_fit`` (adapt/drive_fit.py, on ``batch``): the differential robots' drive gain fitted
    from their headings (DriveFit.carry: from a posterior); the odometry drives at it, the commands
    go out scaled (DriveFit.compensate); ``reference: latent``: z_e takes its drive (``levels``).
    ``odometry``: what the position readings are read against, on ``batch`` and started here
    (adapt/shadow_odometry.py's ShadowOdometry, with ``drive_fit``'s shadows where given); None:
    the command odometry (at the drive fit's gain where given).
    ``anchor``, ``anchor_margin``, ``body_latent``: which z_e each slot acts with for its estimate
    and which part of it ``calibrate`` takes off (estimator.ActingLatent)."""
    T, B = batch.episode_length, batch.n
    acting, levels = ActingLatent(to_latent, batch.profiles, anchor, anchor_margin, drive_fit, body_latent), bool(drive_fit and drive_fit.latent)
    if odometry is None:
        odometry = CommandOdometry(batch, diff_accel_limit) if drive_fit is None else FittedOdometry(batch, diff_accel_limit, drive_fit)
    posterior = prior.clone()
    obs_np = batch.reset(task_ids, seed=seed)
    correction = correction or ObservationCorrection()
    heading = heading_reader(batch, correction.heading_bias, path_heading, heading_from_start,
                             stand_steps, stand_z, heading_z)
    correction, noise = _noise_matching(batch, correction, noise_prior_weight, diff_accel_limit)
    view = CorrectionFilter(correction, batch)
    view.start(batch)
    odometry.start(batch.reading[:, 2] - view.heading_bias)
    features = torch.empty(T + 1, B, 4)
    estimate = torch.empty(T + 1, B, model.spec.z_hw_dim)
    outside = torch.zeros(B, 2)  # calibrate: the estimate's part outside the pretrained range (or its anchor)

    def absorb(t: int) -> None:
        residual = _read(batch, odometry, estimator, posterior, prior, features, t)
        if noise is not None:
            noise.add(residual)
        estimate[t], outside[:] = acting(posterior.mean, torch.from_numpy(drive_fit.slot_levels(B)) if levels else None)

    absorb(0)
    info: dict = {}
    for t in range(T):
        if heading is not None and (bias := heading.bias_at(t)) is not None:
            _reheading(view, odometry, bias, batch)
        obs = view.apply(torch.from_numpy(obs_np), outside if calibrate else None)
        z_e = estimate[t] if acting_z_e is None else acting_z_e
        dist = model.action_dist(obs, torch.cat([z_task, z_e], -1))
        action = (dist.mean if deterministic else dist.sample()).numpy()
        if heading is not None:
            action = heading.hold(t, action)
        if drive_fit is not None:
            action = drive_fit.compensate(action)  # what the robot is sent, and what the odometry reads
        obs_np, _, _, info = batch.step(action)
        odometry.step(action, batch.reading[:, 2] - view.heading_bias)
        if heading is not None:  # after the odometry's step: the drive fit's shadows have moved
            heading.step(t, action, batch)
        absorb(t + 1)
        if noise is not None:
            view.retune(noise.gains(batch.cfg.transfer, None if noise_differential else batch.holonomic),
                        posterior.mean.double().numpy())
        view.step(action, batch)  # the newest frame's correction, with the gain of every reading so far
    return OnlineRollout(info["success"].copy(), features, estimate, posterior, T * B,
                         None if heading is None else np.broadcast_to(view.heading_bias, (B,)).copy(),
                         None if noise is None else noise.covariance, drive_fit and drive_fit.slot_gains(B))


def train_estimator(model: SkillModel, cfg: Config, seed: int) -> tuple[HardwareEstimator, list[dict]]:
    """Fit the estimator on the pretrained profiles (sensor biases jittered per episode), every
    pretrained network frozen. The policy acts with z_e = a random same-drive pretrained mean
    + N(0, act_noise^2) per episode, independent of the robot, so the action cannot reveal it.
    The data of every round is kept; each round refits on all of it."""
    ec, profiles = cfg.estimator, list(cfg.pretrain_profiles)
    rng = np.random.default_rng(seeds.estimator_profiles(seed))
    est = new_estimator(ec, model.spec.position_scale)
    opt = Adam(est.parameters(), lr=ec.lr)
    n = ec.episodes_per_round
    base = [profiles[i % len(profiles)] for i in range(n)]
    batch = NavBatch(cfg, base, rng=np.random.default_rng(seeds.estimator_rollouts(seed)))
    to_latent = BiasToLatent(model, profiles)
    hw_means, task_means = model.hw_embedding.mean.detach()[:len(profiles)], model.task_embedding.mean.detach()
    tasks = np.asarray(cfg.pretrain.tasks)
    feats, targets, history, steps = [], [], [], 0
    try:
        for rnd in range(ec.rounds):
            robots = [jittered(p, rng, ec.bias_jitter) for p in base]
            batch.set_profiles(range(len(robots)), robots)
            grid_task = rng.integers(0, len(tasks), n)
            same = [[j for j, q in enumerate(profiles) if q.drive == p.drive] for p in robots]
            acting = hw_means[[int(rng.choice(s)) for s in same]] + ec.act_noise * torch.randn(n, hw_means.shape[1])
            flat = GaussianPosterior.from_moments(torch.zeros(n, 2), torch.full((n, 2), 1e3))
            ro = run_online(model, batch, tasks[grid_task], task_means[grid_task], est, to_latent, flat,
                            ec.diff_accel_limit, acting_z_e=acting, deterministic=False)
            steps += ro.env_steps
            feats.append(ro.features)
            targets.append(torch.tensor([p.sensor.bias for p in robots], dtype=torch.float32))
            X, Y = torch.cat(feats, 1), torch.cat(targets)
            prior_mean, prior_std = Y.mean(0), Y.std(0).clamp_min(0.05)
            for _ in range(ec.epochs):
                for idx in torch.randperm(X.shape[1]).split(ec.minibatch):
                    loss = posterior_nll(est, X[:, idx], Y[idx], prior_mean, prior_std)
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            history.append({"round": rnd + 1, "env_steps": steps, "nll": round(float(loss.detach()), 5)})
    finally:
        batch.close()
    est.requires_grad_(False)
    return est, history


def r_squared_per_step(estimate: torch.Tensor, target: torch.Tensor) -> list[float]:
    """R^2 of the z_e estimate (T + 1, B, d) against the true latent (B, d), after each step."""
    ss_tot = ((target - target.mean(0)) ** 2).sum().clamp_min(1e-12)
    return [round(float(1.0 - ((estimate[t] - target) ** 2).sum() / ss_tot), 4) for t in range(estimate.shape[0])]


def wrong_latent_pairs(profiles: Sequence[HardwareProfile]) -> list[tuple[int, int]]:
    """(true profile, profile whose z_e the policy acts with) for every same-drive pair i != j
    (or every pair when a profile has no same-drive partner)."""
    pairs = [(i, j) for i, p in enumerate(profiles) for j, q in enumerate(profiles) if i != j and p.drive == q.drive]
    return pairs or [(i, j) for i in range(len(profiles)) for j in range(len(profiles)) if i != j]


@dataclass
class OnlineResult:
    """Online identification of one new robot: success per task in the first episode on it and
    in the second episode with the first one's posterior carried over."""

    tasks: list[int]
    first: np.ndarray            # (T, episodes) bool
    carried: np.ndarray          # (T, episodes) bool
    first_env_steps: int         # experience on the robot when the first episode ends
    carried_env_steps: int
    warm_estimate: torch.Tensor | None = None  # (episodes, z_hw_dim): z_e after the carry-over's first episode
    drive_gain: np.ndarray | None = None       # (T, episodes): the drive fit's gain after each first episode
    # ``body: fitted``: the candidate bodies, and each first episode's posterior over them at its end.
    bodies: list | None = None
    body_posterior: np.ndarray | None = None   # (T, episodes, bodies)


def evaluate_online(model: SkillModel, cfg: Config, estimator: HardwareEstimator, profile: HardwareProfile,
                    episodes: int, seed: int, carry: bool = True, **modes) -> OnlineResult:
    """Every episode is a fresh robot starting from the same-drive centroid prior; with
    ``calibrate`` (the run's adapter calibrates the readings: ``calibrates_online``) the
    estimate's out-of-range part is also taken off the readings the policy sees, at every step
    (``run_online(calibrate=True)``). Carry-over (``carry``; else ``carried`` stays all False):
    episode 1 on the transfer task, then episode 2 on each task from episode 1's posterior (and its
    drive fit's, where that carries over).
    ``modes``: run_online's keyword arguments (``calibrate``, ``heading_from_start``, ...), in
    every episode (each robot reads its own heading bias); an identifier's ``modes(cfg)``, its
    helpers built once on the batch (:func:`descriptor_helpers`)."""
    ec, tasks = cfg.estimator, list(cfg.pretrain.tasks)
    # The map's drive column only where the drive fit's z_e reads it (``reference: latent``).
    to_latent = BiasToLatent(model, list(cfg.pretrain_profiles),
                             drive_column=cfg.identification.descriptor.drive.reference == "latent")
    prior = centroid_prior(list(cfg.pretrain_profiles), [profile.drive] * episodes, ec.prior_std_scale)
    batch = NavBatch(cfg, [profile] * episodes, rng=np.random.default_rng(seeds.online_rollouts(seed)))
    first, carried = np.zeros((len(tasks), episodes), bool), np.zeros((len(tasks), episodes), bool)
    gains: list[np.ndarray] = []
    body_posterior: list[np.ndarray] = []
    try:
        with descriptor_helpers(batch, cfg, modes) as modes:
            warm = run_online(model, batch, np.full(episodes, cfg.transfer.task),
                              task_latent(model, cfg, cfg.transfer.task, episodes), estimator, to_latent, prior,
                              ec.diff_accel_limit, **modes) if carry else None
            fit = modes.get("drive_fit")
            warm_drive = None if warm is None or fit is None else fit.posterior()  # after the warm episode
            for i, t in enumerate(tasks):
                z_task = task_latent(model, cfg, t, episodes)
                ro = run_online(model, batch, np.full(episodes, t), z_task, estimator, to_latent, prior,
                                ec.diff_accel_limit, **modes)
                first[i] = ro.success
                if ro.drive_gain is not None:
                    gains.append(ro.drive_gain)
                if fit is not None and fit.bodies:
                    body_posterior.append(fit.body_posterior())
                if warm is not None:
                    if warm_drive is not None:
                        fit.carry(warm_drive)  # its next start: from the warm episode's posterior
                    carried[i] = run_online(model, batch, np.full(episodes, t), z_task, estimator, to_latent,
                                            warm.posterior, ec.diff_accel_limit, **modes).success
    finally:
        batch.close()
    T = cfg.episode_length
    final = None if warm is None else warm.estimate[-1]
    return OnlineResult(tasks, first, carried, T, 2 * T, final, np.stack(gains) if gains else None,
                        fit.bodies if body_posterior else None, np.stack(body_posterior) if body_posterior else None)


def shortcut_r2(model: SkillModel, cfg: Config, estimator: HardwareEstimator, episodes: int,
                seed: int) -> list[float]:
    """The no-shortcut test: on each pretrained profile the policy acts with ANOTHER profile's
    z_e; R^2 of the estimate against the TRUE profile's embedding mean, after each step. An
    estimator that read the action would follow the z_e acted with and score below 0."""
    profiles, ec = list(cfg.pretrain_profiles), cfg.estimator
    pairs = wrong_latent_pairs(profiles)
    slots = [pair for pair in pairs for _ in range(episodes)]
    robots = [profiles[i] for i, _ in slots]
    hw_means = model.hw_embedding.mean.detach()[:len(profiles)]
    rng = np.random.default_rng(seeds.shortcut_rollouts(seed))
    tasks = np.asarray(cfg.pretrain.tasks)[rng.integers(0, len(cfg.pretrain.tasks), len(slots))]
    grid_tasks = [list(cfg.pretrain.tasks).index(int(t)) for t in tasks]
    batch = NavBatch(cfg, robots, rng=rng)
    try:
        ro = run_online(model, batch, tasks, model.task_embedding.mean.detach()[grid_tasks], estimator,
                        BiasToLatent(model, profiles),
                        centroid_prior(profiles, [p.drive for p in robots], ec.prior_std_scale),
                        ec.diff_accel_limit, acting_z_e=hw_means[[j for _, j in slots]])
    finally:
        batch.close()
    return r_squared_per_step(ro.estimate, hw_means[[i for i, _ in slots]])


class OnlineIdentifier:
    """Identifier ``online``: z_e from the sensor stream at every step of the first episode
    (nothing trained, no reward). Success is measured here, in the first episode and with the
    estimate carried into a second (z_e changes within an episode, so no single estimate is
    scored by the stage); its estimate is the carried posterior's z_e, mean and spread over
    the fresh robots. The out-of-range part of the bias estimate is taken off the readings
    where the run's adapter calibrates (``calibrates_online``)."""

    needs_estimator = True
    eval_seed_offset = None
    label = "online"

    def modes(self, cfg: Config) -> dict:
        """run_online's (and evaluate_online's) keyword arguments for this method on ``cfg``."""
        from bullet_transfer.adapt.registry import make_adapter

        return {"calibrate": bool(getattr(make_adapter(cfg), "calibrates_online", False))}

    def identify(self, ctx: AdaptContext) -> Identification:
        cfg = ctx.cfg
        res = evaluate_online(ctx.model, cfg, ctx.estimator(), ctx.profile, cfg.identification.online_episodes,
                              ctx.seed, **self.modes(cfg))
        details = {"tasks": res.tasks, "episodes": int(res.first.shape[1]),
                   "first_successes": res.first.sum(1).tolist(), "carried_successes": res.carried.sum(1).tolist(),
                   "first_env_steps": res.first_env_steps, "carried_env_steps": res.carried_env_steps}
        if res.drive_gain is not None and np.isfinite(res.drive_gain).all():  # a differential robot's drive fit
            details["drive_gain"] = {"mean": round(float(res.drive_gain.mean()), 4),
                                     "std": round(float(res.drive_gain.std()), 4)}
        if res.body_posterior is not None:  # the share of first episodes that read each body as the most likely
            best = res.body_posterior.argmax(-1).ravel()
            details["body"] = {body_label(b): round(float((best == k).mean()), 4) for k, b in enumerate(res.bodies)}
        curve = [{"env_steps": res.first_env_steps, "success": float(res.first.mean())},
                 {"env_steps": res.carried_env_steps, "success": float(res.carried.mean())}]
        estimates = [] if res.warm_estimate is None else [
            Estimate(res.first_env_steps, res.warm_estimate.mean(0), res.warm_estimate.std(0, unbiased=False))]
        return Identification(estimates, curve=curve, details={**details, "curve": curve})


class DescriptorIdentifier(OnlineIdentifier):
    """Identifier ``descriptor``: online identification of more of the hardware descriptor than
    the sensor bias, still in the first episode with nothing trained (``identification.descriptor``
    sets it):
    - a differential robot whose first heading reading is off by more than ``stand_z`` times
      the pretrained heading noise stands for ``stand_steps`` steps and reads its heading bias
      (applied where ``heading_z`` standard errors from 0); with ``heading: path`` it reads it
      along its path at every step instead, against a shadow of its body (adapt/heading_fit.py);
    - each holonomic robot's noise covariance is estimated as it drives (``noise_weight``
      pseudo-readings of the pretrained one) and matched to the pretrained noise at every step
      (``match_differential_noise``: differential robots too);
    - a bias outside the pretrained range is taken off the readings at every step, whatever
      the run's adapter;
    - with ``odometry: shadow``, a differential robot's position readings are read against a
      shadow of its body sent the same commands (adapt/shadow_odometry.py);
    - with ``anchor: profile``, the robot acts with a pretrained profile's own z_e, the rest of its
      bias estimate taken off its readings (adapt/estimator.py's ActingLatent);
    - with ``body: fitted``, a differential robot's body is read with its drive gain, as a class
      among the pretrained bodies, instead of taken from its config (adapt/drive_fit.py)."""

    label = "descriptor"

    def modes(self, cfg: Config) -> dict:
        dc = cfg.identification.descriptor
        path = dc.heading == "path"
        return {"calibrate": True, "heading_from_start": not path, "heading_path": path, "stand_steps": dc.stand_steps,
                "stand_z": dc.stand_z, "heading_z": dc.heading_z, "noise_prior_weight": dc.noise_weight,
                "noise_differential": dc.match_differential_noise, "drive": dc.drive,
                "shadow_odometry": dc.odometry == "shadow", "shadow_turn_std": dc.shadow_turn_std,
                "shadow_speed_std": dc.shadow_speed_std, "shadow_speed_same_prior": dc.shadow_speed_same_prior,
                "anchor": dc.anchor, "anchor_margin": dc.anchor_margin, "body_fitted": dc.body == "fitted",
                "body_latent": dc.body_latent, "body_compensation": dc.body_compensation}
