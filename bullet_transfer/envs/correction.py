"""What the policy sees on an adapted robot: one :class:`ObservationCorrection` type, applied by
one :class:`CorrectionFilter`, in rollouts (learn/rollout.py), in online identification
(adapt/online.py) and in the Gymnasium wrapper (envs/wrappers.py).

A correction has up to three parts, each found by an adapter (adapt/calibration.py):

- ``offset`` (2,): subtracted from the x, y of every frame (a sensor bias outside the pretrained
  range made to look like one inside it);
- ``gain`` K (2, 2) with the identified bias ``bias``: every reading r_t becomes
  r_t + (K - I)(r_t - odometry_t - bias), so a noisier sensor carries the pretrained noise
  (adapt/sensor_fit.py says why); the odometry is dead reckoning from the robot's own commands;
- ``heading_bias``: subtracted from every heading (cos, sin of each frame rotated); a number,
  or one per slot (B,) where each slot is a robot identified on its own (online identification).

The odometry (:class:`CommandOdometry`) is also what online identification reads the sensor
residual against.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from bullet_transfer.envs.nav_batch import FRAME, NavBatch, shift_positions


class CommandOdometry:
    """Dead reckoning from the robot's own clipped commands, from the known start (0, 0).

    Holonomic: exact (the velocity motors meet the command within one physics step).
    Differential: the forward speed follows the command through an acceleration limit (the
    friction-limited wheels lag it: the raw command overstated |v| by 0.15-0.22 m/s on the
    mixed grid's new robot, ~0.6 m over an episode; a 5 m/s^2 limit cut that to 0.07-0.09),
    moved along the midpoint of the previous and the new OBSERVED heading. Still approximate:
    the estimator's learned per-step std and its t / T input absorb the rest."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float):
        self.dt = batch.cfg.physics.control_dt
        # The nominal drive: a per-episode jitter (ActuatorConfig.speed_jitter) is the robot's
        # secret, as on real hardware.
        self.scale = batch.nominal_scale.copy()    # (N, 2) command units per unit action
        self.holonomic = batch.holonomic.copy()
        self.accel_step = diff_accel_limit * self.dt
        self.xy = np.zeros((batch.n, 2))
        self.v = np.zeros(batch.n)
        self.heading = np.zeros(batch.n)

    def start(self, observed_heading: np.ndarray) -> None:
        """A new episode in every slot (after the env's reset)."""
        self.xy[:] = 0.0
        self.v[:] = 0.0
        self.heading = np.asarray(observed_heading, dtype=float).copy()

    def reheading(self, observed_heading: np.ndarray) -> None:
        """The headings are read with another bias from now on: the next step moves along the
        midpoint of this one and the next (its position so far is kept)."""
        self.heading = np.asarray(observed_heading, dtype=float).copy()

    def step(self, action: np.ndarray, observed_heading: np.ndarray) -> np.ndarray:
        cmd = np.clip(action, -1.0, 1.0) * self.scale
        self.v = self.v + np.clip(cmd[:, 0] - self.v, -self.accel_step, self.accel_step)
        h = np.arctan2(np.sin(observed_heading) + np.sin(self.heading),
                       np.cos(observed_heading) + np.cos(self.heading))
        self.heading = np.asarray(observed_heading, dtype=float).copy()
        forward = (self.v * self.dt)[:, None] * np.column_stack([np.cos(h), np.sin(h)])
        self.xy += np.where(self.holonomic[:, None], cmd * self.dt, forward)
        return self.xy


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


@dataclass(frozen=True)
class ObservationCorrection:
    """One robot's correction of the observations its policy sees (see the module docstring).
    Every part is optional; ``ObservationCorrection()`` changes nothing."""

    offset: Any = None               # (2,) or per slot (B, 2), float32 numpy or torch; None: no shift
    gain: np.ndarray | None = None   # (2, 2) K; None: no innovation filter (nor odometry)
    bias: np.ndarray | None = None   # (2,) the identified bias b_hat the innovation is taken around
    heading_bias: Any = 0.0          # radians, or per slot (B,) (not stored: to_payload takes a number)
    diff_accel_limit: float = 5.0    # of the odometry (identification.estimator.diff_accel_limit)

    def with_offset(self, offset: Any) -> "ObservationCorrection":
        return dataclasses.replace(self, offset=offset)

    @property
    def is_identity(self) -> bool:
        return self.offset is None and self.gain is None and not np.any(self.heading_bias)

    def arrays(self) -> list[np.ndarray]:
        """Every number of the correction (for the finiteness check of a plug-in's result)."""
        parts = [self.offset, self.gain, self.bias, self.heading_bias, self.diff_accel_limit]
        return [np.asarray(torch.as_tensor(p).detach().numpy() if isinstance(p, torch.Tensor) else p, dtype=float)
                for p in parts if p is not None]

    def to_payload(self) -> dict[str, Any]:
        """As stored beside a transfer's embedding and in its result.json: ``reading_offset``
        (2 numbers, or absent) and ``reading_correction`` (gain, bias, odometry, heading; or None)."""
        out: dict[str, Any] = {}
        if self.offset is not None:
            out["reading_offset"] = torch.as_tensor(self.offset).reshape(2).tolist()
        reading = None
        if self.gain is not None or np.any(self.heading_bias):
            gain = np.eye(2) if self.gain is None else self.gain
            bias = np.zeros(2) if self.bias is None else self.bias
            reading = {"gain": np.asarray(gain).tolist(), "bias": np.asarray(bias).tolist(),
                       "diff_accel_limit": self.diff_accel_limit, "heading_bias": float(self.heading_bias)}
        out["reading_correction"] = reading
        return out

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> "ObservationCorrection | None":
        """The correction a transfer stored (``to_payload``'s keys), or None when it stored none
        (the paper's p_rho transfer)."""
        offset, reading = payload.get("reading_offset"), payload.get("reading_correction")
        if offset is None and reading is None:
            return None
        kwargs: dict[str, Any] = {"offset": None if offset is None else torch.tensor(offset).numpy()}
        if reading is not None:
            kwargs.update(gain=np.asarray(reading["gain"], dtype=float), bias=np.asarray(reading["bias"], dtype=float),
                          diff_accel_limit=float(reading["diff_accel_limit"]),
                          heading_bias=float(reading.get("heading_bias", 0.0)))
        return cls(**kwargs)


class CorrectionFilter:
    """Applies an :class:`ObservationCorrection` to the frames the networks see during one
    rollout of ``batch``: keeps the command odometry and the per-frame innovation corrections
    of the observation window. ``start`` after each reset, ``step`` after each env step,
    ``apply`` on each observation."""

    def __init__(self, correction: ObservationCorrection, batch: NavBatch):
        self.offset = None if correction.offset is None else \
            torch.as_tensor(correction.offset, dtype=torch.float32).reshape(-1, 2).expand(batch.n, 2)
        self.window = batch.window
        self.heading_bias = correction.heading_bias
        self.turns = bool(np.any(self.heading_bias))
        gain = correction.gain
        # The innovation filter (with its odometry) only runs when K differs from I, or when a
        # heading bias moves the odometry's headings.
        self.delta = None if gain is None else torch.as_tensor(np.asarray(gain) - np.eye(2), dtype=torch.float64)
        self.filter_noise = self.delta is not None and bool(torch.any(self.delta != 0))
        self.tracks = gain is not None or self.turns
        if self.tracks:
            self.bias = np.zeros(2) if correction.bias is None else correction.bias
            self.delta = torch.zeros(2, 2, dtype=torch.float64) if self.delta is None else self.delta
            self.odometry = CommandOdometry(batch, correction.diff_accel_limit)
            self.cols = [FRAME * k + j for k in range(batch.window) for j in (0, 1)]
            self.history = torch.zeros(batch.n, batch.window, 2, dtype=torch.float64)

    def _correction(self, reading: np.ndarray) -> torch.Tensor:
        innovation = torch.from_numpy(reading[:, :2] - self.odometry.xy - self.bias)
        if self.delta.dim() == 3:  # one gain per slot (retune)
            return torch.einsum("bij,bj->bi", self.delta, innovation)
        return innovation @ self.delta.T

    def retune(self, gain: np.ndarray, bias: np.ndarray) -> None:
        """One noise-matching gain (B, 2, 2) and bias (B, 2) per slot from now on (online
        identification refines them at every step); the frames already in the window keep
        their corrections. Needs a filter that tracks (made with a gain, the identity will do)."""
        if not self.tracks:
            raise ValueError("retune needs a CorrectionFilter made with a gain")
        self.delta = torch.as_tensor(np.asarray(gain, dtype=float) - np.eye(2), dtype=torch.float64)
        self.bias = np.asarray(bias, dtype=float)
        self.filter_noise = bool(torch.any(self.delta != 0))

    def start(self, batch: NavBatch) -> None:
        """After ``batch.reset``: every frame of the window is the first reading."""
        if self.tracks:
            self.odometry.start(batch.reading[:, 2] - self.heading_bias)
            self.history[:] = self._correction(batch.reading)[:, None]

    def reheading(self, heading_bias: Any, batch: NavBatch) -> None:
        """Take ``heading_bias`` off every heading from now on (online identification reads it
        after the episode has begun); the odometry and the innovation window carry on."""
        self.heading_bias = heading_bias
        self.turns = bool(np.any(heading_bias))
        if self.tracks:
            self.odometry.reheading(batch.reading[:, 2] - heading_bias)

    def step(self, action: np.ndarray, batch: NavBatch) -> None:
        """After ``batch.step(action)``: the newest frame's correction enters the window."""
        if self.tracks:
            self.odometry.step(action, batch.reading[:, 2] - self.heading_bias)
            self.history = torch.cat([self.history[:, 1:], self._correction(batch.reading)[:, None]], 1)

    def apply(self, obs: torch.Tensor, moving_offset: torch.Tensor | None = None) -> torch.Tensor:
        """Corrects ``obs`` (B, obs_size) in place: the offset, then ``moving_offset`` (B, 2; an
        offset that changes every step, as online calibration's), the innovation filter and
        the heading."""
        if self.offset is not None:
            shift_positions(obs, self.offset, self.window)
        if moving_offset is not None:
            shift_positions(obs, moving_offset, self.window)
        if self.filter_noise:
            obs[:, self.cols] += self.history.reshape(len(obs), -1).to(obs.dtype)
        if self.turns:
            rotate_headings(obs, self.heading_bias, self.window)
        return obs
