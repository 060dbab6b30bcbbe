"""Which body a new differential robot has, read in its first episode: the body as a class among
the pretrained bodies of its drive (issue 29's descriptor), from the same evidence the drive fit
reads its gain from.

The descriptor's drive fit (adapt/drive_fit.py) scores shadows of the robot's DECLARED body, one
per candidate gain, against its heading readings. Here, beside it, every pretrained body of the
robot's drive gets such a set of shadows (its spec sheet the robot's own, the body swapped), and
each body's evidence is the fit's likelihood summed over its gains (the same gain prior, the same
heading noise, a constant heading offset fitted per shadow). The robot runs as the descriptor runs
it on the seed folder's policy (first episode per task, nothing trained, no reward); the side
shadows only watch. Printed per robot and step: the share of robots whose most likely body is
their own (strictly: a tie is not), and the mean posterior on it (bodies equally likely a priori).

With ``--success`` the body is fitted instead of declared (:class:`BodyDriveFit`: the drive fit's
candidates are every (body, gain) pair, so the shadow odometry, the path heading and the command
compensation read no declared body; the acting latent's intercept still reads it), and the first
and carried-over episodes' success is printed beside the descriptor's as configured, on the same
robots (evaluate_online's).

    python benchmarks/body_fit.py CONFIG RUN/seed_0 ROBOT [ROBOT ...] [--episodes 100] [--steps 1,3,6,10,20,40]
        [--success] [--derive NAME=BASE:key=val,...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types

import numpy as np

import derived_robots
from seed_grid import robots_of, seed_on_grid
from bullet_transfer.adapt.drive_fit import DriveFit, fit_settings, pretrained_scale, shadow_profile
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online
from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.sim.client import quiet_c_output


def body_name(body) -> str:
    return "default" if body is None else body.urdf


def log_evidence(fit: DriveFit) -> np.ndarray:
    """(n,) log of the fit's heading likelihood summed over its candidate gains under its prior
    (not normalised: every body has the same gains and prior)."""
    logp = fit.log_weights()
    top = logp.max(1, keepdims=True)
    return (top + np.log(np.exp(logp - top).sum(1, keepdims=True)))[:, 0]


class BodyWatch(DriveFit):
    """The configured drive fit, with one side fit per other candidate body (``bodies``; the
    batch's own body is this fit) stepped beside it; ``trace`` per episode: (step, (n, bodies)
    posterior over the bodies)."""

    def __init__(self, batch, cfg, bodies: list):
        settings = fit_settings(cfg.identification.descriptor.drive, cfg.pretrain_profiles)
        super().__init__(batch, *settings)
        self.fits: list[DriveFit] = []  # one per body, in ``bodies``' order
        for body in bodies:
            if all(p.body == body for p in batch.profiles):
                self.fits.append(self)
                continue
            view = types.SimpleNamespace(holonomic=batch.holonomic, cfg=batch.cfg, tasks=batch.tasks,
                                         profiles=[dataclasses.replace(p, body=body) for p in batch.profiles])
            self.fits.append(DriveFit(view, *settings))
        self.side = [fit for fit in self.fits if fit is not self]
        self.trace: list[list[tuple[int, np.ndarray]]] = []

    def start(self, batch) -> None:
        super().start(batch)
        for fit in self.side:
            fit.start(batch)
        self.trace.append([])

    def step(self, sent, batch) -> None:
        super().step(sent, batch)
        for fit in self.side:
            fit.step(sent, batch)
        logs = np.stack([log_evidence(fit) for fit in self.fits], 1)
        w = np.exp(logs - logs.max(1, keepdims=True))
        self.trace[-1].append((self.count, w / w.sum(1, keepdims=True)))

    def close(self) -> None:
        super().close()
        for fit in self.side:
            fit.close()


class BodyDriveFit(DriveFit):
    """The drive fit over (body, gain) pairs: shadows of every candidate body at every candidate
    gain, so that the shadow odometry, the path heading and the compensation (its pretrained
    reference drive the candidate body's) read no declared body. The posterior is over the pairs;
    the compensation takes the gain at its quantile of the gains' marginal, with that pair's body."""

    def __init__(self, batch, cfg, bodies: list):
        drive = cfg.identification.descriptor.drive
        super().__init__(batch, *fit_settings(drive, cfg.pretrain_profiles))
        if self.shadow is None:
            return
        self.shadow.close()
        episode_mean = drive.reference == "episode_mean"
        profiles = [batch.profiles[s] for s in self.slots]
        G = self.K
        self.body_reference = np.array([[pretrained_scale(cfg.pretrain_profiles, dataclasses.replace(p, body=b), episode_mean)
                                         for p in profiles] for b in bodies])  # (bodies, n, 2)
        self.gains = np.tile(self.gains, len(bodies))  # candidate k: body k // G, gain gains[k % G]
        self.K = len(self.gains)
        self.log_prior = self.episode_log_prior = np.tile(self.log_prior, len(bodies))
        self.sum_e, self.sum_e2 = np.zeros((len(profiles), self.K)), np.zeros((len(profiles), self.K))
        self.shadow = NavBatch(batch.cfg, [shadow_profile(dataclasses.replace(p, body=b), g)
                                           for p in profiles for b in bodies for g in self.gains[:G]],
                               tasks=batch.tasks, rng=np.random.default_rng(0))
        self.G = G

    def compensation(self) -> np.ndarray:
        post = self.posterior()
        order = np.argsort(self.gains, kind="stable")
        idx = np.argmax(np.cumsum(post[:, order], 1) >= self.quantile - 1e-12, axis=1)
        at = order[idx]
        reference = self.body_reference[at // self.G, np.arange(len(self.slots))]
        factor = reference / (self.spec * self.gains[at][:, None])
        return factor if self.up else np.minimum(1.0, factor)


def candidates(cfg, profile) -> list:
    """The pretrained bodies of ``profile``'s drive, and its own where none of them is."""
    bodies = list(dict.fromkeys(p.body for p in cfg.pretrain_profiles if p.drive == profile.drive))
    return bodies if profile.body in bodies else [*bodies, profile.body]


def classification(model, cfg, estimator, profile, seed: int, episodes: int, steps: list[int]) -> str:
    """The row of the body-classification table: the descriptor as configured, the side fits watching."""
    bodies = candidates(cfg, profile)
    own = bodies.index(profile.body)
    watches: list[BodyWatch] = []

    def build(batch):
        with quiet_c_output():  # the side bodies' first URDF loads would print the importer's warnings
            watches.append(BodyWatch(batch, cfg, bodies))
        return watches[-1]
    evaluate_online(model, cfg, estimator, profile, episodes, seed, carry=False,
                    **{**DescriptorIdentifier().modes(cfg), "drive_fit": build})
    cells = []
    for t in steps:
        post = np.concatenate([dict(ep)[t] for ep in watches[0].trace])  # every first episode, pooled
        hit = post[:, own] > np.delete(post, own, 1).max(1)  # a tie is not a hit
        cells.append(f"{hit.mean():.3f} ({post[:, own].mean():.3f})")
    return f"| {profile.name} | {body_name(profile.body)} | {', '.join(map(body_name, bodies))} | {' / '.join(cells)} |"


def success(model, cfg, estimator, profile, seed: int, episodes: int) -> list[str]:
    """Rows of the success table: the descriptor as configured, then with the body fitted."""
    def build(batch):
        with quiet_c_output():
            return BodyDriveFit(batch, cfg, candidates(cfg, profile))
    rows = []
    for label, extra in (("descriptor (declared body)", {}), ("descriptor, body fitted", {"drive_fit": build})):
        res = evaluate_online(model, cfg, estimator, profile, episodes, seed, carry=True,
                              **{**DescriptorIdentifier().modes(cfg), **extra})
        rows.append(f"| {profile.name} | {label} | {' / '.join(f'{r.mean():.3f}' for r in res.first)} | "
                    f"{' / '.join(f'{r.mean():.3f}' for r in res.carried)} |")
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("robots", nargs="+")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--steps", default="1,3,6,10,20,40")
    ap.add_argument("--success", action="store_true",
                    help="first-episode and carried-over success with the body fitted (BodyDriveFit) beside the declared body's")
    derived_robots.add_derive_argument(ap)
    args = ap.parse_args(argv)
    cfg = derived_robots.with_derived(load_config(args.config), args.derive)
    if not cfg.identification.descriptor.drive.gains:
        sys.exit(f"{args.config}: identification.descriptor.drive.gains is empty (no drive fit to read the body beside)")
    steps = [int(s) for s in args.steps.split(",")]
    if not all(1 <= t <= cfg.episode_length for t in steps):
        sys.exit(f"--steps: each between 1 and the episode's {cfg.episode_length} steps; got {args.steps!r}")
    profiles = robots_of(cfg, args.robots, args.config)
    for profile in profiles:
        if profile.drive != "differential":
            sys.exit(f"{profile.name}: a {profile.drive} robot (the drive fit and its shadows are differential robots')")
    model, seed, estimator = seed_on_grid(args.seed_dir, cfg, args.config)
    if args.success:
        print(f"| robot | identifier | first episode, tasks {', '.join(map(str, cfg.pretrain.tasks))} | carried over |")
        print("|---|---|---|---|")
    else:
        print(f"| robot | its body | candidates | own body most likely (mean posterior on it), after steps "
              f"{', '.join(map(str, steps))}, tasks pooled |")
        print("|---|---|---|---|")
    for profile in profiles:
        rows = (success(model, cfg, estimator, profile, seed, args.episodes) if args.success
                else [classification(model, cfg, estimator, profile, seed, args.episodes, steps)])
        for row in rows:
            print(row, flush=True)


if __name__ == "__main__":
    main()
