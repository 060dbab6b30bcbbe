"""What z_e the descriptor acts with (``identification.descriptor.anchor``), side by side on one
task of one seed folder: the map's z_e at the bias estimate's in-range point (``hull``) against a
pretrained profile's own z_e (``profile``, re-anchored when another profile is nearer by more than
the margin), first-episode success (nothing trained, no reward). ``--prior oracle`` starts every
robot at its true bias with a negligible std: what the anchor costs or gains with no estimation
transient at all.

    python benchmarks/descriptor_anchor.py configs/mixed_extended.yaml DIR/seed_1 --task 0 --episodes 200
        --robots diff_new,diff1 --anchor hull --anchor profile:0.1 --anchor profile:10 [--prior centroid --prior oracle]

The config's descriptor settings apply (its identification.descriptor section), with ``--set`` on top.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from seed_grid import seed_on_grid
from bullet_transfer.adapt.estimator import BiasToLatent, GaussianPosterior, centroid_prior
from bullet_transfer.adapt.descriptor_helpers import descriptor_helpers
from bullet_transfer.adapt.online import DescriptorIdentifier, run_online
from bullet_transfer.cli import parse_overrides
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core import seeds
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import task_latent


def anchor_modes(spec: str) -> dict:
    """``hull`` or ``profile:MARGIN`` -> run_online's anchor keywords."""
    anchor, _, margin = spec.partition(":")
    if anchor not in ("hull", "profile"):
        raise SystemExit(f"--anchor {spec}: hull or profile:MARGIN")
    return {"anchor": anchor, "anchor_margin": float(margin or 0.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--robots", required=True, help="comma-separated profile names (pretrained ones too)")
    ap.add_argument("--anchor", action="append", default=[], help="hull or profile:MARGIN (repeatable)")
    ap.add_argument("--prior", action="append", choices=("centroid", "oracle"), default=[])
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    args = ap.parse_args()
    cfg = with_overrides(load_config(args.config), parse_overrides(args.set))
    model, seed, estimator = seed_on_grid(args.seed_dir, cfg, args.config)
    pretrained, n, ec = list(cfg.pretrain_profiles), args.episodes, cfg.estimator
    to_latent = BiasToLatent(model, pretrained)
    for name in args.robots.split(","):
        robot = cfg.profile(name)
        for spec in args.anchor or ["hull"]:
            for prior_kind in args.prior or ["centroid"]:
                if prior_kind == "centroid":
                    prior = centroid_prior(pretrained, [robot.drive] * n, ec.prior_std_scale)
                else:
                    prior = GaussianPosterior.from_moments(torch.tensor(robot.sensor.bias).float().repeat(n, 1),
                                                           torch.full((n, 2), 1e-4))
                modes = {**DescriptorIdentifier().modes(cfg), **anchor_modes(spec)}
                batch = NavBatch(cfg, [robot] * n, rng=np.random.default_rng(seeds.online_rollouts(seed)))
                try:
                    with descriptor_helpers(batch, cfg, modes) as helpers:
                        ro = run_online(model, batch, np.full(n, args.task), task_latent(model, cfg, args.task, n),
                                        estimator, to_latent, prior, ec.diff_accel_limit, **helpers)
                finally:
                    batch.close()
                print(f"seed {seed} {name:16s} anchor {spec:12s} prior {prior_kind:8s} task {args.task} "
                      f"first episode {ro.success.mean():.3f} ({n} robots)", flush=True)


if __name__ == "__main__":
    main()
