"""A differential robot's position read against a shadow of its own body
(identification.descriptor.odometry: shadow), in the first episode with nothing trained.

Why: the command odometry (envs/correction.py) dead-reckons a differential robot with a hand model
of its drive (a fixed acceleration limit, the spec sheet's speed), so its residual reading - odometry
is the bias plus a drift the model does not know, and the trained estimator absorbs only the drift it
saw in pretraining. On husky_grid's seed 0 (task 1, 300 robots) the bias estimate after the first
episode was off by (0.164, -0.104) m on the pretrained diff0 and (0.071, 0.031) m on diff_slow, whose
spec sheet is exact (benchmarks/RESULTS.md, "Identification").

A shadow copy of the robot's body in a PyBullet world of its own, at its spec sheet's drive, starts
where the robot starts (every episode starts at the origin, heading 0) and is sent the same
commands. PyBullet is deterministic per client, so a robot whose drive is its spec sheet's is where
its shadow is, to the last bit (adapt/drive_fit.py measured 0.0 m apart after 20 steps). Its residual
is then the bias plus one draw of the sensor noise, and the bias posterior takes it as exactly that:
a Gaussian factor with the residual as mean and the pretrained differential sensors' noise std per
axis, no trained correction (the estimator, trained on the command odometry's residuals, lost 31
points on a gain-0.7 robot when fed exact ones: drive_fit.py). With the drive fit the shadows are
its candidates: the path is their posterior-weighted mean, and every reading so far is taken again
against it after each step (the first readings came before the gain was known).

Two corrections for a drive the shadows do not match (off by more than one gain for speed and turn,
as husky_grid's per-episode jitter draws them apart), each off while its prior std is 0:

- the turn (``shadow_turn_std``): the robot's heading readings minus its shadows' heading are a
  constant (the heading bias) plus noise while the shadows turn as it does, and grow with how far
  the shadows have turned where they turn by another rate. Their regression on that angle gives a
  relative turn correction c per robot, and each step of the shadows' path is turned by c times the
  shadows' heading then (:func:`steered`);
- the speed (``shadow_speed_std``): the robot's path is then its shadows' times a speed ratio s
  (both start at the origin), fitted per robot with its bias in one linear Gaussian model of the
  position readings, reading = bias + s * path + noise (:func:`speed_ratio`); the residuals are
  taken against s * path.

``shadow_speed_same_prior`` makes s an evidence-weighted average of the fitted ratio and 1, so that
a robot whose path fits its shadows' keeps s near 1. On husky_grid (seeds 0-2, 256 robots each, a
wrong z_e) the no-shortcut R^2 of the bias on its jittered diff0 is 0.32-0.36 without either
correction, 0.41-0.44 with the turn, 0.82-0.84 with both (speed std 0.15), 0.82-0.83 with the
average (same prior 0.8); on diff0 without the jitter (seed 0) 0.93, 0.93, 0.87 and 0.91. The turn
correction leaves the new robots' first episode within a point (3 seeds); the speed ratio, even
averaged, costs them 0.2-4 points (fixed drives: its variance is all it adds), so
configs/husky_grid.yaml sets only the turn (benchmarks/RESULTS.md, "Identification").

Holonomic slots keep the command odometry and the trained estimator: their odometry is exact already.
"""

from __future__ import annotations

import numpy as np
import torch

from bullet_transfer.adapt.drive_fit import DriveFit, shadow_profile
from bullet_transfer.adapt.sensor_fit import pretrained_covariance, pretrained_heading_std
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch


def steered(path: np.ndarray, shadow_heading: np.ndarray, seen_heading: np.ndarray, heading_std: float,
            turn_std: float) -> tuple[np.ndarray, np.ndarray]:
    """``path`` (T, n, 2, from the origin) with each step turned by c times the shadows' heading
    at mid-step; ``shadow_heading`` and ``seen_heading`` (T, n) are the shadows' and the robot's
    readings, unwrapped. Per slot, heading offsets e = seen - shadow are regressed on the shadow's
    heading, e = h + c * shadow + noise (std ``heading_std``), with a flat prior on h and N(0,
    ``turn_std``^2) on c. Returns the steered path and c (n,)."""
    e = seen_heading - shadow_heading
    T = e.shape[0]
    s1, s2 = shadow_heading.sum(0), (shadow_heading ** 2).sum(0)
    a12, a22 = s1, s2 + (heading_std / turn_std) ** 2
    c = (T * (shadow_heading * e).sum(0) - s1 * e.sum(0)) / (T * a22 - a12 ** 2)
    step = np.diff(path, axis=0)
    angle = 0.5 * (shadow_heading[1:] + shadow_heading[:-1]) * c
    cos, sin = np.cos(angle), np.sin(angle)
    turned = np.stack([cos * step[..., 0] - sin * step[..., 1], sin * step[..., 0] + cos * step[..., 1]], -1)
    return np.concatenate([path[:1], path[:1] + np.cumsum(turned, 0)]), c


def speed_ratio(seen: np.ndarray, path: np.ndarray, noise_var: np.ndarray, prior_precision: np.ndarray,
                prior_eta: np.ndarray, speed_std: float, same_prior: float = 0.0) -> np.ndarray:
    """(n,) the posterior mean of s in reading = bias + s * path + noise: ``seen`` and ``path``
    (T, n, 2), ``noise_var`` (2,) per axis, the bias prior in natural parameters (n, 2), s
    ~ N(1, ``speed_std``^2). In u = s - 1 the model is linear Gaussian, reading - path = bias +
    u * path + noise, and the bias is integrated out per axis in closed form.

    ``same_prior`` > 0: s is the average over two models, s free as above and s = 1 (the shadows'
    speed) with prior probability ``same_prior``, weighted by their evidence (the bias integrated
    out in both), so that a robot whose path fits its shadows' keeps s near 1."""
    iv = 1.0 / noise_var
    r = seen - path
    bias_precision = prior_precision + seen.shape[0] * iv                   # (n, 2)
    cross = path.sum(0) * iv                                                # (n, 2): bias x u
    bias_score = prior_eta + r.sum(0) * iv
    info = (path ** 2 * iv).sum((0, 2)) - (cross ** 2 / bias_precision).sum(1)
    score = (path * r * iv).sum((0, 2)) - (cross * bias_score / bias_precision).sum(1)
    u = score / (info + speed_std ** -2)
    if same_prior <= 0.0:
        return 1.0 + u
    log_evidence_ratio = 0.5 * score * u - 0.5 * np.log1p(speed_std ** 2 * info)   # free over s = 1
    free = 1.0 / (1.0 + same_prior / (1.0 - same_prior) * np.exp(-np.clip(log_evidence_ratio, -50.0, 50.0)))
    return 1.0 + free * u


class ShadowOdometry(CommandOdometry):
    """The odometry of an online rollout whose differential slots are read against their shadows
    (module docstring). ``start`` after each ``batch.reset``, ``step`` with the command the robot
    was sent after each ``batch.step``, then ``rebuild`` the posterior from every reading so far.
    Built once per batch and reused for every episode; ``close`` ends its shadows' worlds."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, drive_fit: DriveFit | None = None,
                 turn_std: float = 0.0, speed_std: float = 0.0, speed_same_prior: float = 0.0):
        super().__init__(batch, diff_accel_limit)  # the holonomic slots' odometry
        self.batch, self.drive_fit = batch, drive_fit
        self.turn_std, self.speed_std, self.speed_same_prior = float(turn_std), float(speed_std), float(speed_same_prior)
        self.heading_std = max(pretrained_heading_std(batch.cfg.pretrain_profiles), 0.01)
        self.slots = np.flatnonzero(~batch.holonomic)
        own = drive_fit is None and len(self.slots)
        self.shadow = NavBatch(batch.cfg, [shadow_profile(batch.profiles[s], 1.0) for s in self.slots],
                               tasks=batch.tasks, rng=np.random.default_rng(0)) if own else None
        variance = np.diag(pretrained_covariance(batch.cfg.pretrain_profiles, "differential"))
        self.log_std = torch.from_numpy(0.5 * np.log(np.maximum(variance, 1e-12))).float()  # (2,)
        self.seen: list[np.ndarray] = []   # each reading's position, differential slots (n, 2)
        self.paths: list[np.ndarray] = []  # their shadows' positions then (n, K, 2)
        self.seen_heading: list[np.ndarray] = []    # each reading's heading (n,)
        self.shadow_heading: list[np.ndarray] = []  # their shadows' then (n, K)

    def _poses(self) -> np.ndarray:
        """(n, K, 3) where each differential slot's shadows are now (K = 1 without the drive fit)."""
        if self.drive_fit is not None:
            return self.drive_fit.shadow.true_pose.reshape(len(self.slots), self.drive_fit.K, 3).copy()
        return self.shadow.true_pose[:, None, :].copy()

    def _weights(self) -> np.ndarray:
        """(n, K) weights over each slot's shadows: the drive fit's posterior, or the one shadow."""
        return self.drive_fit.posterior() if self.drive_fit is not None else np.ones((len(self.slots), 1))

    def _record(self) -> None:
        if not len(self.slots):
            return
        poses = self._poses()
        self.seen.append(self.batch.reading[self.slots, :2].copy())
        self.seen_heading.append(self.batch.reading[self.slots, 2].copy())
        self.paths.append(poses[..., :2])
        self.shadow_heading.append(poses[..., 2])
        self.xy[self.slots] = np.einsum("nk,nkd->nd", self._weights(), self.paths[-1])

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        if self.drive_fit is not None:
            self.drive_fit.start(self.batch)
        elif self.shadow is not None:
            self.shadow.reset(self.batch.task_ids[self.slots])
        self.seen, self.paths, self.seen_heading, self.shadow_heading = [], [], [], []
        self._record()

    def step(self, action: np.ndarray, observed_heading: np.ndarray) -> np.ndarray:
        """After ``batch.step(action)``: the shadows take the same commands (the drive fit's also
        score the robot's new heading)."""
        super().step(action, observed_heading)
        if self.drive_fit is not None:
            self.drive_fit.step(action, self.batch)
        elif self.shadow is not None:
            self.shadow.step(np.asarray(action, dtype=np.float64)[self.slots])
        self._record()
        return self.xy

    def path(self, t: int, prior) -> np.ndarray:
        """(t + 1, n, 2) the differential slots' path up to reading ``t``, as their residuals are
        taken against it now: the shadows' posterior-weighted path, with the turn and speed
        corrections where they are on (module docstring; ``prior`` the bias prior, a
        GaussianPosterior over every slot)."""
        w = self._weights()
        path = np.einsum("nk,tnkd->tnd", w, np.stack(self.paths[:t + 1]))
        if self.turn_std > 0 and t >= 1:
            shadow = np.einsum("nk,tnk->tn", w, np.unwrap(np.stack(self.shadow_heading[:t + 1]), axis=0))
            path, _ = steered(path, shadow, np.unwrap(np.stack(self.seen_heading[:t + 1]), axis=0),
                              self.heading_std, self.turn_std)
        if self.speed_std > 0:
            s = speed_ratio(np.stack(self.seen[:t + 1]), path, np.exp(2.0 * self.log_std.double().numpy()),
                            prior.precision[self.slots].double().numpy(), prior.eta[self.slots].double().numpy(),
                            self.speed_std, self.speed_same_prior)
            path = s[None, :, None] * path
        return path

    def rebuild(self, posterior, prior, features: torch.Tensor, t: int, estimator) -> None:
        """``posterior`` (a GaussianPosterior) after reading ``t``: ``prior`` times one factor per
        reading so far; a differential slot's is its residual against the path now (the drive fit's
        weights may have moved), with the pretrained noise std, and its ``features`` are rewritten to
        that residual; a holonomic slot's is the estimator's, as without the shadow."""
        mean, log_std = estimator(features[:t + 1])
        if len(self.slots):
            residual = np.stack(self.seen[:t + 1]) - self.path(t, prior)
            r = torch.from_numpy(residual).float()
            features[:t + 1, self.slots, :2] = r / estimator.position_scale
            mean[:, self.slots], log_std[:, self.slots] = r, self.log_std
        posterior.rebuild(prior, mean, log_std)

    def close(self) -> None:
        if self.shadow is not None:
            self.shadow.close()
            self.shadow = None
