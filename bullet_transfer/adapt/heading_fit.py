"""A differential robot's heading bias, read online by the ``descriptor`` identifier in the first
episode with nothing trained: standing at the start (StandingHeading, the default) or along its
path without standing still (PathHeading, ``identification.descriptor.heading: path``).

Standing (StandingHeading, below) reads the heading bias where the true heading is known, at
the start, so it has only the readings of the steps it stands for, and a robot decides from its
first reading alone whether to stand. At 0.1 rad, two pretrained heading-noise stds,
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

The shadow is only right if the robot's drive is its spec sheet's. A weaker drive turns less
(a gain-0.7 robot of the mixed grid turned 0.15 times as far as its shadow under random
commands), and its differences drift as it turns. A drive check (``path_lost_z``) catches that:
the differences so far, regressed on how far the shadow has turned, have a significant slope, or
their spread is beyond the pretrained noise's. Such a robot keeps the readings taken before its
shadow first turned (at least the first, at the start), the estimate standing would have had.
With the drive fit on (``descriptor.drive.gains``), its shadows serve instead: the heading of
the candidate gain the posterior puts most weight on. Holonomic robots read no heading.
"""

from __future__ import annotations

import numpy as np

from bullet_transfer.adapt.drive_fit import DriveFit, shadow_profile
from bullet_transfer.adapt.sensor_fit import heading_bias_at_start, pretrained_heading_std, wrap_angle
from bullet_transfer.config.identification import DescriptorConfig
from bullet_transfer.envs.nav_batch import NavBatch


class StandingHeading:
    """Online reading of each slot's heading bias (descriptor): a differential robot whose first
    heading reading is more than ``stand_z`` pretrained heading-noise stds from 0 stands (action
    0) for ``stand_steps`` steps, reading its sensor at the known start (heading 0); the others
    drive on with their one standing reading. ``bias()`` after those steps: ``base`` plus each
    slot's estimate (adapt/sensor_fit.py's heading_bias_at_start, ``heading_z``). One reading
    alone, always applied, put a 0.05 rad noise draw into every later heading: 0.99 -> 0.925 on
    the mixed grid's diff_new, seed 0."""

    def __init__(self, batch: NavBatch, base, stand_steps: int, stand_z: float, heading_z: float):
        self.noise_std, self.z = pretrained_heading_std(batch.cfg.pretrain_profiles), heading_z
        self.steps, self.base = stand_steps, base
        self.holonomic = batch.holonomic
        self.readings = [batch.reading[:, 2] - base]
        self.stands = ~self.holonomic & (np.abs(wrap_angle(self.readings[0])) > stand_z * self.noise_std)

    def hold(self, t: int, action: np.ndarray) -> np.ndarray:
        """The action with every standing robot's replaced by 0 while it stands."""
        return np.where(self.stands[:, None], 0.0, action).astype(action.dtype) if t < self.steps else action

    def step(self, t: int, sent: np.ndarray, batch: NavBatch) -> None:
        """After the env step of step ``t``."""
        if t < self.steps:
            self.readings.append(batch.reading[:, 2] - self.base)

    def bias_at(self, t: int) -> np.ndarray | None:
        """Before step ``t``: the heading bias to take off from now on, None while it stands."""
        return self.bias() if t == self.steps else None

    def bias(self) -> np.ndarray:
        h = np.stack(self.readings)  # the robots that stood read all of it, the others their first row
        stood = heading_bias_at_start(h, self.stands, self.noise_std, self.z)
        drove = heading_bias_at_start(h[:1], ~self.holonomic & ~self.stands, self.noise_std, self.z)
        return self.base + stood + drove


class PathHeading:
    """The heading-bias estimate of every differential slot of ``batch`` (module docstring).
    ``start(batch, base)`` after each ``batch.reset`` (``base``: the heading bias the correction
    already takes off); ``step(t, sent, batch)`` after each ``batch.step(sent)`` (after the drive
    fit's step, whose shadows it may read); ``bias()`` is the heading bias to take off now. The
    rollout (adapt/online.py's run_online) reads it as it reads a standing robot's: ``hold``,
    ``step``, ``bias_at``."""

    def __init__(self, batch: NavBatch, heading_std: float, z: float, prior_weight: float,
                 lost_z: float = DescriptorConfig.path_lost_z, drive_fit: DriveFit | None = None,
                 stepped_shadow: NavBatch | None = None, refit: bool = False):
        self.slots = np.flatnonzero(~batch.holonomic)
        self.sigma0 = max(float(heading_std), 0.01)  # a noiseless heading still leaves the physics' own spread
        self.z, self.weight, self.lost_z = float(z), float(prior_weight), float(lost_z)
        self.drive_fit = drive_fit
        # ``refit`` (drive.heading_refit): every candidate gain's offsets kept, the estimate read
        # against the gain the fit leads with now (_refit_estimate)
        self.refit = bool(refit) and drive_fit is not None
        # ``stepped_shadow``: the same spec-sheet shadows, reset and stepped by another helper before
        # this one reads them (the shadow odometry's): not built, stepped or closed twice.
        self.stepped_shadow = stepped_shadow
        own = drive_fit is None and stepped_shadow is None and len(self.slots)
        self.shadow = NavBatch(batch.cfg, [shadow_profile(batch.profiles[s], 1.0) for s in self.slots],
                               tasks=batch.tasks, rng=np.random.default_rng(0)) if own else None
        self.base: np.ndarray = np.zeros(batch.n)
        self._reset_sums()

    @classmethod
    def from_config(cls, batch: NavBatch, cfg, z: float, prior_weight: float,
                    drive_fit: DriveFit | None = None, stepped_shadow: NavBatch | None = None) -> "PathHeading":
        """The reader of ``batch`` with ``cfg``'s pretrained heading noise and drive check."""
        return cls(batch, pretrained_heading_std(cfg.pretrain_profiles), z, prior_weight,
                   cfg.identification.descriptor.path_lost_z, drive_fit, stepped_shadow,
                   cfg.identification.descriptor.drive.heading_refit)

    def _reset_sums(self) -> None:
        k = len(self.slots)
        # each slot's offsets d as differences from its first one (ref): small angles, plain sums;
        # "still": the readings taken before the shadow's heading first left half a noise std of 0
        self.ref, self.count = np.zeros(k), np.zeros(k)
        self.sum_d, self.sum_d2, self.still_d, self.still_n = np.zeros(k), np.zeros(k), np.zeros(k), np.zeros(k)
        # the drive check: the offsets regressed on how far the shadow has turned (u, unwrapped)
        self.turn, self.sum_u, self.sum_u2, self.sum_ud = np.zeros(k), np.zeros(k), np.zeros(k), np.zeros(k)
        self.last: np.ndarray | None = None  # the shadow's heading at the previous reading
        self.offsets: list[np.ndarray] = []  # refit: (k, K) each reading's offset against every candidate
        self.lost, self.turned_away = np.zeros(k, dtype=bool), np.zeros(k, dtype=bool)

    def start(self, batch: NavBatch, base) -> None:
        """A new episode in every slot: the first reading, at the known heading 0."""
        self.base = np.broadcast_to(np.asarray(base, dtype=float), (batch.n,)).copy()
        self._reset_sums()
        if self.shadow is not None:
            self.shadow.reset(batch.task_ids[self.slots])
        self._add(batch, np.zeros(len(self.slots)))
        if self.refit:
            self._keep(batch, np.zeros((len(self.slots), self.drive_fit.K)))

    def _keep(self, batch: NavBatch, poses: np.ndarray) -> None:
        reading = batch.reading[self.slots, 2] - self.base[self.slots]
        self.offsets.append(wrap_angle(reading[:, None] - poses))

    def step(self, t: int, sent: np.ndarray, batch: NavBatch) -> None:
        """After ``batch.step(sent)``: the shadows take the same commands; the new reading is added."""
        if not len(self.slots):
            return
        if self.drive_fit is not None:  # its shadows stepped already (FittedOdometry.step)
            fit = self.drive_fit
            poses = fit.shadow.true_pose[:, 2].reshape(-1, fit.K)
            predicted = poses[np.arange(len(self.slots)), np.argmax(fit.posterior(), 1)]
            if self.refit:
                self._keep(batch, poses)
        elif self.stepped_shadow is not None:  # stepped already (ShadowOdometry.step)
            predicted = self.stepped_shadow.true_pose[:, 2]
        else:
            self.shadow.step(np.asarray(sent, dtype=np.float64)[self.slots])
            predicted = self.shadow.true_pose[:, 2]
        self._add(batch, predicted)

    def _add(self, batch: NavBatch, predicted: np.ndarray) -> None:
        e = wrap_angle(batch.reading[self.slots, 2] - self.base[self.slots] - predicted)
        if self.last is None:
            self.ref = e.copy()
        else:
            self.turn += wrap_angle(predicted - self.last)
        self.last = predicted.copy()  # the shadow writes its poses in place
        d, u, use = wrap_angle(e - self.ref), self.turn, ~self.lost
        for total, x in ((self.sum_d, d), (self.sum_d2, d * d), (self.sum_u, u), (self.sum_u2, u * u), (self.sum_ud, u * d)):
            total += np.where(use, x, 0.0)
        self.count += use
        self.lost |= self._drive_differs()
        self.turned_away |= np.abs(wrap_angle(predicted)) > 0.5 * self.sigma0
        still = ~self.turned_away
        self.still_d += np.where(still, d, 0.0)
        self.still_n += still

    def _drive_differs(self) -> np.ndarray:
        """(k,) the robot does not turn as its shadow does (a drive unlike its spec sheet, without
        the drive fit), so its offsets drift: regressed on how far the shadow has turned they have
        a slope more than ``lost_z`` standard errors from 0, or a spread beyond the pretrained
        heading noise's at ``lost_z`` normal stds of the chi-square (a drift that is not
        proportional to the turn: a friction-limited drive that only turns at large commands)."""
        n = np.maximum(self.count, 1)
        sxx = np.maximum(self.sum_u2 - self.sum_u ** 2 / n, 1e-12)
        sxd = self.sum_ud - self.sum_u * self.sum_d / n
        sdd = np.clip(self.sum_d2 - self.sum_d ** 2 / n, 0.0, None)
        slope = sxd / sxx
        rss = np.clip(sdd - slope * sxd, 0.0, None)
        sigma = np.sqrt((self.weight * self.sigma0 ** 2 + rss) / (self.weight + np.maximum(n - 2, 0)))
        sloped = np.abs(slope) > self.lost_z * sigma / np.sqrt(sxx)
        # the chi-square quantile ``lost_z`` normal stds up, per degree of freedom (Wilson-Hilferty)
        dof = np.maximum(n - 1, 1)
        quantile = (1 - 2 / (9 * dof) + self.lost_z * np.sqrt(2 / (9 * dof))) ** 3
        spread = sdd / dof > self.sigma0 ** 2 * quantile
        return (self.count > 2) & (sloped | spread)

    def _moments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k,) each slot's mean offset from its first, the noise std (the spread about that mean
        pooled with ``prior_weight`` pseudo-readings of the pretrained heading noise) and the
        readings behind them: every reading along the path, or, where the drive check failed, the
        still ones only (the drive does not matter before the robot turns)."""
        n = np.maximum(np.where(self.lost, self.still_n, self.count), 1)
        mean = np.where(self.lost, self.still_d, self.sum_d) / n
        spread = np.where(self.lost, 0.0, np.clip(self.sum_d2 - n * mean ** 2, 0.0, None))
        return mean, self._pooled_std(spread, n), n

    def _pooled_std(self, spread: np.ndarray, n) -> np.ndarray:
        """The noise std from ``spread`` (sum of squares about the mean of ``n`` readings) pooled
        with ``prior_weight`` pseudo-readings of the pretrained heading noise."""
        return np.sqrt((self.weight * self.sigma0 ** 2 + spread) / (self.weight + n - 1))

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(k,) mean heading offset of each differential slot so far and its standard error."""
        if self.refit and self.offsets:
            return self._refit_estimate()
        mean, sigma, n = self._moments()
        return wrap_angle(self.ref + mean), sigma / np.sqrt(n)

    def _refit_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`estimate` over every reading so far against the shadow of the gain the drive
        fit leads with now, the noise std pooled with the pretrained one as in :meth:`_moments`."""
        lead = np.argmax(self.drive_fit.posterior(), 1)
        e = np.stack(self.offsets)[:, np.arange(len(self.slots)), lead]  # (readings, k)
        d, n = wrap_angle(e - e[0]), len(e)
        mean = d.mean(0)
        spread = np.clip((d * d).sum(0) - n * mean ** 2, 0.0, None)
        return wrap_angle(e[0] + mean), self._pooled_std(spread, n) / np.sqrt(n)

    def hold(self, t: int, action: np.ndarray) -> np.ndarray:
        """No robot stands: ``action`` unchanged."""
        return action

    def bias_at(self, t: int) -> np.ndarray:
        """Before step ``t``: the estimate after every reading so far."""
        return self.bias()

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


def heading_reader(batch: NavBatch, base, path_heading: PathHeading | None, standing: bool,
                    *stand_settings) -> StandingHeading | PathHeading | None:
    """The rollout's heading reader (``hold``, ``step``, ``bias_at``), started after the reset:
    standing at the start (``stand_settings``: steps, stand_z, heading_z), along the path, or none."""
    if standing:
        return StandingHeading(batch, base, *stand_settings)
    if path_heading is not None:
        path_heading.start(batch, base)
    return path_heading
