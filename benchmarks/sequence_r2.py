"""R^2 of the learned sequence identifier (benchmarks/sequence_identifier.py) beside the
``descriptor`` identifier's, acting with a WRONG z_e (the no-shortcut condition), after each step
of the first episode, on the same robots: benchmarks/descriptor_r2.py's (its sampler and seed:
bias, noise and heading drawn over its ranges, the drive the grid's, or ``--fixed-drive GAIN``).
Each identifier runs its own rollout (the descriptor's through its helpers) on the same robots,
tasks and acting z_e. ``--save DIR`` keeps each (drive, body) group's model as DIR/GROUP.pt for
benchmarks/sequence_online.py.

    python benchmarks/sequence_r2.py RUN/seed_0 --config configs/husky_grid.yaml
        [--train-robots 8192] [--robots 256] [--fixed-drive 1.0] [--save DIR | --load DIR] [--no-descriptor]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import descriptor_r2
from sequence_identifier import COMPONENTS, add_training_arguments, fit, groups, load, rollout, save
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder


def r2_rows(pred: np.ndarray, truth: np.ndarray, varies: list[int]) -> dict[str, float]:
    return {COMPONENTS[k]: descriptor_r2.r2(pred[:, k], truth[:, k]) for k in varies}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seed_dir")
    ap.add_argument("--config", required=True, help="the descriptor's settings (its grid the folder's)")
    add_training_arguments(ap)
    ap.add_argument("--fixed-drive", type=float, metavar="GAIN")
    ap.add_argument("--steps", default="5,10,20,40", help="report R^2 after these steps")
    ap.add_argument("--groups", help="comma-separated (drive, body) groups by first profile name (default: all)")
    ap.add_argument("--load", metavar="DIR", help="read each group's model from DIR/GROUP.pt instead of training it")
    ap.add_argument("--save", metavar="DIR", help="write each drive's trained model to DIR/DRIVE.pt")
    ap.add_argument("--no-descriptor", action="store_true", help="skip the descriptor's R^2")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    folder = SeedFolder(args.seed_dir)
    model, folder_cfg, _ = load_seed(folder)
    cfg = descriptor_r2.settings(folder, folder_cfg, args)
    steps = [int(s) for s in args.steps.split(",")]
    for group, bases in groups(cfg).items():
        if args.groups and group not in args.groups.split(","):
            continue
        t0 = time.time()
        drive = bases[0].drive
        if args.load:
            net, n_train, loss, t_data = load(args.load, group, args.seed_dir), 0, float("nan"), 0.0
        else:
            net, n_train, loss, t_data = fit(model, cfg, bases, args)
        if args.save:
            save(net, args.save, group, args.seed_dir)
        # the test robots: descriptor_r2's, with its acting z_e and tasks drawn in its order
        first_of_drive = next(p for p in cfg.pretrain_profiles if p.drive == drive) is bases[0]
        bots, acting, tasks, trng = descriptor_r2.draws(model, cfg, drive, args, bases[0])
        f, truth = rollout(model, cfg, bots, acting, tasks, trng, deterministic=True)
        pred, pred_std, _ = net.predict(f)
        pred, pred_std = pred.numpy(), pred_std.numpy()
        varies = [k for k in range(len(COMPONENTS)) if truth[:, k].std() > 1e-9]
        print(f"\n{args.seed_dir} {group} ({drive}): {n_train} training robots ({t_data:.0f} s), "
              f"{args.iters} iterations ({time.time() - t0 - t_data:.0f} s, last NLL {loss:.3f})")
        print("| after step | " + " | ".join(COMPONENTS[k] for k in varies) + " |")
        print("|---:|" + "---:|" * len(varies))
        for t in steps:
            got = r2_rows(pred[t], truth, varies)
            print(f"| {t} | " + " | ".join(f"{got[COMPONENTS[k]]:.3f}" for k in varies) + " |")
        bias2 = descriptor_r2.r2(pred[-1, :, :2], truth[:, :2])
        # the variance: exp of the log's mean (the median), or the log-normal's mean (the least-squares estimate)
        variance = np.exp(truth[:, 3])
        median = descriptor_r2.r2(np.exp(pred[-1, :, 3]), variance)
        mean = descriptor_r2.r2(np.exp(pred[-1, :, 3] + 0.5 * pred_std[-1, :, 3] ** 2), variance)
        print(f"sequence model, last step: bias (2-D) {bias2:.3f}, noise variance {median:.3f} "
              f"(as the log-normal's mean {mean:.3f})", flush=True)
        if not args.no_descriptor and first_of_drive:  # descriptor_r2 measures the drive's first profile's body
            got = descriptor_r2.measure(folder, model, cfg, drive, args)
            print("descriptor, last step: " + ", ".join(f"{k} {v:.3f}" for k, v in got.items()), flush=True)


if __name__ == "__main__":
    main()
