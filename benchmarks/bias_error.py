"""Where online identification's bias estimate ends after the first episode on a config's robots:
its mean error and spread against the true bias, and the episode's success, on one task.

    python benchmarks/bias_error.py configs/husky_grid.yaml DIR/seed_0 diff0,diff_slow --task 1 --episodes 300
        [--true-speed]   the command odometry dead-reckons at each episode's true drive (the
                         per-episode weakening and gain an identifier must not read): what an
                         exact odometry would leave of the error
        [--true-z]       the policy acts with the calibration map's z_e at the true bias at every
                         step (the estimate is still computed): what an exact estimate would score
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from bullet_transfer.adapt import online
from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, load_estimator
from bullet_transfer.config import load_config
from bullet_transfer.core import seeds
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import task_latent
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder


class TrueSpeedOdometry(CommandOdometry):
    """The command odometry at each episode's true command scale (NavBatch.command_scale)."""

    def __init__(self, batch: NavBatch, diff_accel_limit: float):
        super().__init__(batch, diff_accel_limit)
        self.batch = batch

    def start(self, observed_heading: np.ndarray) -> None:
        super().start(observed_heading)
        self.scale = self.batch.command_scale.copy()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("robots", help="comma-separated profile names")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--true-speed", action="store_true")
    ap.add_argument("--true-z", action="store_true")
    args = ap.parse_args(argv)
    model, cfg, seed = load_seed(args.seed_dir)
    estimator, _ = load_estimator(SeedFolder(args.seed_dir).path / "estimator.pt")
    by = {p.name: p for p in load_config(args.config).hardware}
    if args.true_speed:  # run_online builds its odometry from this module's name
        online.CommandOdometry = TrueSpeedOdometry
    to_latent = BiasToLatent(model, list(cfg.pretrain_profiles))
    n, ec = args.episodes, cfg.estimator
    for name in args.robots.split(","):
        if name not in by:
            raise SystemExit(f"bias_error.py: no profile {name!r} in {args.config}")
        p = by[name]
        truth = torch.tensor([p.sensor.bias] * n, dtype=torch.float32)
        prior = centroid_prior(list(cfg.pretrain_profiles), [p.drive] * n, ec.prior_std_scale)
        batch = NavBatch(cfg, [p] * n, rng=np.random.default_rng(seeds.online_rollouts(seed)))
        try:
            ro = online.run_online(model, batch, np.full(n, args.task), task_latent(model, cfg, args.task, n),
                                   estimator, to_latent, prior, ec.diff_accel_limit,
                                   acting_z_e=to_latent(truth, p.drive, p.body) if args.true_z else None)
        finally:
            batch.close()
        err = ro.posterior.mean.numpy() - truth.numpy()
        print(f"{name} task {args.task}: success {ro.success.mean():.3f}; bias error mean {np.round(err.mean(0), 3)}, "
              f"spread {np.round(err.std(0), 3)}; posterior std {np.round(ro.posterior.std.numpy().mean(0), 3)}", flush=True)


if __name__ == "__main__":
    main()
