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

Holonomic slots keep the command odometry and the trained estimator: their odometry is exact already.
"""

from __future__ import annotations

import numpy as np
import torch

from bullet_transfer.adapt.drive_fit import DriveFit, shadow_profile
from bullet_transfer.adapt.sensor_fit import pretrained_covariance
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch


class ShadowOdometry(CommandOdometry):
    """The odometry of an online rollout whose differential slots are read against their shadows
    (module docstring). ``start`` after each ``batch.reset``, ``step`` with the command the robot
    was sent after each ``batch.step``, then ``rebuild`` the posterior from every reading so far.
    Built once per batch and reused for every episode; ``close`` ends its shadows' worlds."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, drive_fit: DriveFit | None = None):
        super().__init__(batch, diff_accel_limit)  # the holonomic slots' odometry
        self.batch, self.drive_fit = batch, drive_fit
        self.slots = np.flatnonzero(~batch.holonomic)
        own = drive_fit is None and len(self.slots)
        self.shadow = NavBatch(batch.cfg, [shadow_profile(batch.profiles[s], 1.0) for s in self.slots],
                               tasks=batch.tasks, rng=np.random.default_rng(0)) if own else None
        variance = np.diag(pretrained_covariance(batch.cfg.pretrain_profiles, "differential"))
        self.log_std = torch.from_numpy(0.5 * np.log(np.maximum(variance, 1e-12))).float()  # (2,)
        self.seen: list[np.ndarray] = []   # each reading's position, differential slots (n, 2)
        self.paths: list[np.ndarray] = []  # their shadows' positions then (n, K, 2)

    def _positions(self) -> np.ndarray:
        """(n, K, 2) where each differential slot's shadows are now (K = 1 without the drive fit)."""
        if self.drive_fit is not None:
            return self.drive_fit.shadow.true_pose[:, :2].reshape(len(self.slots), self.drive_fit.K, 2).copy()
        return self.shadow.true_pose[:, None, :2].copy()

    def _weights(self) -> np.ndarray:
        """(n, K) weights over each slot's shadows: the drive fit's posterior, or the one shadow."""
        return self.drive_fit.posterior() if self.drive_fit is not None else np.ones((len(self.slots), 1))

    def _record(self) -> None:
        if not len(self.slots):
            return
        self.seen.append(self.batch.reading[self.slots, :2].copy())
        self.paths.append(self._positions())
        self.xy[self.slots] = np.einsum("nk,nkd->nd", self._weights(), self.paths[-1])

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        if self.drive_fit is not None:
            self.drive_fit.start(self.batch)
        elif self.shadow is not None:
            self.shadow.reset(self.batch.task_ids[self.slots])
        self.seen, self.paths = [], []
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

    def rebuild(self, posterior, prior, features: torch.Tensor, t: int, estimator) -> None:
        """``posterior`` (a GaussianPosterior) after reading ``t``: ``prior`` times one factor per
        reading so far; a differential slot's is its residual against the path now (the drive fit's
        weights may have moved), with the pretrained noise std, and its ``features`` are rewritten to
        that residual; a holonomic slot's is the estimator's, as without the shadow."""
        mean, log_std = estimator(features[:t + 1])
        if len(self.slots):
            w = self._weights()
            residual = np.stack(self.seen[:t + 1]) - np.einsum("nk,tnkd->tnd", w, np.stack(self.paths[:t + 1]))
            r = torch.from_numpy(residual).float()
            features[:t + 1, self.slots, :2] = r / estimator.position_scale
            mean[:, self.slots], log_std[:, self.slots] = r, self.log_std
        posterior.rebuild(prior, mean, log_std)

    def close(self) -> None:
        if self.shadow is not None:
            self.shadow.close()
            self.shadow = None
