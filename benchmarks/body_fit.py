"""Which body a new differential robot has, read in its first episode: the body as a class among
the pretrained bodies of its drive (issue 29's descriptor), from the same evidence the drive fit
reads its gain from.

The descriptor's drive fit (adapt/drive_fit.py) scores shadows of the robot's DECLARED body, one
per candidate gain, against its heading readings. Here, beside it, a second fit with every
candidate body (``DriveFit(bodies=...)``, the package's ``identification.descriptor.body: fitted``:
a shadow per (body, gain) pair, the spec sheet the robot's own, one gain prior, equal odds over
the bodies) watches the same commands. The robot runs as the descriptor runs it on the seed
folder's policy (first episode per task, nothing trained, no reward); the watching fit only
reads. Printed per robot and step: the share of robots whose most likely body is their own
(strictly: a tie is not), and the mean posterior on it.

With ``--success`` the first and carried-over episodes' success of the descriptor as configured
and with ``body: fitted`` (the body read, not declared: the drive fit, the shadow odometry, the
path heading, the compensation and the acting z_e's intercept) are printed side by side, on the
same robots (evaluate_online's).

    python benchmarks/body_fit.py CONFIG RUN/seed_0 ROBOT [ROBOT ...] [--episodes 100] [--steps 1,3,6,10,20,40]
        [--success] [--derive NAME=BASE:key=val,...]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import derived_robots
from seed_grid import robots_of, seed_on_grid
from bullet_transfer.adapt.drive_fit import DriveFit, body_label, fit_settings, pretrained_bodies
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.sim.client import quiet_c_output


class BodyWatch(DriveFit):
    """The configured drive fit, with a fit over every candidate body (``bodies``) stepped beside
    it; ``trace`` per episode: (step, (n, bodies) posterior over the bodies)."""

    def __init__(self, batch, cfg, bodies: list):
        settings = fit_settings(cfg.identification.descriptor.drive, cfg.pretrain_profiles)
        super().__init__(batch, *settings)
        self.side = DriveFit(batch, *settings, bodies=bodies)
        self.trace: list[list[tuple[int, np.ndarray]]] = []

    def start(self, batch) -> None:
        super().start(batch)
        self.side.start(batch)
        self.trace.append([])

    def step(self, sent, batch) -> None:
        super().step(sent, batch)
        self.side.step(sent, batch)
        self.trace[-1].append((self.count, self.side.body_posterior()))

    def close(self) -> None:
        super().close()
        self.side.close()


def candidates(cfg, profile) -> list:
    """The pretrained bodies of ``profile``'s drive, and its own where none of them is."""
    bodies = pretrained_bodies(cfg.pretrain_profiles, profile.drive)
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
    return f"| {profile.name} | {body_label(profile.body)} | {', '.join(map(body_label, bodies))} | {' / '.join(cells)} |"


def success(model, cfg, estimator, profile, seed: int, episodes: int) -> list[str]:
    """Rows of the success table: the descriptor as configured, then with the body fitted."""
    fitted = with_overrides(cfg, {"identification.descriptor.body": "fitted"})
    rows = []
    for label, c in (("descriptor (declared body)", cfg), ("descriptor, body fitted", fitted)):
        with quiet_c_output():  # the other bodies' first URDF loads would print the importer's warnings
            res = evaluate_online(model, c, estimator, profile, episodes, seed, carry=True,
                                  **DescriptorIdentifier().modes(c))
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
