"""The information limit of the noise variance's R^2 after one episode: what an identifier that
knew everything but the noise could reach on descriptor_r2.py's robots.

Each robot's noise covariance is s * I with s uniform over [--noise-low, --noise-high] (as
descriptor_r2.py draws it); after the first episode it has given ``--readings`` position readings
(41 in a 40-step episode: the start and one per step), two axes each. With the bias and the path
known exactly, the residuals are the noise draws themselves, and two estimates of s are scored
over ``--robots`` robots, ``--draws`` times:

- the sample variance (about the residuals' own mean: the bias unknown), the least-squares reading
  without a prior;
- the posterior mean of s under the uniform prior over the range (the bias known): the least
  squared error any estimator can reach with this prior, so the R^2 no identifier beats on average.

    python benchmarks/noise_r2_limit.py [--readings 41] [--noise-low 0.25] [--noise-high 1.5]
"""

from __future__ import annotations

import argparse

import numpy as np


def r2(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(1.0 - ((estimate - truth) ** 2).sum() / ((truth - truth.mean()) ** 2).sum())


def limits(readings: int, low: float, high: float, robots: int, draws: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    grid = np.linspace(low, high, 400)
    k = 2 * readings
    out: dict[str, list[float]] = {"sample variance": [], "posterior mean": []}
    for _ in range(draws):
        s = rng.uniform(low, high, robots)
        x = rng.standard_normal((robots, readings, 2)) * np.sqrt(s)[:, None, None]
        out["sample variance"].append(r2(x.var(1, ddof=1).mean(1), s))
        ss = (x ** 2).sum((1, 2))
        log_lik = -0.5 * ss[:, None] / grid[None] - 0.5 * k * np.log(grid)[None]
        w = np.exp(log_lik - log_lik.max(1, keepdims=True))
        out["posterior mean"].append(r2((w @ grid) / w.sum(1), s))
    return {name: np.asarray(v) for name, v in out.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readings", type=int, default=41)
    ap.add_argument("--noise-low", type=float, default=0.25)
    ap.add_argument("--noise-high", type=float, default=1.5)
    ap.add_argument("--robots", type=int, default=256)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    got = limits(args.readings, args.noise_low, args.noise_high, args.robots, args.draws, args.seed)
    print(f"| estimate ({args.readings} readings, s uniform over [{args.noise_low}, {args.noise_high}], "
          f"{args.robots} robots) | R^2 mean | 5-95 % over {args.draws} draws |")
    print("|---|---:|---|")
    for name, v in got.items():
        print(f"| {name} | {v.mean():.3f} | {np.percentile(v, 5):.3f}-{np.percentile(v, 95):.3f} |")


if __name__ == "__main__":
    main()
