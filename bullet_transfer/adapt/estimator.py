"""Reading the robot from its sensor stream: the per-step hardware estimator, its
product-of-Gaussians posterior, the map from the estimated sensor bias to z_e, and the
estimator's file (estimator.pt). The command odometry it reads against: envs/correction.py.

Why not q: q(z | a, s^H) learned z mostly from the ACTION, which depends on the z the policy
was given, so on a new robot (acting with a wrong z) it echoes that z back (report: pooling q
gave 0.40-0.70). Here the hardware is read from the SENSOR RESIDUAL

    r_t = reading_t - odometry_t,   odometry_t = (0, 0) + sum_k command_k * dt

The start is known and the commands are the robot's own clipped actions, so for a holonomic
robot odometry is the true position and r_t = bias + noise: the policy's z enters r_t only
through where the robot drove, never through what r_t says. A small network turns each r_t
into a Gaussian factor over the bias; the posterior is the precision-weighted product of the
factors and a prior (PEARL, Rakelly et al. 2019), updated in closed form at every step. The
bias estimate goes to z_e through an affine least-squares map fitted on the pretrained
(bias, z_e mean) pairs of the robot's drive type (:class:`BiasToLatent`).

Privileged information: training the estimator uses the configured (jittered) sensor bias of
the PRETRAINED profiles; the map uses their configured biases. On a new robot only readings,
the robot's own commands and its actuator scale are used; no reward, no gradient step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from bullet_transfer.adapt.drive_fit import drive_level
from bullet_transfer.config import EstimatorConfig, HardwareProfile
from bullet_transfer.config.identification import BODY_WEIGHTINGS, DescriptorConfig
from bullet_transfer.core.errors import CheckpointError
from bullet_transfer.core.io import atomic_write
from bullet_transfer.learn.checkpoint import FORMAT, VERSION, load_torch_file
from bullet_transfer.learn.networks import SkillModel, mlp

FEATURE_SIZE = 4  # residual x, y (scaled), t / T, holonomic flag
ANY_DRIVE = "*"   # BiasToLatent's fit over every pretrained profile


class BiasToLatent:
    """Affine least-squares map sensor bias -> z_e mean, per drive type, fitted on the pretrained
    (bias, z_e mean) pairs; also the box those biases span (the pretrained range). On paper
    seed 0 the fit residual was 0.010 at each corner: the embedding is nearly affine in the bias.

    Where a drive's pretrained robots have several bodies (configs/husky_grid.yaml: the shipped
    differential robot and Husky), each body gets its own intercept and the bias slope is
    shared: z_e = W bias + b_body, so a body's sensor it never pretrained with is predicted from
    how the other bodies' embeddings move with the bias (a grid with Husky at (0, 0) and (1, 0),
    seed 0, Husky at (0, 1), 200 episodes: 0.885-1.00 on tasks 0-3 calibrated from W (0, 1) +
    b_husky, 0.01-0.62 on tasks 1-3 at the paper transfer's z_e; docs/history.md, "what carries
    new drives"). A body none of them has gets the mean intercept.
    With one body per drive this is exactly the single affine fit.

    With ``drive_column``, where a drive's pretrained robots also differ in their drive
    (adapt/drive_fit.py ``drive_level``: the log of the mean top speed), the map takes it as one
    more regressor, z_e = W bias + w_level level + b_body, so that a new robot's fitted drive
    selects the z_e of that drive (``identification.descriptor.drive.reference: latent``); the
    level is clipped to the pretrained ones' range, and a caller that gives none gets their mean.
    Without it (the default), or where the drive's robots share one level, the map is the one
    above, bit for bit."""

    def __init__(self, model: SkillModel, pretrained: Sequence[HardwareProfile], drive_column: bool = False):
        means = model.hw_embedding.mean.detach()[:len(pretrained)].double()
        self.z_hw_dim = means.shape[1]
        self.weights: dict[str, torch.Tensor] = {}
        self.intercepts: dict[tuple[str, Any], torch.Tensor] = {}
        self.low: dict[str, torch.Tensor] = {}
        self.high: dict[str, torch.Tensor] = {}
        self.hull: dict[str, np.ndarray | None] = {}
        # Per drive whose pretrained robots differ in drive level: its weight and (low, high, mean).
        self.level_weight: dict[str, torch.Tensor] = {}
        self.level_range: dict[str, tuple[float, float, float]] = {}
        # The pretrained profiles of each drive, for :meth:`nearest_profile`.
        self._profiles: dict[str, tuple[torch.Tensor, torch.Tensor, dict[Any, torch.Tensor]]] = {}
        # Per drive; and ANY_DRIVE, fitted on every pretrained profile, for a new robot whose
        # drive no pretrained robot has (as p_rho then starts from all of them: probe.new_embedding).
        for drive in [*sorted({p.drive for p in pretrained}), ANY_DRIVE]:
            idx = [j for j, p in enumerate(pretrained) if p.drive == drive or drive == ANY_DRIVE]
            bodies = list(dict.fromkeys(pretrained[j].body for j in idx))  # first-seen order
            bias = torch.tensor([pretrained[j].sensor.bias for j in idx], dtype=torch.float64)
            onehot = torch.tensor([[float(pretrained[j].body == b) for b in bodies] for j in idx], dtype=torch.float64)
            levels = np.array([drive_level(pretrained[j]) for j in idx])
            varies = drive_column and drive != ANY_DRIVE and np.ptp(levels) > 1e-9
            columns = [bias, torch.from_numpy(levels)[:, None]] if varies else [bias]
            design = torch.cat([*columns, onehot], 1)
            # SVD least squares: the minimum-norm exact fit when the biases do not span the plane
            # (e.g. two profiles), where a QR-based solver returns a wrong fit.
            solution = torch.from_numpy(np.linalg.lstsq(design.numpy(), means[idx].numpy(), rcond=None)[0])
            lead = 3 if varies else 2
            if varies:
                self.level_weight[drive] = solution[2]
                self.level_range[drive] = (float(levels.min()), float(levels.max()), float(levels.mean()))
            self.weights[drive] = torch.cat([solution[:2], solution[lead:].mean(0, keepdim=True)])  # (3, z_hw_dim)
            self.intercepts.update(((drive, b), solution[lead + k]) for k, b in enumerate(bodies))
            self.low[drive], self.high[drive] = bias.min(0).values.float(), bias.max(0).values.float()
            self.hull[drive] = None if _fills_box(bias) else convex_hull(bias.numpy())
            bodies = [pretrained[j].body for j in idx]
            # Which of them a robot of each pretrained body is anchored among.
            of_body = {b: torch.tensor([x == b for x in bodies]) for b in dict.fromkeys(bodies)}
            self._profiles[drive] = (bias.float(), means[idx].float(), of_body)

    def _drive(self, drive: str) -> str:
        return drive if drive in self.weights else ANY_DRIVE

    def clip(self, bias: torch.Tensor, drive: str) -> torch.Tensor:
        """The nearest point of the pretrained range: the convex hull of the pretrained biases
        (for a grid of them, the box; for the mixed grid's three, a triangle: the box's far
        corner (1, 1) is as far from every pretrained sensor as (-0.4, 0.3) is)."""
        drive = self._drive(drive)
        hull = self.hull[drive]
        if hull is None:
            return torch.maximum(torch.minimum(bias, self.high[drive]), self.low[drive])
        points = bias.detach().double().numpy().reshape(-1, 2)
        inside = np.stack([nearest_in_hull(p, hull) for p in points])
        return torch.as_tensor(inside, dtype=bias.dtype).reshape(bias.shape)

    def nearest_profile(self, bias: torch.Tensor, drive: str, body: Any = None, held: torch.Tensor | None = None,
                        margin: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(its sensor bias (B, 2), its z_e mean (B, z_hw_dim), its index among the drive's
        profiles (B,)) of the pretrained profile nearest to each of ``bias`` (B, 2) among those of
        ``drive`` on ``body`` (every body of the drive where none has it): the robot anchored at a
        profile the policy was trained on, the rest of its bias an offset taken off its readings
        (``identification.descriptor.anchor: profile``), instead of the map's z_e at an in-range
        point the policy may never have acted at. ``held`` (B,), the index each slot is anchored
        at so far (-1: none yet): it is kept unless another profile is nearer by more than
        ``margin``, so that a bias about as near to two profiles does not switch between them
        (and the policy's z_e and view with it) at every step."""
        points, means, of_body = self._profiles[self._drive(drive)]
        allowed = of_body[body] if body in of_body else torch.ones(len(points), dtype=torch.bool)
        dist = torch.cdist(bias.float().reshape(-1, 2), points).masked_fill(~allowed, float("inf"))
        nearest = dist.argmin(1)
        if held is not None:
            kept = held.clamp_min(0)
            keep = (held >= 0) & (dist.gather(1, kept[:, None])[:, 0] <= dist.gather(1, nearest[:, None])[:, 0] + margin)
            nearest = torch.where(keep, kept, nearest)
        return points[nearest].to(bias.dtype), means[nearest], nearest

    def __call__(self, bias: torch.Tensor, drive: str, body: Any = None,
                 level: torch.Tensor | None = None) -> torch.Tensor:
        """z_e for the in-range part of ``bias`` (the policy never saw z_e outside that range) on
        ``body`` (a profile's ``body``; one no pretrained robot of the drive has: the mean intercept)
        at drive ``level`` (B,) (``drive_level``; None or NaN: the pretrained robots' mean), where
        the drive's pretrained robots differ in it."""
        drive = self._drive(drive)
        w = self.weights[drive]
        z = self.clip(bias, drive).double() @ w[:2] + self.intercepts.get((drive, body), w[2])
        if drive in self.level_weight:
            low, high, mean = self.level_range[drive]
            lv = torch.full(z.shape[:-1], mean, dtype=torch.float64) if level is None else \
                torch.nan_to_num(torch.as_tensor(level, dtype=torch.float64).reshape(z.shape[:-1]), nan=mean)
            z = z + lv.clamp(low, high)[..., None] * self.level_weight[drive]
        return z.float()

    def level_bounds(self, drive: str) -> tuple[float, float] | None:
        """(low, high) of the pretrained drive levels z_e carries for ``drive``; None where its
        pretrained robots share one level."""
        found = self.level_range.get(self._drive(drive))
        return None if found is None else found[:2]


def _fills_box(points: torch.Tensor) -> bool:
    """Whether the points include every corner of their bounding box (their hull is the box)."""
    lo, hi = points.min(0).values, points.max(0).values
    corners = torch.tensor([[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])], dtype=points.dtype)
    return all(bool((points == c).all(1).any()) for c in corners)


def _cross(u, v) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(K, 2) points -> the hull's vertices in counter-clockwise order (monotone chain)."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=float))))
    if len(pts) < 3:
        return np.asarray(pts)

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and _cross(np.subtract(out[-1], out[-2]), np.subtract(p, out[-2])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]
    return np.asarray(half(pts) + half(pts[::-1]))


def nearest_in_hull(p: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """The point of the convex polygon ``hull`` (counter-clockwise vertices; also 1 or 2 points)
    nearest to ``p``: p itself when inside, else its projection onto the nearest edge."""
    if len(hull) >= 3 and all(_cross(hull[(i + 1) % len(hull)] - hull[i], p - hull[i]) >= 0
                              for i in range(len(hull))):
        return p.copy()
    best, best_d = hull[0], np.inf
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        d = b - a
        t = 0.0 if not d.any() else float(np.clip((p - a) @ d / (d @ d), 0.0, 1.0))
        q = a + t * d
        if (q - p) @ (q - p) < best_d:
            best, best_d = q, (q - p) @ (q - p)
    return best


class HardwareEstimator(nn.Module):
    """Per-step Gaussian factor over the sensor bias: features_t -> (mean_t, log_std_t).

    The mean is the residual plus a learned correction: a plain MLP only fits the biases it
    was trained on and shrank others toward them ((-1, -1) came out as (-0.78, -0.82)); the
    skip extrapolates and leaves the network the odometry-error correction."""

    def __init__(self, hidden: Sequence[int], position_scale: float, min_log_std: float, max_log_std: float):
        super().__init__()
        self.hidden = tuple(hidden)
        self.position_scale, self.min_log_std, self.max_log_std = position_scale, min_log_std, max_log_std
        self.net = mlp([FEATURE_SIZE, *hidden], 4)

    def features(self, residual: np.ndarray, time_frac: float, holonomic: np.ndarray) -> torch.Tensor:
        r = torch.as_tensor(residual, dtype=torch.float32) / self.position_scale
        n = r.shape[0]
        return torch.cat([r, torch.full((n, 1), float(time_frac)),
                          torch.as_tensor(holonomic, dtype=torch.float32).reshape(n, 1)], -1)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(features).chunk(2, -1)
        return mean + features[..., :2] * self.position_scale, log_std.clamp(self.min_log_std, self.max_log_std)


class ActingLatent:
    """What each slot of a batch of ``profiles`` acts with for its bias estimate: (z_e (B, z_hw_dim),
    the part of the estimate taken off its readings (B, 2)). ``anchor`` ``hull``: the map's z_e at
    the estimate's nearest in-range point and the rest; ``profile``: the z_e mean of a pretrained
    profile of the slot's drive (and body) and the estimate's offset from that profile's bias, the
    profile kept until another is nearer by more than ``margin`` (:meth:`BiasToLatent.nearest_profile`).
    Holds the anchors of one episode: a new one per rollout. ``drive_fit`` with candidate
    ``bodies`` (adapt/drive_fit.py): its slots read no declared body; each acts with every
    candidate body's z_e weighted by its posterior (``body_latent`` ``posterior``), or with the most
    likely body's (``likeliest``, and always with the profile anchor)."""

    def __init__(self, to_latent: BiasToLatent, profiles: Sequence[HardwareProfile], anchor: str = "hull",
                 margin: float = 0.0, drive_fit: Any = None, body_latent: str = DescriptorConfig.body_latent):
        if body_latent not in BODY_WEIGHTINGS:
            raise ValueError(f"body_latent must be one of {BODY_WEIGHTINGS}, got {body_latent!r}")
        self.body_likeliest = body_latent == "likeliest"
        self.body_fit = drive_fit if drive_fit is not None and drive_fit.bodies and len(drive_fit.slots) else None
        fitted = set() if self.body_fit is None else set(self.body_fit.slots.tolist())
        kinds = [(p.drive, p.body) for p in profiles]
        # The slots of each (drive, body): z_e = W bias + b_body per group.
        groups = {k: [i for i, x in enumerate(kinds) if x == k and i not in fitted] for k in dict.fromkeys(kinds)}
        self.groups = {k: torch.tensor(v) for k, v in groups.items() if v}
        self.to_latent, self.anchor, self.margin = to_latent, anchor, margin
        self.anchored = torch.full((len(profiles),), -1, dtype=torch.long)

    def __call__(self, mean: torch.Tensor, level: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``level`` (B,): each slot's drive level for the map's drive column (None: the mean; the
        profile anchor reads none)."""
        z = torch.empty(mean.shape[0], self.to_latent.z_hw_dim)
        point = torch.empty_like(mean)
        for (drive, body), idx in self.groups.items():
            if self.anchor == "profile":
                point[idx], z[idx], self.anchored[idx] = self.to_latent.nearest_profile(
                    mean[idx], drive, body, self.anchored[idx], self.margin)
            else:
                point[idx] = self.to_latent.clip(mean[idx], drive)
                z[idx] = self.to_latent(mean[idx], drive, body, None if level is None else level[idx])
        if self.body_fit is not None:
            self._fitted_bodies(mean, level, z, point)
        return z, mean - point

    def _fitted_bodies(self, mean: torch.Tensor, level: torch.Tensor | None, z: torch.Tensor,
                       point: torch.Tensor) -> None:
        """In place: the drive fit's slots' z_e and in-range point, from its posterior over the bodies."""
        fit = self.body_fit
        idx = torch.from_numpy(fit.slots)
        weight = torch.from_numpy(fit.body_posterior())  # (n, bodies)
        if self.anchor == "profile":
            best = weight.argmax(1)
            for k, body in enumerate(fit.bodies):
                sel = idx[best == k]
                point[sel], z[sel], self.anchored[sel] = self.to_latent.nearest_profile(
                    mean[sel], "differential", body, self.anchored[sel], self.margin)
            return
        if self.body_likeliest:  # one-hot at the likeliest body: the one the drive compensation acts for
            weight = torch.nn.functional.one_hot(weight.argmax(1), weight.shape[1]).to(weight.dtype)
        point[idx] = self.to_latent.clip(mean[idx], "differential")
        lv = None if level is None else level[idx]
        z[idx] = sum(weight[:, k:k + 1] * self.to_latent(mean[idx], "differential", body, lv).double()
                     for k, body in enumerate(fit.bodies)).float()


@dataclass
class GaussianPosterior:
    """Diagonal Gaussian in natural parameters, so adding a per-step factor is two additions."""

    precision: torch.Tensor   # (N, 2)
    eta: torch.Tensor         # (N, 2) precision * mean

    @classmethod
    def from_moments(cls, mean: torch.Tensor, std: torch.Tensor) -> "GaussianPosterior":
        precision = 1.0 / std.pow(2)
        return cls(precision.clone(), (precision * mean).clone())

    def update(self, mean: torch.Tensor, log_std: torch.Tensor) -> None:
        p = torch.exp(-2.0 * log_std)
        self.precision = self.precision + p
        self.eta = self.eta + p * mean

    @property
    def mean(self) -> torch.Tensor:
        return self.eta / self.precision

    @property
    def std(self) -> torch.Tensor:
        return self.precision.rsqrt()

    def clone(self) -> "GaussianPosterior":
        return GaussianPosterior(self.precision.clone(), self.eta.clone())

    def rebuild(self, prior: "GaussianPosterior", mean: torch.Tensor, log_std: torch.Tensor) -> None:
        """In place: ``prior`` times the factors (mean[k], log_std[k]) of every reading k so far,
        multiplied in reading order (so the same factors give the same bits as one update each)."""
        rebuilt = prior.clone()
        for k in range(mean.shape[0]):
            rebuilt.update(mean[k], log_std[k])
        self.precision, self.eta = rebuilt.precision, rebuilt.eta


def centroid_prior(pretrained: Sequence[HardwareProfile], drives: Sequence[str], std_scale: float) -> GaussianPosterior:
    """The online start of each slot: the same-drive centroid of the pretrained biases, with
    their spread (x ``std_scale``, at least 0.05) as std."""
    means, stds = [], []
    for d in drives:
        pts = torch.tensor([p.sensor.bias for p in pretrained if p.drive == d] or
                           [p.sensor.bias for p in pretrained], dtype=torch.float32)
        means.append(pts.mean(0))
        stds.append(pts.std(0, unbiased=False).clamp_min(0.05) * std_scale)
    return GaussianPosterior.from_moments(torch.stack(means), torch.stack(stds))


def posterior_nll(est: HardwareEstimator, features: torch.Tensor, target: torch.Tensor,
                  prior_mean: torch.Tensor, prior_std: torch.Tensor) -> torch.Tensor:
    """Gaussian NLL of the target under the PRODUCT of the factors after each step t = 0..T,
    with the training targets' own prior in the product. Trained through the product, not
    factor by factor: a factor fitted alone learns E[bias | r_t], which holds the training
    prior, and 40 such factors count it 40 times (measured: 0.93-0.99 per task instead of
    0.99-1.00); with the prior explicit the factors need not learn it."""
    mean, log_std = est(features)                       # (T + 1, B, 2)
    precision = torch.exp(-2.0 * log_std)
    p0 = prior_std.pow(-2)
    P = precision.cumsum(0) + p0
    post_mean = ((precision * mean).cumsum(0) + p0 * prior_mean) / P
    return (0.5 * ((post_mean - target) ** 2 * P - P.log())).sum(-1).mean()


def jittered(profile: HardwareProfile, rng: np.random.Generator, jitter: float) -> HardwareProfile:
    """The profile with its sensor bias moved uniformly within +-jitter per axis: the estimator
    trains on a continuum of sensors, not on the grid's few."""
    bias = np.asarray(profile.sensor.bias) + rng.uniform(-jitter, jitter, 2)
    return dataclasses.replace(profile, sensor=dataclasses.replace(profile.sensor, bias=(float(bias[0]),
                                                                                         float(bias[1]))))


def new_estimator(cfg: EstimatorConfig, position_scale: float) -> HardwareEstimator:
    return HardwareEstimator(cfg.hidden, position_scale, cfg.min_log_std, cfg.max_log_std)


def save_estimator(path, est: HardwareEstimator, extra: dict[str, Any]):
    """The online-identification estimator with its constructor parameters."""
    payload = {"format": FORMAT + "/estimator", "version": VERSION, "state": est.state_dict(),
               "hidden": list(est.hidden), "position_scale": est.position_scale,
               "min_log_std": est.min_log_std, "max_log_std": est.max_log_std, **extra}
    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_estimator(path) -> tuple[HardwareEstimator, dict[str, Any]]:
    payload = load_torch_file(path, "estimator", f"{FORMAT}/estimator")
    try:
        est = HardwareEstimator(tuple(payload["hidden"]), float(payload["position_scale"]),
                                float(payload["min_log_std"]), float(payload["max_log_std"]))
        est.load_state_dict(payload["state"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: estimator does not match its parameters ({exc})") from None
    est.requires_grad_(False)
    return est, payload
