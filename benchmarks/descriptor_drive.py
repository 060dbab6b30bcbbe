"""The descriptor's drive fit (identification.descriptor.drive, adapt/drive_fit.py) on
differential robots whose drive gain or top speed no grid trained on, side by side:

- ``configured``: the descriptor as it ships, whose command odometry assumes the robot's
  configured drive (its true gain: a number no identifier should read);
- ``spec only``: the same odometry at the spec sheet's drive (gain 1: what an identifier knows
  without the fit, ``drive.gains: [1.0]``);
- ``drive fit``: the gains fitted from the headings (``--gains``), the odometry at the fitted gain,
  a stronger drive's commands scaled down to the pretrained drive.

First-episode success per task (40 env steps on the robot, nothing trained, no reward), pooled
over the seeds with Wilson 95 % CIs, and the worst seed-task cell. Then R^2 of the fitted gain
against the true one, acting with a wrong z_e (a random same-drive pretrained one plus noise, the
no-shortcut condition), on robots with gains uniform in [0.6, 1.8]. The seed folders must be
pretrained on the config's grid (e.g. ``bench standard``'s grids/mixed/separate/seed_S for
configs/mixed_extended.yaml).

    python benchmarks/descriptor_drive.py configs/mixed_extended.yaml DIR/seed_0 DIR/seed_1 DIR/seed_2 --episodes 100
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from bullet_transfer.adapt.drive_fit import DriveFit
from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, load_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online, run_online
from bullet_transfer.adapt.sensor_fit import pretrained_heading_std
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core.stats import wilson_interval
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder

GAINS = "0.5,0.6,0.7,0.85,1.0,1.2,1.4,1.7,2.0"
# The benchmark's actuator scenarios on the mixed grid (configs/bench/standard.yaml), the
# unchanged robot they start from, and a heading-biased one (the standing read and the fit together).
ROBOTS = {"gain_0.7": {"actuator": {"gain": 0.7}}, "gain_1.4": {"actuator": {"gain": 1.4}},
          "speed_2.0": {"actuator": {"max_speed": 2.0}}, "diff_new": {}, "diff_heading": {"sensor": {"heading_bias": 0.15}}}


def _robot(base, change: dict):
    parts = {k: dataclasses.replace(getattr(base, k), **v) for k, v in change.items()}
    return dataclasses.replace(base, **parts)


def gain_r2(model, cfg, estimator, seed: int, robots: int, gains: list[float]) -> float:
    """R^2 of the fitted gain after the first episode, acting with a wrong z_e."""
    rng = np.random.default_rng(1000 + seed)
    base = cfg.profile("diff_new")
    true = rng.uniform(0.6, 1.8, robots)
    profiles = [_robot(base, {"actuator": {"gain": float(g)}}) for g in true]
    pre = list(cfg.pretrain_profiles)
    same = [i for i, p in enumerate(pre) if p.drive == "differential"]
    hw = model.hw_embedding.mean.detach()[:len(pre)]
    acting = hw[rng.choice(same, robots)] + cfg.estimator.act_noise * torch.from_numpy(rng.standard_normal((robots, hw.shape[1]))).float()
    tasks = rng.choice(list(cfg.pretrain.tasks), robots)
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(seed))
    dc = cfg.identification.descriptor.drive
    fit = DriveFit(batch, gains, pretrained_heading_std(pre), dc.prior_std, dc.compensation_quantile)
    try:
        ro = run_online(model, batch, tasks, model.task_embedding.mean.detach()[[list(cfg.pretrain.tasks).index(int(t)) for t in tasks]],
                        estimator, BiasToLatent(model, pre), centroid_prior(pre, ["differential"] * robots, cfg.estimator.prior_std_scale),
                        cfg.estimator.diff_accel_limit, acting_z_e=acting, drive_fit=fit)
    finally:
        fit.close()
        batch.close()
    est = ro.drive_gain
    return float(1.0 - ((est - true) ** 2).sum() / ((true - true.mean()) ** 2).sum())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dirs", nargs="+")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--gains", default=GAINS, help=f"candidate gains of the fit (default {GAINS})")
    ap.add_argument("--r2-robots", type=int, default=256)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    gains = [float(g) for g in args.gains.split(",")]
    variants = {"configured": cfg, "spec only": with_overrides(cfg, {"identification.descriptor.drive.gains": [1.0]}),
                "drive fit": with_overrides(cfg, {"identification.descriptor.drive.gains": gains})}
    ident, base = DescriptorIdentifier(), cfg.profile("diff_new")
    counts = {(r, v): [] for r in ROBOTS for v in variants}
    r2 = []
    for d in args.seed_dirs:
        folder = SeedFolder(d)
        model, _, seed = load_seed(folder)
        estimator, _ = load_estimator(folder.estimator)
        for name, change in ROBOTS.items():
            for v, c in variants.items():
                res = evaluate_online(model, c, estimator, _robot(base, change), args.episodes, seed, carry=False,
                                      **ident.modes(c))
                counts[name, v].append(res.first.sum(1))
                print(f"seed {seed} {name:12s} {v:10s} first {np.round(res.first.mean(1), 3)}", flush=True)
        r2.append(gain_r2(model, cfg, estimator, seed, args.r2_robots, gains))
        print(f"seed {seed} R^2 of the fitted gain, acting with a wrong z_e: {r2[-1]:.3f}", flush=True)
    n = args.episodes
    print("\n| robot | odometry / method | first episode, tasks 0-3 (pooled) | mean | worst seed-task cell |")
    print("|---|---|---|---:|---:|")
    for (name, v), per_seed in counts.items():
        first = np.array(per_seed)
        pooled = first.sum(0) / (len(first) * n)
        cells = " / ".join(f"{p:.3f} [{lo:.2f}, {hi:.2f}]" for p, (lo, hi) in
                           zip(pooled, (wilson_interval(int(k), len(first) * n) for k in first.sum(0))))
        print(f"| {name} | {v} | {cells} | {pooled.mean():.3f} | {(first / n).min():.2f} |")
    print(f"\nR^2 of the fitted gain per seed: {' / '.join(f'{x:.3f}' for x in r2)}")


if __name__ == "__main__":
    main()
