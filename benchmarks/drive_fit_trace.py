"""Where the descriptor's drive fit loses a robot's first episode (nothing trained, no reward):
first-episode success per task as configured, or with one half of the fit exact from the first
step, on one seed folder.

- ``--path-gain G``: the shadow odometry reads the positions against the shadow of gain G alone,
  not the posterior-weighted path (the bias estimate without the gain's transient);
- ``--compensation-gain G``: commands are scaled as for gain G (the compensation without it);
- ``--probe N:SPEED:TURN``: for the first N steps the robot is sent (SPEED sign(a0), TURN sign(a1))
  of the policy's action a instead of the compensated action: a manoeuvre that shows the gain early;
- ``--exact-heading``: the path heading reader returns the robot's true heading bias from the
  first step (the heading read without its transient);
- ``--trace``: per step, the fitted gain (mean and quartiles over the robots), the mean |sent
  command| per axis and the mean |heading|.

    python benchmarks/drive_fit_trace.py configs/husky_grid.yaml DIR/seed_1 diff_weak --tasks 2 --episodes 200
        [--path-gain 0.7] [--compensation-gain 0.7] [--probe 2:0:1] [--exact-heading] [--trace]
    python benchmarks/drive_fit_trace.py configs/mixed_extended.yaml DIR/seed_0 dn_g14
        --derive 'dn_g14=diff_new:actuator.gain=1.4' --compensation-gain 1.4

The config's descriptor settings apply (its identification.descriptor section; they need the drive
fit, and ``--path-gain`` the shadow odometry), with ``--set`` on top. Each episode draws the noise
stream online identification's first episode draws (benchmarks/descriptor_anchor.py's).
"""

from __future__ import annotations

import argparse

import numpy as np

from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, load_estimator
from bullet_transfer.adapt.descriptor_helpers import descriptor_helpers
from bullet_transfer.adapt.online import DescriptorIdentifier, run_online
from bullet_transfer.cli import parse_overrides
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import task_latent
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from derived_robots import add_derive_argument, with_derived


def exact_halves(helpers: dict, path_gain: float | None, compensation_gain: float | None,
                 probe: tuple[int, float, float] | None, trace: list | None) -> None:
    """Replace, on these helpers' instances only, the parts of the fit the options make exact."""
    fit, odometry = helpers["drive_fit"], helpers.get("odometry")
    n = len(fit.slots)
    if path_gain is not None:
        if getattr(odometry, "drive_fit", None) is not fit:
            raise SystemExit("--path-gain needs identification.descriptor.odometry: shadow")
        k = int(np.argmin(np.abs(fit.gains - path_gain)))
        if not np.isclose(fit.gains[k], path_gain):
            raise SystemExit(f"--path-gain {path_gain}: not one of the candidate gains {fit.gains.tolist()}")
        odometry._weights = lambda: np.eye(fit.K)[np.full(n, k)]
    if compensation_gain is not None:
        fit.compensation = lambda: fit.compensation_for(np.full(n, compensation_gain))
    if probe is not None:
        steps, speed, turn = probe
        compensate = fit.compensate

        def probing(action):
            sent = compensate(action)
            if fit.count < steps:  # the steps of this episode so far
                a = np.sign(np.asarray(action, dtype=float)[fit.slots])
                sent = np.array(sent)
                sent[fit.slots] = a * np.array([speed, turn])
            return sent
        fit.compensate = probing
    if trace is not None:
        step = fit.step

        def traced(sent, batch):
            step(sent, batch)
            g, a = fit.gain(), np.abs(np.asarray(sent, dtype=float)[fit.slots])
            trace.append((g.mean(), *np.percentile(g, [25, 75]), *a.mean(0),
                          np.abs(batch.true_pose[fit.slots, 2]).mean()))
        fit.step = traced


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("robot", help="a differential profile of the config (or one --derive adds)")
    ap.add_argument("--tasks", default=None, help="comma-separated task indices (default: every pretrained task)")
    ap.add_argument("--episodes", type=int, default=200)
    add_derive_argument(ap)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    ap.add_argument("--path-gain", type=float)
    ap.add_argument("--compensation-gain", type=float)
    ap.add_argument("--probe", metavar="N:SPEED:TURN")
    ap.add_argument("--exact-heading", action="store_true")
    ap.add_argument("--trace", action="store_true")
    args = ap.parse_args()
    cfg = with_overrides(with_derived(load_config(args.config), args.derive), parse_overrides(args.set))
    if not cfg.identification.descriptor.drive.gains:
        raise SystemExit(f"{args.config}: the descriptor has no drive fit (identification.descriptor.drive.gains)")
    folder = SeedFolder(args.seed_dir)
    model, _, seed = load_seed(folder)
    estimator, _ = load_estimator(folder.estimator)
    pretrained, n, ec = list(cfg.pretrain_profiles), args.episodes, cfg.estimator
    robot = cfg.profile(args.robot)
    if robot.drive != "differential":
        raise SystemExit(f"{args.robot}: a {robot.drive} robot; the drive fit is of differential robots only")
    probe = None if args.probe is None else (int(args.probe.split(":")[0]), *map(float, args.probe.split(":")[1:]))
    tasks = [int(t) for t in args.tasks.split(",")] if args.tasks else list(cfg.pretrain.tasks)
    row = []
    for task in tasks:
        trace = [] if args.trace else None
        batch = NavBatch(cfg, [robot] * n, rng=np.random.default_rng(seeds.online_rollouts(seed)))
        try:
            with descriptor_helpers(batch, cfg, DescriptorIdentifier().modes(cfg)) as helpers:
                exact_halves(helpers, args.path_gain, args.compensation_gain, probe, trace)
                if args.exact_heading:
                    if helpers.get("path_heading") is None:
                        raise SystemExit("--exact-heading: the config's descriptor reads no path heading")
                    helpers["path_heading"].bias = lambda: np.full(n, robot.sensor.heading_bias)
                ro = run_online(model, batch, np.full(n, task), task_latent(model, cfg, task, n), estimator,
                                BiasToLatent(model, pretrained), centroid_prior(pretrained, [robot.drive] * n,
                                                                                ec.prior_std_scale),
                                ec.diff_accel_limit, **helpers)
        finally:
            batch.close()
        row.append(float(ro.success.mean()))
        for t, values in enumerate(trace or []):
            print(f"  task {task} step {t + 1:2d}: gain {values[0]:.3f} [{values[1]:.3f}, {values[2]:.3f}], "
                  f"|speed| {values[3]:.3f}, |turn| {values[4]:.3f}, |heading| {values[5]:.3f}")
    print(f"seed {seed} {args.robot} path gain {args.path_gain} compensation gain {args.compensation_gain} "
          f"probe {args.probe} exact heading {args.exact_heading}: first episode " + " / ".join(f"{v:.3f}" for v in row) + f" ({n} robots)", flush=True)


if __name__ == "__main__":
    main()
