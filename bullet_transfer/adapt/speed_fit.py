"""Online fit of a differential robot's forward speed (identification.descriptor.speed), read off
its position readings as it drives, in the first episode with nothing trained.

Why: the command odometry dead-reckons a differential robot at its spec sheet's speed. A robot
slower than that (a per-episode weakening of the drive, a weaker gain, Husky's skid-steer) is
overstated all along its path, so the residual reading - odometry is the bias plus a drift, and
the hardware estimator takes the drift for bias. Measured on husky_grid, seed 0, task 1, 300
robots: diff0's bias estimate after the first episode is off by (0.164, -0.104) m on average;
with the odometry at each episode's true speed, by (0.064, 0.022), and task 1's success rises
from 0.907 to 0.963.

Each candidate speed gain g dead-reckons a path x_t(g) of its own (the spec sheet's speed times
g, along the observed headings as the command odometry goes). A reading is r_t = b + x_t + noise
with b the constant bias, so each candidate is scored by the residual sum of squares of
r_t - x_t(g) about its own mean (the bias drops out), under the pretrained position noise and a
log-normal prior around g = 1. The odometry's path is then the posterior-weighted mean of the
candidates' paths, and at every reading the estimator's posterior is rebuilt from every residual
of the episode against it (drive_fit.rebuild_posterior, as the drive fit does). The heading
plays no part: the odometry reads the observed heading, so a turn-rate gain does not move it.

Holonomic robots are not fitted (their odometry is exact for a known drive): every candidate's
path is the same there.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bullet_transfer.adapt.drive_fit import rebuild_posterior
from bullet_transfer.adapt.sensor_fit import pretrained_covariance
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch


class SpeedFittedOdometry(CommandOdometry):
    """The command odometry of an online rollout with the speed fit: one command odometry per
    candidate gain beside it, and ``xy`` their posterior-weighted mean (see the module docstring).
    ``rebuild`` after each reading, as with drive_fit.FittedOdometry."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, gains: Sequence[float], prior_std: float):
        super().__init__(batch, diff_accel_limit)
        self.batch = batch
        self.gains = np.asarray(sorted(set(float(g) for g in gains)), dtype=float)
        self.log_prior = -0.5 * (np.log(self.gains) / prior_std) ** 2
        diff = ~batch.holonomic
        self.candidates = []
        for g in self.gains:
            c = CommandOdometry(batch, diff_accel_limit)
            c.scale[diff, 0] *= g
            self.candidates.append(c)
        # Position noise variance per slot: the pretrained sensors' of its drive, per axis mean.
        self.noise_var = np.array([np.trace(pretrained_covariance(batch.cfg.pretrain_profiles, p.drive)) / 2.0
                                   for p in batch.profiles])
        self.weights = self._prior_weights()

    def _prior_weights(self) -> np.ndarray:
        w = np.exp(self.log_prior - self.log_prior.max())
        return np.broadcast_to(w / w.sum(), (self.batch.n, len(self.gains))).copy()

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        for c in self.candidates:
            c.start(observed_heading)
        self.weights = self._prior_weights()
        self.paths = [np.stack([c.xy.copy() for c in self.candidates], 1)]  # each (B, K, 2)
        self.seen = [self.batch.reading[:, :2].copy()]
        self.xy = self._mean_path(-1)

    def reheading(self, observed_heading: np.ndarray) -> None:
        super().reheading(observed_heading)
        for c in self.candidates:
            c.reheading(observed_heading)

    def step(self, action: np.ndarray, observed_heading: np.ndarray) -> np.ndarray:
        super().step(action, observed_heading)
        self.paths.append(np.stack([c.step(action, observed_heading).copy() for c in self.candidates], 1))
        self.seen.append(self.batch.reading[:, :2].copy())
        self.xy = self._mean_path(-1)
        return self.xy

    def _mean_path(self, k: int) -> np.ndarray:
        return np.einsum("bk,bkd->bd", self.weights, self.paths[k])

    def gain(self) -> np.ndarray:
        """(B,) the posterior-mean speed gain of each slot, NaN where not fitted (holonomic)."""
        return np.where(self.batch.holonomic, np.nan, self.weights @ self.gains)

    def rebuild(self, posterior, prior, features, t: int, estimator) -> None:
        """After reading ``t``: the candidates' posterior from readings 0..t, the mean path from
        it, ``features[:t + 1]`` rewritten to the residuals against that path and ``posterior``
        rebuilt from them."""
        d = np.stack(self.seen[:t + 1])[:, :, None] - np.stack(self.paths[:t + 1])  # (t + 1, B, K, 2)
        rss = ((d - d.mean(0)) ** 2).sum((0, 3))                                    # (B, K)
        logp = self.log_prior - 0.5 * rss / self.noise_var[:, None]
        w = np.exp(logp - logp.max(1, keepdims=True))
        self.weights = w / w.sum(1, keepdims=True)
        T, holonomic = self.batch.episode_length, self.batch.holonomic
        for k in range(t + 1):
            features[k] = estimator.features(self.seen[k] - self._mean_path(k), k / T, holonomic)
        self.xy = self._mean_path(t)
        rebuild_posterior(posterior, prior, features, t, estimator)
