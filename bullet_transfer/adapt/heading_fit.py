"""A differential robot's heading bias read along its path (``identification.descriptor.heading:
path``), in the first episode with nothing trained and without standing still.

Standing (adapt/online.py's StandingHeading) reads the heading bias where the true heading is
known, at the start, so it has only the readings of the steps it stands for, and a robot decides
from its first reading alone whether to stand. At 0.1 rad, two pretrained heading-noise stds,
about one robot in six reads less than one std at first, drives on, and keeps its bias all
episode (mixed4_extended's diff_out_heading: first episode 0.82-0.96).

Along the path the true heading is known too: every episode starts at heading 0, and a shadow
copy of the robot's body (its spec-sheet drive, in a PyBullet world of its own) sent the same
commands turns exactly as the robot does (adapt/drive_fit.py measured 0.0 m apart after 20
steps). Every reading minus the shadow's heading is the bias plus one draw of the heading noise,
so after t steps the bias is the mean of t + 1 such differences, at a standard error of the
noise over sqrt(t + 1), and the robot never stops. The estimate is applied where it is
``heading_z`` standard errors from 0 (the noise std a running estimate from the differences,
with ``noise_weight`` pseudo-readings of the pretrained one), at every step.

With the drive fit on (``descriptor.drive.gains``), its shadows serve: the heading of the
candidate gain the posterior puts most weight on. Holonomic robots read no heading.
"""

from __future__ import annotations

import numpy as np

from bullet_transfer.adapt.drive_fit import DriveFit, shadow_profile
from bullet_transfer.adapt.sensor_fit import wrap_angle
from bullet_transfer.envs.nav_batch import NavBatch


class PathHeading:
    """The heading-bias estimate of every differential slot of ``batch`` (module docstring).
    ``start(batch, base)`` after each ``batch.reset`` (``base``: the heading bias the correction
    already takes off); ``step(sent, batch)`` after each ``batch.step(sent)`` (after the drive
    fit's step, whose shadows it may read); ``bias()`` is the heading bias to take off now."""

    def __init__(self, batch: NavBatch, heading_std: float, z: float, prior_weight: float,
                 drive_fit: DriveFit | None = None):
        self.slots = np.flatnonzero(~batch.holonomic)
        self.sigma0 = max(float(heading_std), 0.01)  # a noiseless heading still leaves the physics' own spread
        self.z, self.weight, self.drive_fit, self.n = float(z), float(prior_weight), drive_fit, batch.n
        own = drive_fit is None and len(self.slots)
        self.shadow = NavBatch(batch.cfg, [shadow_profile(batch.profiles[s], 1.0) for s in self.slots],
                               tasks=batch.tasks, rng=np.random.default_rng(0)) if own else None
        self.base: np.ndarray = np.zeros(batch.n)
        self._reset_sums()

    def _reset_sums(self) -> None:
        k = len(self.slots)
        self.sum_cos, self.sum_sin, self.sum_sq, self.count = np.zeros(k), np.zeros(k), np.zeros(k), 0

    def start(self, batch: NavBatch, base) -> None:
        """A new episode in every slot: the first reading, at the known heading 0."""
        self.base = np.broadcast_to(np.asarray(base, dtype=float), (batch.n,)).copy()
        self._reset_sums()
        if self.shadow is not None:
            self.shadow.reset(batch.task_ids[self.slots])
        self._add(batch, np.zeros(len(self.slots)))

    def step(self, sent: np.ndarray, batch: NavBatch) -> None:
        """After ``batch.step(sent)``: the shadows take the same commands; the new reading is added."""
        if not len(self.slots):
            return
        if self.drive_fit is not None:  # its shadows stepped already (FittedOdometry.step)
            fit = self.drive_fit
            poses = fit.shadow.true_pose[:, 2].reshape(-1, fit.K)
            predicted = poses[np.arange(len(self.slots)), np.argmax(fit.posterior(), 1)]
        else:
            self.shadow.step(np.asarray(sent, dtype=np.float64)[self.slots])
            predicted = self.shadow.true_pose[:, 2]
        self._add(batch, predicted)

    def _add(self, batch: NavBatch, predicted: np.ndarray) -> None:
        e = wrap_angle(batch.reading[self.slots, 2] - self.base[self.slots] - predicted)
        self.sum_cos += np.cos(e)
        self.sum_sin += np.sin(e)
        self.sum_sq += e * e
        self.count += 1

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(k,) mean heading offset of each differential slot so far and its standard error."""
        n = max(self.count, 1)
        mean = np.arctan2(self.sum_sin, self.sum_cos)
        # the spread about the mean of the readings so far (sum of squares of e, less n mean^2:
        # the differences are small angles), pooled with the pretrained noise's pseudo-readings
        spread = np.clip(self.sum_sq - n * mean ** 2, 0.0, None)
        sigma = np.sqrt((self.weight * self.sigma0 ** 2 + spread) / (self.weight + n - 1))
        return mean, sigma / np.sqrt(n)

    def bias(self) -> np.ndarray:
        """(B,) the heading bias to take off every heading now: ``base`` plus each differential
        slot's estimate where it is ``z`` standard errors from 0."""
        out = self.base.copy()
        if len(self.slots):
            mean, stderr = self.estimate()
            out[self.slots] += np.where(np.abs(mean) > self.z * stderr, mean, 0.0)
        return out

    def close(self) -> None:
        if self.shadow is not None:
            self.shadow.close()
            self.shadow = None
