"""How well the ``descriptor`` identifier reads the hardware descriptor, acting with a WRONG z_e
(the no-shortcut condition): R^2 of each identified component against the true one.

Every slot is a fresh robot of the seed folder's grid with its own random descriptor: sensor
bias uniform over [--bias-low, --bias-high]^2, noise covariance s * I with s uniform over
[--noise-low, --noise-high], and (differential robots) heading bias uniform over
[-heading, heading]. The policy acts with the z_e of a random same-drive pretrained profile,
plus noise, so the action cannot reveal the robot. After the first episode (40 env steps on
the paper grids, nothing trained) it prints R^2 of the bias (the posterior mean), the heading
bias (read while standing, or along the path) and the noise variance (the running estimate's mean eigenvalue).

    python benchmarks/descriptor_r2.py RUN/seed_0 [RUN/seed_1 ...] --robots 256 [--config configs/mixed_extended.yaml]
        [--set identification.descriptor.heading=path]   (the CLI's --set, on each folder's config)

The identifier runs as the config sets it, its drive fit and shadow odometry included (each robot
here has its grid's pretrained drive, per-episode draws included, or with ``--fixed-drive GAIN``
the spec sheet at that gain and no draw, as a config's new robots; the fitted gain's R^2 is
benchmarks/descriptor_drive.py's). The descriptor's settings come from ``--config FILE`` (whose
grid must be the folders'), or from the seed folder's config.yaml where its run ran the descriptor
(only then does it keep them); a folder that has neither is refused.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from bullet_transfer.adapt.estimator import BiasToLatent, GaussianPosterior, load_estimator
from bullet_transfer.adapt.descriptor_helpers import descriptor_helpers
from bullet_transfer.adapt.online import DescriptorIdentifier, run_online
from bullet_transfer.cli import parse_overrides
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder


def r2(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(1.0 - ((estimate - truth) ** 2).sum() / max(((truth - truth.mean(0)) ** 2).sum(), 1e-12))


def robots(cfg, drive: str, n: int, rng: np.random.Generator, args, base=None) -> list:
    """``n`` robots on ``base`` (default: the grid's first ``drive`` profile), each with its own
    random descriptor over ``args``' ranges."""
    base = base if base is not None else next(p for p in cfg.pretrain_profiles if p.drive == drive)
    if args.fixed_drive is not None:  # the spec sheet at this gain, no per-episode draw (as the new robots)
        base = dataclasses.replace(base, actuator=dataclasses.replace(
            base.actuator, gain=args.fixed_drive, speed_jitter=0.0, turn_jitter=0.0))
    out = []
    for i in range(n):
        bias = tuple(rng.uniform(args.bias_low, args.bias_high, 2))
        s = rng.uniform(args.noise_low, args.noise_high)
        heading = rng.uniform(-args.heading, args.heading) if drive == "differential" else 0.0
        sensor = dataclasses.replace(base.sensor, bias=bias, covariance=((s, 0.0), (0.0, s)), heading_bias=heading)
        out.append(dataclasses.replace(base, name=f"r{i}", sensor=sensor))
    return out


def add_robot_arguments(ap: argparse.ArgumentParser) -> None:
    """:func:`robots`' ranges and the seed of its draws."""
    ap.add_argument("--bias-low", type=float, default=-0.5)
    ap.add_argument("--bias-high", type=float, default=1.5)
    ap.add_argument("--noise-low", type=float, default=0.25)
    ap.add_argument("--noise-high", type=float, default=1.5)
    ap.add_argument("--heading", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=12345)


def settings(folder: SeedFolder, cfg, args):
    """The folder's config ``cfg`` with the identification section of ``--config`` where given
    (its grid must be the folder's), else its own, which must have the descriptor's settings."""
    if args.config:
        file_cfg = load_config(args.config)
        if [p.sensor for p in file_cfg.pretrain_profiles] != [p.sensor for p in cfg.pretrain_profiles]:
            raise SystemExit(f"{folder.path}: not pretrained on {args.config}'s grid")
        cfg = dataclasses.replace(cfg, identification=file_cfg.identification)
    elif "descriptor" not in cfg.identification.names(comparisons=True):
        raise SystemExit(f"{folder.path}: its config.yaml leaves the descriptor's settings out (its run did not "
                         f"run the descriptor), so they would be the defaults; pass --config FILE, or use a run "
                         f"with --set 'identification.methods=[online, descriptor]'")
    return with_overrides(cfg, parse_overrides(args.set))


def draws(model, cfg, drive: str, args, base=None):
    """The measured robots (:func:`robots`), the WRONG z_e each acts with (a random same-drive
    pretrained mean plus noise), their tasks and the generator their episodes go on drawing from."""
    rng = np.random.default_rng(args.seed)
    bots = robots(cfg, drive, args.robots, rng, args, base)
    same = [i for i, p in enumerate(cfg.pretrain_profiles) if p.drive == drive]
    hw_means = model.hw_embedding.mean.detach()
    noise = torch.randn(args.robots, hw_means.shape[1], generator=torch.Generator().manual_seed(args.seed))
    acting = hw_means[rng.choice(same, args.robots)] + 0.5 * noise
    tasks = np.asarray(cfg.pretrain.tasks)[rng.integers(0, len(cfg.pretrain.tasks), args.robots)]
    return bots, acting, tasks, rng


def measure(folder: SeedFolder, model, cfg, drive: str, args) -> dict[str, float]:
    estimator, _ = load_estimator(folder.estimator)
    profiles = list(cfg.pretrain_profiles)
    bots, acting, tasks, rng = draws(model, cfg, drive, args)
    grid_tasks = [list(cfg.pretrain.tasks).index(int(t)) for t in tasks]
    flat = GaussianPosterior.from_moments(torch.zeros(args.robots, 2), torch.full((args.robots, 2), 1e3))
    batch = NavBatch(cfg, bots, rng=rng)
    try:
        # the identifier's helpers as evaluate_online builds them (drive fit, shadow odometry, path heading)
        with descriptor_helpers(batch, cfg, DescriptorIdentifier().modes(cfg)) as modes:
            ro = run_online(model, batch, tasks, model.task_embedding.mean.detach()[grid_tasks], estimator,
                            BiasToLatent(model, profiles), flat, cfg.estimator.diff_accel_limit, acting_z_e=acting,
                            **modes)
    finally:
        batch.close()
    true_bias = np.array([p.sensor.bias for p in bots])
    true_noise = np.array([p.sensor.covariance[0][0] for p in bots])
    out = {"bias": r2(ro.posterior.mean.numpy(), true_bias),
           "noise variance": r2(np.linalg.eigvalsh(ro.noise_covariance).mean(1), true_noise)}
    if drive == "differential":
        out["heading bias"] = r2(ro.heading_bias, np.array([p.sensor.heading_bias for p in bots]))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seed_dirs", nargs="+")
    ap.add_argument("--robots", type=int, default=256)
    add_robot_arguments(ap)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    ap.add_argument("--config", help="take the identification settings from this config file (its grid the folders')")
    ap.add_argument("--fixed-drive", type=float, metavar="GAIN",
                    help="every robot at this drive gain with no per-episode draw (default: the pretrained robot's drive)")
    args = ap.parse_args(argv)
    print("| seed folder | drive | R^2 bias | R^2 heading bias | R^2 noise variance |")
    print("|---|---|---:|---:|---:|")
    for d in args.seed_dirs:
        folder = SeedFolder(d)
        model, folder_cfg, _ = load_seed(folder)
        cfg = settings(folder, folder_cfg, args)
        for drive in dict.fromkeys(p.drive for p in cfg.pretrain_profiles):
            got = measure(folder, model, cfg, drive, args)
            print(f"| {d} | {drive} | {got['bias']:.3f} | {got.get('heading bias', float('nan')):.3f} | "
                  f"{got['noise variance']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
