"""Noise matching for a new robot's sensor (``transfer.adapter: calibration``): a 2x2 gain on
the innovation that makes a noisier (or differently correlated) sensor look to the frozen
policy like the pretrained ones.

The policy was trained on readings r = x + b + e with e ~ N(0, S_pre). A new sensor with
e ~ N(0, S_new) is identified online first (learn/calibration.py): the residuals
r_t - odometry_t of the scout episodes give S_new. The policy then sees every reading as

    r_t + (K - I) (r_t - odometry_t - b_hat),   K = S_pre^(1/2) S_new^(-1/2)

so its noise is K e with covariance K S_new K^T = S_pre: the new robot's readings have the
pretrained noise, while the bias and the motion pass unchanged (for a holonomic robot the
odometry from its own commands is exact, so only noise is scaled; a differential robot's
odometry error enters scaled by (K - I)). Four numbers per robot, fixed from the
identification; nothing is trained. Why: p_rho and the offset move the readings, but no z_e
makes the policy average a noisier stream more (measured: covariance 1.0 I, task 0 reached
0.893 on seed 0 with the offset alone).

A differential robot's heading sensor may be biased too (the pretrained ones were not): every
episode starts at heading 0, so the first readings of the scout episodes give the heading
bias, and the policy then sees every heading with it subtracted (cos, sin of each frame
rotated); the odometry moves along the corrected heading. One more number per robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from bullet_transfer.config import HardwareProfile
from bullet_transfer.envs.nav_batch import FRAME, NavBatch
from bullet_transfer.learn.estimator import CommandOdometry


@dataclass(frozen=True)
class ReadingCorrection:
    """One robot's identified sensor corrections: the innovation gain (identity: none), the
    bias it is taken around and the heading bias subtracted from every heading reading."""

    gain: np.ndarray         # (2, 2) K
    bias: np.ndarray         # (2,) the identified sensor bias b_hat
    diff_accel_limit: float  # of the odometry (identification.estimator.diff_accel_limit)
    heading_bias: float = 0.0

    def to_payload(self) -> dict:
        return {"gain": self.gain.tolist(), "bias": self.bias.tolist(), "diff_accel_limit": self.diff_accel_limit,
                "heading_bias": self.heading_bias}

    @classmethod
    def from_payload(cls, payload: dict | None) -> "ReadingCorrection | None":
        if payload is None:
            return None
        return cls(np.asarray(payload["gain"], dtype=float), np.asarray(payload["bias"], dtype=float),
                   float(payload["diff_accel_limit"]), float(payload.get("heading_bias", 0.0)))


def stored_calibration(payload: dict) -> tuple[torch.Tensor | None, "ReadingCorrection | None"]:
    """The reading offset (2,) and correction a calibrated transfer stored beside its embedding
    (pipeline/transfer.py), or None for each when the transfer was the paper's."""
    offset = payload.get("reading_offset")
    return (None if offset is None else torch.tensor(offset),
            ReadingCorrection.from_payload(payload.get("reading_correction")))


def heading_bias_estimate(first_headings: np.ndarray, z: float = 4.0) -> float:
    """The heading bias from the first readings of episodes that all start at heading 0 (their
    circular mean), or 0.0 when it is within ``z`` standard errors of 0."""
    mean = float(np.arctan2(np.sin(first_headings).mean(), np.cos(first_headings).mean()))
    spread = np.angle(np.exp(1j * (first_headings - mean)))
    stderr = float(spread.std()) / np.sqrt(max(len(first_headings), 1))
    return mean if abs(mean) > z * stderr else 0.0


def rotate_headings(obs: torch.Tensor, angle: torch.Tensor | float, window: int) -> torch.Tensor:
    """Subtract ``angle`` (B,) or a scalar from the heading of every frame of ``obs``, in place
    (each frame holds cos h, sin h)."""
    a = torch.as_tensor(angle, dtype=torch.float64)
    c, s = torch.cos(a).reshape(-1, 1), torch.sin(a).reshape(-1, 1)
    cos_cols = [FRAME * k + 2 for k in range(window)]
    sin_cols = [FRAME * k + 3 for k in range(window)]
    ch, sh = obs[:, cos_cols].double(), obs[:, sin_cols].double()
    obs[:, cos_cols] = (ch * c + sh * s).to(obs.dtype)
    obs[:, sin_cols] = (sh * c - ch * s).to(obs.dtype)
    return obs


def _sqrt_psd(cov: np.ndarray, inverse: bool = False) -> np.ndarray:
    w, v = np.linalg.eigh(cov)
    w = np.clip(w, 1e-12, None)
    return (v * (w ** (-0.5 if inverse else 0.5))) @ v.T


def residual_covariance(residuals: np.ndarray) -> np.ndarray:
    """(T, B, 2) residuals of B episodes -> their pooled within-episode covariance (2, 2): each
    episode's own mean (its bias, plus the odometry's slow error) removed."""
    centred = residuals - residuals.mean(0, keepdims=True)
    flat = centred.reshape(-1, 2)
    dof = max(residuals.shape[0] - 1, 1) * residuals.shape[1]
    return flat.T @ flat / dof


def pretrained_covariance(pretrained: Sequence[HardwareProfile], drive: str) -> np.ndarray:
    """The mean noise covariance of the pretrained sensors of ``drive`` (all of them if none)."""
    same = [p for p in pretrained if p.drive == drive] or list(pretrained)
    return np.mean([np.asarray(p.sensor.covariance, dtype=float) for p in same], axis=0)


def noise_gain(new_cov: np.ndarray, pre_cov: np.ndarray, tolerance: float) -> np.ndarray | None:
    """K with K new_cov K^T = pre_cov, or None when every eigenvalue of new_cov relative to
    pre_cov lies within a factor (1 + tolerance) of 1 (the sensor already looks pretrained;
    the sampling error of 64 scout episodes is ~3% of a variance)."""
    white = _sqrt_psd(pre_cov, inverse=True)
    ratios = np.linalg.eigvalsh(white @ new_cov @ white)
    if ratios.max() <= 1.0 + tolerance and ratios.min() >= 1.0 / (1.0 + tolerance):
        return None
    return _sqrt_psd(pre_cov) @ _sqrt_psd(new_cov, inverse=True)


class CorrectionFilter:
    """Applies a :class:`ReadingCorrection` to the x, y of every frame the networks see, during one
    rollout: keeps the command odometry and the per-frame corrections of the observation window."""

    def __init__(self, correction: ReadingCorrection, batch: NavBatch):
        self.delta = torch.as_tensor(correction.gain - np.eye(2), dtype=torch.float64)
        self.filter_noise = bool(torch.any(self.delta != 0))
        self.bias, self.heading_bias = correction.bias, correction.heading_bias
        self.odometry = CommandOdometry(batch, correction.diff_accel_limit)
        self.window = batch.window
        self.cols = [FRAME * k + j for k in range(batch.window) for j in (0, 1)]
        self.history = torch.zeros(batch.n, batch.window, 2, dtype=torch.float64)

    def _correction(self, reading: np.ndarray) -> torch.Tensor:
        innovation = torch.from_numpy(reading[:, :2] - self.odometry.xy - self.bias)
        return innovation @ self.delta.T

    def start(self, batch: NavBatch) -> None:
        """After ``batch.reset``: every frame of the window is the first reading."""
        self.odometry.start(batch.reading[:, 2] - self.heading_bias)
        self.history[:] = self._correction(batch.reading)[:, None]

    def step(self, action: np.ndarray, batch: NavBatch) -> None:
        """After ``batch.step(action)``: the newest frame's correction enters the window."""
        self.odometry.step(action, batch.reading[:, 2] - self.heading_bias)
        self.history = torch.cat([self.history[:, 1:], self._correction(batch.reading)[:, None]], 1)

    def apply(self, obs: torch.Tensor) -> None:
        """Adds the corrections to ``obs`` (B, obs_size) in place, oldest frame first."""
        if self.filter_noise:
            obs[:, self.cols] += self.history.reshape(len(obs), -1).to(obs.dtype)
        if self.heading_bias:
            rotate_headings(obs, self.heading_bias, self.window)
