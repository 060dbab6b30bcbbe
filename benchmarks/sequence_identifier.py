"""A learned sequence identifier (RMA's adaptation module, Kumar et al. 2021), for a side-by-side
comparison with the ``descriptor`` identifier: benchmarks/sequence_r2.py (R^2 of each component,
acting with a wrong z_e) and benchmarks/sequence_online.py (success on new robots) use it.

The model is a GRU over the robot's stream, one frame per reading (:class:`StreamFeatures`): the
reading's residual against the command odometry at the SPEC SHEET's drive and its mean so far,
the heading read, the command that moved the robot there, t / T, and the step's increments of the
residual and of the heading read. At every step it outputs a
diagonal Gaussian over the descriptor: sensor bias (x, y), heading bias, log noise variance, log
drive per axis (speed, turn rate: the episode's drive over the spec sheet's). One model per
(drive, body) of the grid, trained after pretraining with every pretrained network frozen, on
robots drawn around and beyond the grid (:func:`training_robots`): the policy acts with a random
same-drive pretrained z_e plus noise, as the estimator is trained, so its actions carry nothing
of the robot. Half the training robots keep their grid profile's drive (per-episode draws
included), half get a fixed gain drawn over [--gain-low, --gain-high] (a new robot's).

On a new robot (:func:`sequence_first_episode`) the GRU's reading at every step stands in for
the descriptor's helpers in adapt/online.py's run_online: the bias posterior (z_e through the
descriptor's acting latent, its anchor included, the rest of the estimate taken off the
readings), the heading bias taken off the headings the policy sees, and the drive per axis, by
which the commands are scaled to the pretraining's (identification.descriptor.drive's
``reference`` and ``compensate_up``). Noise matching is left
out. Nothing is trained on the robot and no reward is read. :class:`SequenceDriveFit` instead keeps
the descriptor whole and gives its drive fit the GRU's speed drive (sequence_online.py ``--hybrid``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

import descriptor_r2
from bullet_transfer.adapt.drive_fit import DriveFit, fit_settings, pretrained_scale, spec_scale
from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior
from bullet_transfer.adapt.online import run_online
from bullet_transfer.core import seeds
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.adam import Adam
from bullet_transfer.learn.latents import task_latent

COMPONENTS = ("bias x", "bias y", "heading bias", "log noise variance", "log speed", "log turn rate")
FEATURES = 14  # StreamFeatures.frame


class SequenceIdentifier(nn.Module):
    """GRU over per-step features -> diagonal Gaussian over the descriptor at every step."""

    def __init__(self, hidden: int = 64, out: int = len(COMPONENTS)):
        super().__init__()
        self.inp = nn.Sequential(nn.Linear(FEATURES, hidden), nn.Tanh())
        self.gru = nn.GRU(hidden, hidden)
        self.head = nn.Linear(hidden, 2 * out)
        self.register_buffer("mu", torch.zeros(out))
        self.register_buffer("sd", torch.ones(out))

    def forward(self, x: torch.Tensor, hidden: torch.Tensor | None = None):
        """(steps, B, FEATURES) -> standardised mean and log std (steps, B, out), and the GRU's state."""
        h, hidden = self.gru(self.inp(x), hidden)
        mean, log_std = self.head(h).chunk(2, -1)
        return mean, log_std.clamp(-5.0, 3.0), hidden

    def predict(self, x: torch.Tensor, hidden: torch.Tensor | None = None):
        """:meth:`forward` in the descriptor's units: mean and std (steps, B, out), and the state."""
        with torch.no_grad():
            mean, log_std, hidden = self(x, hidden)
            return mean * self.sd + self.mu, log_std.exp() * self.sd, hidden


class StreamFeatures(CommandOdometry):
    """The GRU's input, one frame per reading: the command odometry at the SPEC SHEET's drive
    (gain 1, no per-episode draw) from the known start, along the RAW headings read (whatever a
    correction takes off them), and the frame of each reading against it. ``frame`` after the
    reset (command 0) and after each step (the command the robot was sent)."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, position_scale: float):
        super().__init__(batch, diff_accel_limit)
        self.batch, self.position_scale = batch, position_scale
        self.scale = np.stack([spec_scale(p) for p in batch.profiles])

    def start(self, observed_heading: np.ndarray | None = None) -> None:
        super().start(self.batch.reading[:, 2])
        self.t, self.sum_residual = 0, np.zeros((self.batch.n, 2))
        self.last_residual, self.last_heading = None, None

    def reheading(self, observed_heading: np.ndarray) -> None:
        pass  # the frames read the raw headings

    def step(self, action: np.ndarray, observed_heading: np.ndarray | None = None) -> np.ndarray:
        super().step(action, self.batch.reading[:, 2])
        self.t += 1
        return self.xy

    def frame(self, command: np.ndarray) -> np.ndarray:
        """(B, FEATURES): residual, its mean so far, the heading read (cos, sin, raw), the command,
        t / T, first, and the step's increments: of the residual (the sensor noise's own, where the
        drive drifts slowly) and of the heading read (the turn the command made)."""
        r = self.batch.reading
        residual = (r[:, :2] - self.xy) / self.position_scale
        self.sum_residual += residual
        f = np.empty((self.batch.n, FEATURES))
        f[:, 0:2], f[:, 2:4] = residual, self.sum_residual / (self.t + 1)
        f[:, 4], f[:, 5], f[:, 6] = np.cos(r[:, 2]), np.sin(r[:, 2]), r[:, 2]
        f[:, 7:9] = np.clip(command, -1.0, 1.0)
        f[:, 9], f[:, 10] = self.t / self.batch.episode_length, float(self.t == 0)
        first = self.last_residual is None
        f[:, 11:13] = 0.0 if first else residual - self.last_residual
        f[:, 13] = 0.0 if first else np.angle(np.exp(1j * (r[:, 2] - self.last_heading)))
        self.last_residual, self.last_heading = residual.copy(), r[:, 2].copy()
        return f


def rollout(model, cfg, bots, acting: torch.Tensor, tasks: np.ndarray, rng: np.random.Generator,
            deterministic: bool) -> tuple[torch.Tensor, np.ndarray]:
    """One episode per robot, the policy acting with ``acting``; returns the frames (T + 1, B,
    FEATURES) and the true descriptor (B, len(COMPONENTS))."""
    grid_tasks = [list(cfg.pretrain.tasks).index(int(t)) for t in tasks]
    z_task = model.task_embedding.mean.detach()[grid_tasks]
    batch = NavBatch(cfg, bots, rng=rng)
    try:
        T, B = batch.episode_length, batch.n
        stream = StreamFeatures(batch, cfg.estimator.diff_accel_limit, model.spec.position_scale)
        obs = batch.reset(tasks)
        drive = batch.command_scale / stream.scale  # this episode's drive over the spec sheet
        stream.start()
        feats = np.zeros((T + 1, B, FEATURES))
        feats[0] = stream.frame(np.zeros((B, 2)))
        with torch.no_grad():
            for t in range(T):
                dist = model.action_dist(torch.from_numpy(obs), torch.cat([z_task, acting], -1))
                action = (dist.mean if deterministic else dist.sample()).numpy().astype(np.float64)
                obs, _, _, _ = batch.step(action)
                stream.step(action)
                feats[t + 1] = stream.frame(action)
    finally:
        batch.close()
    truth = np.column_stack([
        [p.sensor.bias[0] for p in bots], [p.sensor.bias[1] for p in bots],
        [p.sensor.heading_bias for p in bots], np.log([p.sensor.covariance[0][0] for p in bots]),
        np.log(drive[:, 0]), np.log(drive[:, 1])])
    return torch.tensor(feats, dtype=torch.float32), truth


def acting_latents(model, cfg, drive: str, n: int, rng: np.random.Generator, noise: float) -> torch.Tensor:
    same = [i for i, p in enumerate(cfg.pretrain_profiles) if p.drive == drive]
    means = model.hw_embedding.mean.detach()
    return means[rng.choice(same, n)] + noise * torch.as_tensor(rng.standard_normal((n, means.shape[1])), dtype=torch.float32)


def groups(cfg) -> dict[str, list]:
    """The pretrained profiles by (drive, body), each group named for its first profile: one
    sequence model per group (a body's response to a command is its own)."""
    out: dict[tuple, list] = {}
    for p in cfg.pretrain_profiles:
        out.setdefault((p.drive, p.body), []).append(p)
    return {g[0].name: g for g in out.values()}


def group_of(cfg, profile) -> str:
    """The group whose model reads ``profile``: its drive and body's, else its drive's first."""
    named = groups(cfg)
    return next((k for k, g in named.items() if (g[0].drive, g[0].body) == (profile.drive, profile.body)),
                next(k for k, g in named.items() if g[0].drive == profile.drive))


def training_robots(cfg, bases: list, n: int, rng: np.random.Generator, args) -> list:
    """Robots around and beyond the grid: descriptor_r2's sampler over wider ranges, each on a
    random profile of ``bases`` (one drive and body); half at a fixed drawn gain. ``args.spike``:
    the probability that a robot's heading bias is 0 and, separately, that its sensor is its base
    profile's own (bias and noise): a prior with mass where most sensors are, as the descriptor's
    significance threshold on the heading has."""
    drive = bases[0].drive
    wide = argparse.Namespace(bias_low=args.bias_low - 0.5, bias_high=args.bias_high + 0.5,
                              noise_low=args.noise_low * 0.5, noise_high=args.noise_high * 1.5,
                              heading=args.heading * 1.5, fixed_drive=None)
    out = []
    for i, bot in enumerate(descriptor_r2.robots(cfg, drive, n, rng, wide, bases[0])):
        base = bases[rng.integers(len(bases))]
        actuator = base.actuator
        if i % 2:
            actuator = dataclasses.replace(actuator, gain=float(rng.uniform(args.gain_low, args.gain_high)),
                                           speed_jitter=0.0, turn_jitter=0.0)
        sensor = bot.sensor
        if args.spike and rng.random() < args.spike:
            sensor = dataclasses.replace(sensor, bias=base.sensor.bias, covariance=base.sensor.covariance)
        if args.spike and rng.random() < args.spike:
            sensor = dataclasses.replace(sensor, heading_bias=0.0)
        out.append(dataclasses.replace(base, name=bot.name, sensor=sensor, actuator=actuator))
    return out


def train(net: SequenceIdentifier, X: torch.Tensor, Y: torch.Tensor, iters: int, lr: float,
          minibatch: int, gen: torch.Generator) -> float:
    net.mu.copy_(Y.mean(0))
    net.sd.copy_(Y.std(0).clamp_min(1e-3))
    target = (Y - net.mu) / net.sd
    opt = Adam(net.parameters(), lr=lr)
    loss = torch.tensor(0.0)
    for it in range(iters):
        idx = torch.randint(0, X.shape[1], (minibatch,), generator=gen)
        mean, log_std, _ = net(X[:, idx])
        loss = (0.5 * ((target[idx] - mean) / log_std.exp()) ** 2 + log_std).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        for g in opt.param_groups:
            g["lr"] = lr * (1.0 - it / iters)
    return float(loss.detach())


def fit(model, cfg, bases: list, args) -> tuple[SequenceIdentifier, int, float, float]:
    """The sequence model of the robots of ``bases``' drive and body: (net, training robots, last
    NLL, seconds collecting)."""
    drive = bases[0].drive
    t0 = time.time()
    torch.manual_seed(args.seed)  # the rollouts' sampled actions
    rng = np.random.default_rng(args.seed + 1)
    feats, truths = [], []
    chunk = 256
    for _ in range(0, args.train_robots, chunk):
        bots = training_robots(cfg, bases, chunk, rng, args)
        acting = acting_latents(model, cfg, drive, chunk, rng, cfg.estimator.act_noise)
        tasks = np.asarray(cfg.pretrain.tasks)[rng.integers(0, len(cfg.pretrain.tasks), chunk)]
        f, y = rollout(model, cfg, bots, acting, tasks, rng, deterministic=False)
        feats.append(f)
        truths.append(y)
    X, Y = torch.cat(feats, 1), torch.tensor(np.concatenate(truths), dtype=torch.float32)
    t_data = time.time() - t0
    net = SequenceIdentifier(args.hidden)
    loss = train(net, X, Y, args.iters, args.lr, args.minibatch, torch.Generator().manual_seed(args.seed))
    return net, X.shape[1], loss, t_data


def save(net: SequenceIdentifier, folder: str, group: str, seed_dir: str) -> None:
    """DIR/GROUP.pt: the model, its width and the seed folder whose policy it was trained on."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    torch.save({"hidden": net.gru.hidden_size, "features": FEATURES, "state": net.state_dict(),
                "seed_dir": str(Path(seed_dir).resolve())},
               Path(folder) / f"{group}.pt")


def load(folder: str, group: str, seed_dir: str) -> SequenceIdentifier:
    """The model :func:`save` wrote for ``seed_dir``'s policy (a model of another folder is refused)."""
    path = Path(folder) / f"{group}.pt"
    if not path.is_file():
        raise SystemExit(f"{path}: no model of group {group!r} (benchmarks/sequence_r2.py --save {folder} writes one)")
    payload = torch.load(path, weights_only=True)
    if payload.get("seed_dir") not in (None, str(Path(seed_dir).resolve())):
        raise SystemExit(f"{path}: trained on {payload['seed_dir']}'s policy, not {seed_dir}'s")
    if payload.get("features", 11) != FEATURES:
        raise SystemExit(f"{path}: a model over {payload.get('features', 11)} features per frame, not {FEATURES} "
                         "(written by an older sequence_identifier.py: train it again)")
    net = SequenceIdentifier(payload["hidden"])
    net.load_state_dict(payload["state"])
    return net.requires_grad_(False)


def add_training_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--train-robots", type=int, default=8192)
    ap.add_argument("--robots", type=int, default=256)
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--minibatch", type=int, default=256)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--gain-low", type=float, default=0.6)
    ap.add_argument("--gain-high", type=float, default=1.5)
    ap.add_argument("--spike", type=float, default=0.0, help="training_robots' spike probability")
    descriptor_r2.add_robot_arguments(ap)  # the test robots' ranges; the training robots' are wider


class SequenceReader(StreamFeatures):
    """The GRU reading the stream as it comes, as run_online's ``odometry``: one GRU step per
    reading; ``rebuild`` sets the bias posterior to the GRU's. ``exact``: parts ("bias",
    "heading", "drive") whose reading is replaced by the robot's true value (a diagnosis of which
    part loses the episode; an identifier may not read them)."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float, net: SequenceIdentifier, position_scale: float,
                 exact: frozenset[str] = frozenset()):
        super().__init__(batch, diff_accel_limit, position_scale)
        self.net, self.exact = net, exact
        self.trace: list[tuple[int, float, float, float]] = []  # (t, bias RMS error, |heading error|, speed drive)

    def _advance(self, command: np.ndarray) -> None:
        mean, std, self.hidden = self.net.predict(torch.tensor(self.frame(command)[None], dtype=torch.float32),
                                                  self.hidden)
        self.mean, self.std = mean[0].double().numpy(), std[0].double().numpy()
        profiles = self.batch.profiles
        if "bias" in self.exact:
            self.mean[:, :2], self.std[:, :2] = [p.sensor.bias for p in profiles], 0.01
        if "heading" in self.exact:
            self.mean[:, 2] = [p.sensor.heading_bias for p in profiles]
        if "drive" in self.exact:
            self.mean[:, 4:6] = np.log(self.batch.command_scale / self.scale)
        bias_error = self.mean[:, :2] - [p.sensor.bias for p in profiles]
        heading_error = self.mean[:, 2] - [p.sensor.heading_bias for p in profiles]
        self.trace.append((self.t, float(np.sqrt((bias_error ** 2).mean())), float(np.abs(heading_error).mean()),
                           float(np.exp(self.mean[:, 4]).mean())))

    def start(self, observed_heading: np.ndarray | None = None) -> None:
        super().start()
        self.hidden = None
        self._advance(np.zeros((self.batch.n, 2)))

    def step(self, action: np.ndarray, observed_heading: np.ndarray | None = None) -> np.ndarray:
        super().step(action)
        self._advance(action)
        return self.xy

    def rebuild(self, posterior, prior, features, t: int, estimator) -> None:
        got = type(posterior).from_moments(torch.tensor(self.mean[:, :2], dtype=torch.float32),
                                           torch.tensor(self.std[:, :2], dtype=torch.float32))
        posterior.precision, posterior.eta = got.precision, got.eta


class SequenceHeading:
    """run_online's ``path_heading``: the GRU's heading bias, taken off at every step."""

    def __init__(self, reader: SequenceReader):
        self.reader = reader

    def start(self, batch: NavBatch, base) -> None:
        self.base = np.broadcast_to(np.asarray(base, dtype=float), (batch.n,)).copy()

    def hold(self, t: int, action: np.ndarray) -> np.ndarray:
        return action

    def step(self, t: int, sent: np.ndarray, batch: NavBatch) -> None:
        pass

    def bias_at(self, t: int) -> np.ndarray:
        return np.where(self.reader.batch.holonomic, 0.0, self.reader.mean[:, 2]) + self.base


class SequenceDrive:
    """run_online's ``drive_fit``: each differential robot's commands scaled to the pretraining's
    drive, by the GRU's drive per axis (holonomic robots unchanged, as the descriptor's)."""

    def __init__(self, reader: SequenceReader, cfg):
        drive = cfg.identification.descriptor.drive
        self.reader, self.up = reader, bool(drive.compensate_up)
        profiles = reader.batch.profiles
        self.slots = np.flatnonzero(~reader.batch.holonomic)
        self.reference = np.array([pretrained_scale(cfg.pretrain_profiles, p, drive.reference == "episode_mean")
                                   for p in profiles])
        self.spec = np.stack([spec_scale(p) for p in profiles])

    def compensate(self, action: np.ndarray) -> np.ndarray:
        factor = self.reference / (self.spec * np.exp(self.reader.mean[:, 4:6]))
        factor = factor if self.up else np.minimum(1.0, factor)
        sent = np.array(action, dtype=np.float64)
        sent[self.slots] = np.clip(np.clip(sent[self.slots], -1.0, 1.0) * factor[self.slots], -1.0, 1.0)
        return sent.astype(np.asarray(action).dtype)

    def slot_gains(self, n: int) -> np.ndarray:
        return np.exp(self.reader.mean[:, 4])


def sequence_first_episode(model, cfg, estimator, net, profile, episodes: int, seed: int,
                           exact: frozenset[str] = frozenset(), trace: list | None = None) -> np.ndarray:
    """(tasks, episodes) first-episode successes with the GRU's helpers (evaluate_online's robots
    and noise stream: the same seeds, a fresh robot per episode)."""
    ec, tasks = cfg.estimator, list(cfg.pretrain.tasks)
    to_latent = BiasToLatent(model, list(cfg.pretrain_profiles))
    prior = centroid_prior(list(cfg.pretrain_profiles), [profile.drive] * episodes, ec.prior_std_scale)
    batch = NavBatch(cfg, [profile] * episodes, rng=np.random.default_rng(seeds.online_rollouts(seed)))
    out = np.zeros((len(tasks), episodes), bool)
    try:
        reader = SequenceReader(batch, ec.diff_accel_limit, net, model.spec.position_scale, exact)
        dc = cfg.identification.descriptor  # the descriptor's acting latent: hull or profile anchor
        modes = {"calibrate": True, "odometry": reader, "path_heading": SequenceHeading(reader),
                 "drive_fit": SequenceDrive(reader, cfg), "anchor": dc.anchor, "anchor_margin": dc.anchor_margin}
        for i, t in enumerate(tasks):
            reader.trace = []
            out[i] = run_online(model, batch, np.full(episodes, t), task_latent(model, cfg, t, episodes),
                                estimator, to_latent, prior, ec.diff_accel_limit, **modes).success
            if trace is not None:
                trace.append(reader.trace)
    finally:
        batch.close()
    return out


class SequenceDriveFit(DriveFit):
    """The descriptor's drive fit (its shadows, one per candidate gain, on which its shadow
    odometry, path heading and compensation all read ``posterior``) with its weights over the
    candidates taken from the GRU's speed drive instead (``mode`` "replace": a Gaussian in log gain
    at the GRU's mean and std) or from both ("product": that times the fit's own heading
    likelihood). The GRU reads the same stream as the robot is sent it, one step per reading."""

    def __init__(self, batch: NavBatch, cfg, net: SequenceIdentifier, position_scale: float, mode: str):
        if mode not in ("replace", "product"):
            raise ValueError(f"mode must be 'replace' or 'product', got {mode!r}")
        super().__init__(batch, *fit_settings(cfg.identification.descriptor.drive, cfg.pretrain_profiles))
        self.mode = mode
        self.reader = SequenceReader(batch, cfg.estimator.diff_accel_limit, net, position_scale)
        self.trace: list[list[tuple[int, float, float]]] = []  # per episode: (step, heading fit's gain, GRU's speed)

    def start(self, batch: NavBatch) -> None:
        super().start(batch)
        self.reader.start()
        self.trace.append([])

    def step(self, sent: np.ndarray, batch: NavBatch) -> None:
        super().step(sent, batch)
        self.reader.step(sent)
        own = DriveFit.posterior(self) @ self.gains
        self.trace[-1].append((self.count, float(own.mean()), float(np.exp(self.reader.mean[self.slots, 4]).mean())))

    def posterior(self) -> np.ndarray:
        mean, std = self.reader.mean[self.slots, 4:5], self.reader.std[self.slots, 4:5]
        logp = -0.5 * ((np.log(self.gains)[None] - mean) / std) ** 2
        if self.mode == "product":
            logp = logp + np.log(np.maximum(super().posterior(), 1e-300))
        w = np.exp(logp - logp.max(1, keepdims=True))
        return w / w.sum(1, keepdims=True)
