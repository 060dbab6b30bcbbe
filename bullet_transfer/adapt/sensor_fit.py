"""Fitting a new robot's sensor from its scout episodes (``transfer.adapter: calibration``): a 2x2 gain on
the innovation that makes a noisier (or differently correlated) sensor look to the frozen
policy like the pretrained ones.

The policy was trained on readings r = x + b + e with e ~ N(0, S_pre). A new sensor with
e ~ N(0, S_new) is identified online first (adapt/calibration.py): the residuals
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

The correction itself (applied to what the policy sees) is envs/correction.py's
ObservationCorrection; this module only fits its numbers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bullet_transfer.config import HardwareProfile


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(angle)))


def circular_mean(angles: np.ndarray, axis: int | None = None) -> np.ndarray:
    return np.arctan2(np.sin(angles).mean(axis), np.cos(angles).mean(axis))


def heading_bias_estimate(first_headings: np.ndarray, z: float = 4.0) -> float:
    """The heading bias from the first readings of episodes that all start at heading 0 (their
    circular mean), or 0.0 when it is within ``z`` standard errors of 0."""
    mean = float(circular_mean(first_headings))
    spread = wrap_angle(first_headings - mean)
    stderr = float(spread.std()) / np.sqrt(max(len(first_headings), 1))
    return mean if abs(mean) > z * stderr else 0.0


def heading_bias_at_start(standing_headings: np.ndarray, stood: np.ndarray, noise_std: float = 0.0,
                          z: float = 3.0) -> np.ndarray:
    """Each slot's heading bias from its own readings while it stood at the start, (n, B) or
    (B,): every episode starts at heading 0, so their circular mean is the bias plus the mean of
    n draws of the heading noise. It is 0 where within ``z`` standard errors (``noise_std`` /
    sqrt(n), the pretrained sensors' heading noise) of 0, and where the slot did not stand
    (``stood`` False: a holonomic robot reads no heading). Online identification's estimate, one
    robot per slot. (Correcting every robot by its noisy mean cost the unbiased ones 0.947 ->
    0.933 on the mixed grid's diff_new, 3 seeds.)"""
    h = np.asarray(standing_headings, dtype=float).reshape(-1, len(stood))
    mean = circular_mean(h, 0)
    significant = np.abs(mean) > z * noise_std / np.sqrt(h.shape[0])
    return np.where(significant & np.asarray(stood, dtype=bool), mean, 0.0)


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


def pretrained_heading_std(pretrained: Sequence[HardwareProfile]) -> float:
    """The mean heading-noise std of the pretrained differential robots (0.0 if none)."""
    return float(np.mean([p.sensor.heading_std for p in pretrained if p.drive == "differential"] or [0.0]))


def pretrained_covariance(pretrained: Sequence[HardwareProfile], drive: str) -> np.ndarray:
    """The mean noise covariance of the pretrained sensors of ``drive`` (all of them if none)."""
    same = [p for p in pretrained if p.drive == drive] or list(pretrained)
    return np.mean([np.asarray(p.sensor.covariance, dtype=float) for p in same], axis=0)


def noise_gain(new_cov: np.ndarray, pre_cov: np.ndarray, tolerance: float,
               max_gain: float = 2.0) -> np.ndarray | None:
    """The 2x2 gain K on the innovation, or None when the sensor already looks pretrained: every
    eigenvalue of new_cov relative to pre_cov within a factor (1 + tolerance) of 1 (the sampling
    error of 64 scout episodes is ~3% of a variance).

    Exact matching, K new_cov K^T = pre_cov with K = S_pre^(1/2) S_new^(-1/2), as long as K
    amplifies no axis by more than ``max_gain`` (transfer.noise_max_gain). A sensor quieter than
    that along some axis: in the basis where the pretrained noise is white, the noisier
    directions are shrunk to it and the quieter ones pass unchanged; None when none is noisier.
    (Matching a noiseless sensor exactly took a gain of 2.2e5: success 0.0.)"""
    white = _sqrt_psd(pre_cov, inverse=True)
    ratios, basis = np.linalg.eigh(white @ new_cov @ white)
    if ratios.max() <= 1.0 + tolerance and ratios.min() >= 1.0 / (1.0 + tolerance):
        return None
    if ratios.min() >= 1.0 / max_gain ** 2:
        return _sqrt_psd(pre_cov) @ _sqrt_psd(new_cov, inverse=True)
    if ratios.max() <= 1.0 + tolerance:
        return None
    shrink = 1.0 / np.sqrt(np.maximum(ratios, 1.0))
    return _sqrt_psd(pre_cov) @ (basis * shrink) @ basis.T @ white


class RunningNoise:
    """Each slot's noise covariance from its own residuals (reading - odometry) so far, shrunk
    toward the pretrained covariance: S_t = (w S_pre + sum (r - mean)(r - mean)^T) / (w + n - 1)
    with ``prior_weight`` w pseudo-readings (Welford's update per slot). Early in an episode
    S_t is S_pre (no correction); it moves to the robot's own noise as readings come in."""

    def __init__(self, pretrained_cov: np.ndarray, prior_weight: float):
        self.pre = np.asarray(pretrained_cov, dtype=float)        # (B, 2, 2)
        self.weight = float(prior_weight)
        self.n = 0
        self.mean = np.zeros(self.pre.shape[:2])
        self.m2 = np.zeros_like(self.pre)

    def add(self, residual: np.ndarray) -> None:
        self.n += 1
        delta = residual - self.mean
        self.mean = self.mean + delta / self.n
        self.m2 = self.m2 + delta[:, :, None] * (residual - self.mean)[:, None, :]

    @property
    def covariance(self) -> np.ndarray:
        return (self.weight * self.pre + self.m2) / (self.weight + max(self.n - 1, 0))

    def gains(self, transfer, slots: np.ndarray | None = None) -> np.ndarray:
        """(B, 2, 2) noise-matching gain of every slot, or of ``slots`` (a mask) only (the identity
        where none is needed, and outside ``slots``), with the calibration adapter's tolerance and
        largest gain (``transfer``: the config's TransferConfig)."""
        out = np.tile(np.eye(2), (len(self.pre), 1, 1))
        cov = self.covariance
        for i in np.flatnonzero(np.ones(len(out), bool) if slots is None else slots):
            k = noise_gain(cov[i], self.pre[i], transfer.noise_tolerance, transfer.noise_max_gain)
            if k is not None:
                out[i] = k
        return out
