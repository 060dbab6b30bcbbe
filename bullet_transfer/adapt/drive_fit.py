"""Online fit of a differential robot's drive (identification.descriptor.drive): which drive
gain it has, read off its heading as it drives, and what follows from it, in the first episode
with nothing trained.

The robot's spec sheet (its config's ``max_speed`` and ``max_turn_rate``) and its body are known;
its drive gain (``ActuatorConfig.gain``: a weaker or stronger drive) is not. Friction-limited
wheels make the response to a command far from linear (on the mixed grid's body a command turns
the robot at 0.58 of the commanded rate at gain 1.0 and 0.63 at gain 1.4), so no hand model of
it is fitted. Instead each robot has shadow copies of its own body in a PyBullet world of their
own, one per candidate gain, all starting where it starts (every episode starts at the origin,
heading 0) and sent the same commands. The robot's heading readings score each shadow's heading:
a Gaussian likelihood with the pretrained heading noise, about a constant offset fitted per
shadow, so a heading bias does not enter. The shadow of the right gain replays the robot's
motion exactly (measured: 0.0 m apart after 20 steps; the gain within 0.05-0.12 after 10 steps
of random commands). The posterior over the candidates gives

- the gain estimate (posterior mean, under a log-normal prior around the pretrained gain 1.0);
- the command odometry's drive: the spec sheet times the estimate, instead of the robot's
  configured gain (which an identifier must not read). At every step the episode's odometry is
  replayed at the gain fitted now (:class:`ReplayableOdometry`) and the hardware estimator's
  posterior rebuilt from its residuals, so the first steps, read before the gain was known,
  do not keep a wrong bias in it. The shadows' own positions are exact, but the estimator was
  trained on the command odometry's residuals, and fed exact ones it lost 31 points on a
  gain-0.7 robot's task 1 (mixed grid, seed 0, 100 robots). ``descriptor.odometry: shadow``
  (adapt/shadow_odometry.py) reads them without the estimator, as bias plus sensor noise;
- the command compensation: a drive stronger than the pretrained one is sent every command
  scaled down to the pretrained drive (per axis), by the gain at a quantile of the posterior
  (``compensation_quantile``: lower ones slow a stronger drive's first turns, higher ones let an
  early over-estimate slow a robot with the pretrained drive). With the TRUE gain, the mixed
  grid's diff_new at gain 1.4 (3 seeds, 100 robots) gets exactly the nominal robot's success.
  A weaker drive is sent scaled-up commands only with ``compensate_up``: the policy's saturated
  commands stay at its limit, so only its turns and its approach change. The pretrained drive is
  the spec sheet times the gain, or (``reference: episode_mean``) that times the mean of the
  pretraining's per-episode drive draws: husky_grid's policy, trained on drives weakened by a
  random 0-35 %, stops short of task 2's goal on a robot at the spec sheet's turn rate.
  The fit takes about 10 steps to find a weak drive (gain 0.7), most of the first turn; with
  ``carry_over`` the carried-over episode starts from the first one's posterior.

With ``bodies`` (``identification.descriptor.body: fitted``) the body is fitted too, as a class
among the pretrained bodies of the robot's drive: the candidates are every (body, gain) pair, a
shadow each (the robot's spec sheet, the body swapped), under one prior over the gains and equal
odds over the bodies, so that nothing the fit, the shadow odometry, the path heading or the
compensation reads is the declared body (its reference drive is the most likely body's), and the
acting z_e takes each body's intercept by its posterior (adapt/estimator.py's ActingLatent).

Holonomic robots are not fitted: their command odometry (exact for a known drive) still reads
the configured gain.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np

from bullet_transfer.config import HardwareProfile
from bullet_transfer.config.identification import BODY_WEIGHTINGS, DescriptorConfig, DriveFitConfig
from bullet_transfer.adapt.sensor_fit import pretrained_heading_std
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch


def shadow_profile(profile: HardwareProfile, gain: float) -> HardwareProfile:
    """``profile``'s body and spec sheet at drive ``gain``, with no per-episode drive draw (its
    sensor's readings are never used)."""
    actuator = dataclasses.replace(profile.actuator, gain=float(gain), speed_jitter=0.0, turn_jitter=0.0)
    return dataclasses.replace(profile, name=f"{profile.name}@{gain:g}", actuator=actuator)


def spec_scale(profile: HardwareProfile) -> np.ndarray:
    """Command units per unit action on the spec sheet (gain 1): (speed, speed) holonomic,
    (speed, turn rate) differential."""
    a = profile.actuator
    return np.array([a.max_speed, a.max_speed if profile.drive == "holonomic" else a.max_turn_rate])


def episode_mean_scale(profile: HardwareProfile) -> np.ndarray:
    """The mean of ``profile``'s per-episode drive draws, per axis, as a factor on its drive:
    each episode weakens it by a uniform 0-jitter (a holonomic robot's two axes share the speed's)."""
    a = profile.actuator
    turn = a.speed_jitter if profile.drive == "holonomic" else a.turn_jitter
    return 1.0 - 0.5 * np.array([a.speed_jitter, turn])


def drive_level(profile: HardwareProfile) -> float:
    """log of the mean top speed (m/s) of ``profile``'s drive: its spec sheet times its gain times
    the mean of its per-episode draws. Where the pretrained robots of a drive differ in it, z_e
    carries it (:class:`bullet_transfer.adapt.estimator.BiasToLatent`'s drive column) and a new
    robot's fitted drive selects it (``reference: latent``)."""
    return float(np.log(spec_scale(profile)[0] * profile.actuator.gain * episode_mean_scale(profile)[0]))


def pretrained_scale(pretrained: Sequence[HardwareProfile], profile: HardwareProfile,
                     episode_mean: bool = False) -> np.ndarray:
    """The mean drive (spec times gain; with ``episode_mean`` also times the mean per-episode
    draw) of the pretrained robots of ``profile``'s drive and body (of its drive alone where no
    pretrained robot has its body): the drive the policy knows."""
    same = [p for p in pretrained if (p.drive, p.body) == (profile.drive, profile.body)] or \
        [p for p in pretrained if p.drive == profile.drive]
    if not same:
        raise ValueError(f"no pretrained {profile.drive} robot to compare {profile.name!r}'s drive with")
    return np.mean([spec_scale(p) * p.actuator.gain * (episode_mean_scale(p) if episode_mean else 1.0)
                    for p in same], axis=0)


def pretrained_bodies(pretrained: Sequence[HardwareProfile], drive: str = "differential") -> list:
    """The bodies of the pretrained robots of ``drive``, in the grid's order: the classes a fitted
    body is read among (``identification.descriptor.body: fitted``)."""
    return list(dict.fromkeys(p.body for p in pretrained if p.drive == drive))


def body_label(body) -> str:
    """A body as the identification's details name it: its URDF, or ``default`` (the shipped body)."""
    return "default" if body is None else body.urdf


def fit_settings(drive: DriveFitConfig, pretrained: Sequence[HardwareProfile]) -> tuple:
    """:class:`DriveFit`'s arguments after the batch for a config's drive settings (``drive``)
    on the grid of ``pretrained``: the candidate gains, the pretrained heading noise, the rest."""
    return (drive.gains, pretrained_heading_std(pretrained), drive.prior_std, drive.compensation_quantile,
            drive.reference, drive.compensate_up, drive.carry_over)


class DriveFit:
    """The fit for every differential slot of ``batch`` (see the module docstring). ``start``
    after each ``batch.reset``; ``compensate`` the policy's action before ``batch.step``;
    ``step`` with that sent action after it; ``gain`` and ``odometry_scale`` are the fit so far."""

    def __init__(self, batch: NavBatch, gains: Sequence[float], heading_std: float,
                 prior_std: float = DriveFitConfig.prior_std,
                 compensation_quantile: float = DriveFitConfig.compensation_quantile,
                 reference: str = DriveFitConfig.reference, compensate_up: bool = DriveFitConfig.compensate_up,
                 carry_over: bool = DriveFitConfig.carry_over, bodies: Sequence | None = None,
                 body_compensation: str = DescriptorConfig.body_compensation):
        if reference not in ("spec", "episode_mean", "latent"):
            raise ValueError(f"reference must be 'spec', 'episode_mean' or 'latent', got {reference!r}")
        if bodies is not None and not len(bodies):
            raise ValueError("bodies: at least one candidate body (None: the declared body)")
        if body_compensation not in BODY_WEIGHTINGS:
            raise ValueError(f"body_compensation must be one of {BODY_WEIGHTINGS}, got {body_compensation!r}")
        self.blend_bodies = body_compensation == "posterior"
        self.slots = np.flatnonzero(~batch.holonomic)
        # Candidate k is body k // G at gain k % G (one body, the declared one, without ``bodies``).
        self.bodies = None if bodies is None else list(bodies)
        unique = np.asarray(sorted(set(float(g) for g in gains)), dtype=float)
        self.G = len(unique)
        self.gains = np.tile(unique, len(self.bodies or [None]))
        self.K = len(self.gains)
        self.sigma = max(float(heading_std), 0.01)  # a noiseless heading still leaves the physics' own spread
        self.log_prior = -0.5 * (np.log(self.gains) / prior_std) ** 2
        self.episode_log_prior = self.log_prior  # (K,) or, carried over, (n, K)
        self.carry_over = bool(carry_over)
        self._carried: np.ndarray | None = None
        self.quantile = float(compensation_quantile)
        self.up = bool(compensate_up)
        profiles = [batch.profiles[s] for s in self.slots]
        pretrained = batch.cfg.pretrain_profiles
        self.reference = np.array([pretrained_scale(pretrained, p, reference != "spec")
                                   for p in profiles]).reshape(-1, 2)
        if self.bodies is not None:  # (bodies, n, 2): each candidate body's reference drive
            self.body_reference = np.array([[pretrained_scale(pretrained, dataclasses.replace(p, body=b),
                                                              reference != "spec") for p in profiles]
                                            for b in self.bodies]).reshape(len(self.bodies), -1, 2)
        self.spec = np.array([spec_scale(p) for p in profiles]).reshape(-1, 2)
        # ``latent``: the top speeds z_e carries (drive_level's range over the pretrained robots of
        # the drive); the reference's turn rate per unit of top speed is the pretrained one at it.
        self.latent = reference == "latent"
        levels = [drive_level(p) for p in pretrained if p.drive == "differential"] or [0.0]
        self.speed_range = (float(np.exp(min(levels))), float(np.exp(max(levels))))
        self.shadow = NavBatch(batch.cfg, [shadow_profile(dataclasses.replace(p, body=b), g) for p in profiles
                                           for b in (self.bodies or [p.body]) for g in unique],
                               tasks=batch.tasks, rng=np.random.default_rng(0)) if len(self.slots) else None
        n = len(self.slots)
        self.sum_e, self.sum_e2, self.count = np.zeros((n, self.K)), np.zeros((n, self.K)), 0
        self.first_heading = np.zeros(n)

    def carry(self, posterior: np.ndarray | None) -> None:
        """The next episode's prior: ``posterior`` (n, K), a previous episode's on the same robots,
        where ``carry_over`` is on; the gain prior otherwise, or for None."""
        self._carried = None if posterior is None or not self.carry_over else np.asarray(posterior, dtype=float)

    def start(self, batch: NavBatch) -> None:
        """A new episode in every slot (after ``batch.reset``), from the prior or what ``carry`` left."""
        carried, self._carried = self._carried, None
        self.episode_log_prior = self.log_prior if carried is None else np.log(np.maximum(carried, 1e-300))
        if self.shadow is None:
            return
        self.shadow.reset(np.repeat(batch.task_ids[self.slots], self.K))
        self.first_heading = batch.reading[self.slots, 2].copy()
        self.sum_e[:], self.sum_e2[:], self.count = 0.0, 0.0, 0

    def log_weights(self) -> np.ndarray:
        """(n, K) the log posterior over the candidate gains up to a constant per slot."""
        n = max(self.count, 1)
        rss = self.sum_e2 - self.sum_e ** 2 / n  # about each shadow's own constant offset
        return self.episode_log_prior - 0.5 * rss / self.sigma ** 2

    def posterior(self) -> np.ndarray:
        """(n, K) weights over the candidate gains, from the headings read so far."""
        logp = self.log_weights()
        w = np.exp(logp - logp.max(1, keepdims=True))
        return w / w.sum(1, keepdims=True)

    def gain(self) -> np.ndarray:
        """(n,) the posterior-mean gain of each differential slot."""
        return self.posterior() @ self.gains

    def _by_body(self) -> np.ndarray:
        """(n, bodies, G) the posterior over the candidates, one row of gains per candidate body."""
        return self.posterior().reshape(len(self.slots), -1, self.G)

    def body_posterior(self) -> np.ndarray:
        """(n, bodies) each differential slot's posterior over the candidate bodies (``bodies``;
        one column, the declared body, without them)."""
        return self._by_body().sum(2)

    def compensation(self) -> np.ndarray:
        """(n, 2) factor on each differential slot's action: the pretrained drive over the drive
        at the posterior's ``compensation_quantile`` gain, where that is below 1 (any, with
        ``compensate_up``)."""
        by_body = self._by_body()  # once per step: the gain's quantile and the body both read it
        return self._factor(self._quantile_gain(by_body.sum(1)), by_body.sum(2))

    def compensation_for(self, gain: np.ndarray) -> np.ndarray:
        """(n, 2) the compensation of each differential slot were its drive gain ``gain`` (n,)."""
        return self._factor(gain, None if self.bodies is None else self.body_posterior())

    def _factor(self, gain: np.ndarray, body_posterior: np.ndarray | None) -> np.ndarray:
        """The compensation at ``gain`` (n,), to the pretrained drive of the declared body, or with
        ``bodies`` of the most likely one under ``body_posterior`` (n, bodies), or (``body_compensation``
        ``posterior``) to every body's drive weighted by it."""
        drive = self.spec * np.asarray(gain, dtype=float)[:, None]
        if self.bodies is None:
            reference = self.reference
        elif self.blend_bodies:
            reference = np.einsum("nb,bnk->nk", body_posterior, self.body_reference)
        else:
            reference = self.body_reference[np.argmax(body_posterior, 1), np.arange(len(self.slots))]
        if self.latent:  # to the drive z_e stands for: its top speed in range, the pretrained turn at it
            speed = np.clip(drive[:, 0], *self.speed_range)
            factor = np.stack([speed, speed * (reference[:, 1] / reference[:, 0])], 1) / drive
        else:
            factor = reference / drive
        return factor if self.up else np.minimum(1.0, factor)

    def acting_gain(self) -> np.ndarray:
        """(n,) the gain the compensation acts on: the ``compensation_quantile`` of the posterior
        over the gains (the bodies summed out)."""
        return self._quantile_gain(self._by_body().sum(1))

    def _quantile_gain(self, marginal: np.ndarray) -> np.ndarray:
        """(n,) the gain at ``compensation_quantile`` of each slot's posterior over the gains (n, G)."""
        at = np.argmax(np.cumsum(marginal, 1) >= self.quantile - 1e-12, axis=1)
        return self.gains[at]

    def slot_levels(self, n: int) -> np.ndarray:
        """(n,) each of the batch's ``n`` slots' drive level (``drive_level``) at :meth:`acting_gain`,
        for the acting z_e where ``reference`` is ``latent``; NaN elsewhere (holonomic, or another
        reference: the map's mean level)."""
        out = np.full(n, np.nan)
        if self.latent and len(self.slots):
            out[self.slots] = np.log(self.spec[:, 0] * self.acting_gain())
        return out

    def compensate(self, action: np.ndarray) -> np.ndarray:
        """The action the robot is sent: ``action`` clipped to the policy's range, scaled by each
        differential slot's compensation and clipped again (holonomic slots unchanged)."""
        if self.shadow is None:
            return action
        sent = np.array(action, dtype=np.float64)
        sent[self.slots] = np.clip(np.clip(sent[self.slots], -1.0, 1.0) * self.compensation(), -1.0, 1.0)
        return sent.astype(np.asarray(action).dtype)

    def step(self, sent: np.ndarray, batch: NavBatch) -> None:
        """After ``batch.step(sent)``: the shadows take the same commands, and the robot's new
        heading reading scores them."""
        if self.shadow is None:
            return
        self.shadow.step(np.repeat(np.asarray(sent, dtype=np.float64)[self.slots], self.K, axis=0))
        predicted = self.shadow.true_pose[:, 2].reshape(-1, self.K)
        seen = (batch.reading[self.slots, 2] - self.first_heading)[:, None]
        e = np.angle(np.exp(1j * (seen - predicted)))  # the first reading's offset rides in every e
        self.sum_e += e
        self.sum_e2 += e * e
        self.count += 1

    def slot_gains(self, n: int) -> np.ndarray:
        """(n,) the fitted gain of each of the batch's ``n`` slots, NaN where not fitted (holonomic)."""
        out = np.full(n, np.nan)
        out[self.slots] = self.gain()
        return out

    def odometry_scale(self) -> np.ndarray:
        """(n, 2) command units per unit action for each differential slot's command odometry:
        its spec sheet times the fitted gain."""
        return self.spec * self.gain()[:, None]

    def close(self) -> None:
        if self.shadow is not None:
            self.shadow.close()


class ReplayableOdometry(CommandOdometry):
    """The command odometry, which keeps what it was given this episode so that the whole path
    can be dead-reckoned again at another drive (``replayed``)."""

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        self.log: list[tuple] = [("start", np.array(observed_heading, dtype=float))]

    def reheading(self, observed_heading: np.ndarray) -> None:
        super().reheading(observed_heading)
        self.log.append(("reheading", np.array(observed_heading, dtype=float)))

    def step(self, action: np.ndarray, observed_heading: np.ndarray) -> np.ndarray:
        self.log.append(("step", np.array(action, dtype=float), np.array(observed_heading, dtype=float)))
        return super().step(action, observed_heading)

    def replayed(self, scale: np.ndarray) -> list[np.ndarray]:
        """The positions after the start and after each step so far, dead-reckoned again with
        ``scale`` (N, 2) command units per unit action."""
        again = copy.copy(self)  # its settings; its own state arrays, which start() and step() write in place
        again.scale, again.xy, again.v = np.asarray(scale, dtype=float), np.zeros_like(self.xy), np.zeros_like(self.v)
        path = []
        for kind, *args in self.log:  # CommandOdometry's own methods: the replay is not logged
            if kind == "start":
                CommandOdometry.start(again, *args)
                path.append(again.xy.copy())
            elif kind == "reheading":
                CommandOdometry.reheading(again, *args)
            else:
                path.append(CommandOdometry.step(again, *args).copy())
        return path


class FittedOdometry(ReplayableOdometry):
    """The command odometry of an online rollout with a drive fit: before each step it drives the
    fitted slots at the gain fitted so far, after it the fit reads the new heading; ``rebuild``
    takes every residual of the episode again against the path replayed at the gain fitted now."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, fit: DriveFit):
        super().__init__(batch, diff_accel_limit)
        self.batch, self.fit = batch, fit

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        self.fit.start(self.batch)
        self.seen = [self.batch.reading[:, :2].copy()]

    def step(self, action: np.ndarray, observed_heading: np.ndarray) -> np.ndarray:
        self.scale[self.fit.slots] = self.fit.odometry_scale()  # the fit so far, never the configured gain
        xy = super().step(action, observed_heading)
        self.fit.step(action, self.batch)
        self.seen.append(self.batch.reading[:, :2].copy())
        return xy

    def rebuild(self, posterior, prior, features, t: int, estimator) -> None:
        """``posterior`` (a GaussianPosterior) after reading ``t``: ``prior`` times the estimator's
        factor of every reading so far, each against the replayed path; ``features[:t + 1]``
        (T + 1, B, F) are rewritten to theirs."""
        scale = self.scale.copy()
        scale[self.fit.slots] = self.fit.odometry_scale()
        T, holonomic = self.batch.episode_length, self.batch.holonomic
        for k, (reading, xy) in enumerate(zip(self.seen, self.replayed(scale))):
            features[k] = estimator.features(reading - xy, k / T, holonomic)
        posterior.rebuild(prior, *estimator(features[:t + 1]))
