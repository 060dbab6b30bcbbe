"""Sensor models for a batch of robots: bias, full-covariance noise, heading error and faults.

One :class:`SensorArray` serves every slot of a batched env, so a reading for all N robots is
a handful of numpy operations. All randomness comes from the generator passed in (the env's
``np_random``), so a seeded env reproduces its readings exactly.

A reading is produced in this order (each stage optional per profile):

1. fresh   = (1 + scale_error) * true_xy + bias + drift + L @ n,  n ~ N(0, I), L L^T = covariance
   heading = true_yaw + heading_bias + heading_std * n_h   (holonomic: constant 0)
   drift  += drift_std * N(0, I)                            (a slow random walk)
2. dropout: with probability p the sensor repeats its previous reading instead;
3. latency: the reading handed out at step t is the one produced at step t - k.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bullet_transfer.config import HardwareProfile


def covariance_factor(cov: np.ndarray) -> np.ndarray:
    """A matrix L with L @ L.T == cov, also for singular (PSD) covariances."""
    w, v = np.linalg.eigh(cov)
    return v @ np.diag(np.sqrt(np.clip(w, 0.0, None)))


class SensorArray:
    """Per-slot sensor parameters and state for N robots."""

    def __init__(self, profiles: Sequence[HardwareProfile]):
        self.n = len(profiles)
        self.bias = np.zeros((self.n, 2))
        self.factor = np.zeros((self.n, 2, 2))
        self.scale = np.ones(self.n)
        self.heading_bias = np.zeros(self.n)
        self.heading_std = np.zeros(self.n)
        self.drift_std = np.zeros(self.n)
        self.dropout = np.zeros(self.n)
        self.latency = np.zeros(self.n, dtype=np.int64)
        self.constant_heading = np.zeros(self.n, dtype=bool)
        self.set_profiles(range(self.n), profiles)
        # State, sized for the largest latency any slot may get (grown on demand).
        self._alloc(int(self.latency.max()))

    def _alloc(self, max_latency: int) -> None:
        self.drift = np.zeros((self.n, 2))
        self.last = np.zeros((self.n, 3))
        self.history = np.zeros((self.n, max_latency + 1, 3))  # [:, 0] is the newest reading

    def _update_flags(self) -> None:
        # Stages no slot uses are skipped in read(); their random draws are still made, so a
        # seed gives the same stream whatever the profiles are.
        self._any_drift = bool(np.any(self.drift_std))
        self._any_dropout = bool(np.any(self.dropout))
        self._any_latency = bool(np.any(self.latency))

    def set_profile(self, slot: int, p: HardwareProfile) -> None:
        self.set_profiles([slot], [p])

    def set_profiles(self, slots: Sequence[int], profiles: Sequence[HardwareProfile]) -> None:
        """Give each slot its profile's sensor. One covariance factor per distinct covariance:
        an evaluation swaps hundreds of slots to one profile."""
        factors: dict[bytes, np.ndarray] = {}
        for slot, p in zip(slots, profiles):
            s = p.sensor
            cov = np.asarray(s.covariance, dtype=float)
            factor = factors.get(cov.tobytes())
            if factor is None:
                factor = factors[cov.tobytes()] = covariance_factor(cov)
            self.bias[slot] = s.bias
            self.factor[slot] = factor
            self.scale[slot] = 1.0 + s.scale_error
            self.heading_bias[slot] = s.heading_bias
            self.heading_std[slot] = s.heading_std
            self.drift_std[slot] = s.drift_std
            self.dropout[slot] = s.dropout
            self.latency[slot] = s.latency
            self.constant_heading[slot] = p.drive == "holonomic"
        longest = int(max((p.sensor.latency for p in profiles), default=0))
        if hasattr(self, "history") and longest >= self.history.shape[1]:
            self._alloc(longest)
        self._update_flags()

    def _fresh(self, slots: np.ndarray | slice, true_pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        k = len(true_pose)
        noise = np.einsum("kij,kj->ki", self.factor[slots], rng.standard_normal((k, 2)))
        out = np.empty((k, 3))
        out[:, :2] = self.scale[slots, None] * true_pose[:, :2] + self.bias[slots] + self.drift[slots] + noise
        heading = true_pose[:, 2] + self.heading_bias[slots] + self.heading_std[slots] * rng.standard_normal(k)
        out[:, 2] = np.where(self.constant_heading[slots], 0.0, heading)
        return out

    def reset(self, slots: np.ndarray, true_pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Start new episodes in ``slots``; returns their first readings (k, 3)."""
        self.drift[slots] = 0.0
        first = self._fresh(slots, true_pose, rng)
        self.last[slots] = first
        # Before k readings exist, a delayed sensor keeps reporting its first one.
        self.history[slots] = first[:, None, :]
        return first

    def read(self, true_pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One control step for every slot: (N, 3) true poses -> (N, 3) readings (x, y, heading)."""
        every = slice(None)
        drift_step = rng.standard_normal((self.n, 2))
        if self._any_drift:
            self.drift += self.drift_std[:, None] * drift_step
        reading = self._fresh(every, true_pose, rng)
        dropped = rng.random(self.n) < self.dropout
        if self._any_dropout:
            reading = np.where(dropped[:, None], self.last, reading)
        self.last[:] = reading
        if not self._any_latency:
            return reading
        self.history[:, 1:] = self.history[:, :-1].copy()
        self.history[:, 0] = reading
        return self.history[np.arange(self.n), self.latency]
