"""Online identification over a grid of sensor biases (issue 16: inside the pretrained range the
mean first-episode success must be >= 0.93).

For every bias of a grid (default: 5 x 5 over [0, 1]^2) and every task, ``--episodes`` fresh
robots each run ONE episode starting from the same-drive centroid, updating z_e at every step
from the seed folder's trained estimator (no gradient step, no reward). Prints success per
point and the means, per seed folder.

    python benchmarks/online_identification.py RUN/seed_0 RUN/seed_1 --episodes 500
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.adapt.online import evaluate_online
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seed_dirs", nargs="+")
    ap.add_argument("--low", type=float, default=0.0)
    ap.add_argument("--high", type=float, default=1.0)
    ap.add_argument("--points", type=int, default=5, help="per axis")
    ap.add_argument("--episodes", type=int, default=500, help="fresh robots per task and point")
    args = ap.parse_args(argv)
    axis = np.linspace(args.low, args.high, args.points)
    for path in args.seed_dirs:
        folder = SeedFolder(path)
        model, cfg, seed = load_seed(folder)
        est, _ = load_estimator(folder.estimator)
        base = cfg.profile(cfg.transfer.hardware)
        t0, rows = time.perf_counter(), []
        for by in axis:
            for bx in axis:
                prof = dataclasses.replace(base, name=f"mu=({bx:g},{by:g})",
                                           sensor=dataclasses.replace(base.sensor, bias=(float(bx), float(by))))
                res = evaluate_online(model, cfg, est, prof, args.episodes, seed, carry=False)
                rows.append(((bx, by), res.first.mean(1)))
        per_task = np.array([r for _, r in rows])
        print(f"{path} (seed {seed}): {len(rows)} points x {per_task.shape[1]} tasks x {args.episodes} episodes, "
              f"{time.perf_counter() - t0:.0f} s")
        print(f"  mean first-episode success {per_task.mean():.4f}; per task {np.round(per_task.mean(0), 4).tolist()}; "
              f"worst point mean {per_task.mean(1).min():.4f}; worst point-task {per_task.min():.4f}")
        weak = {f"({b[0]:g},{b[1]:g})": np.round(r, 3).tolist() for b, r in rows if r.min() < 0.95}
        print(f"  points with a task below 0.95: {weak or 'none'}")


if __name__ == "__main__":
    main()
