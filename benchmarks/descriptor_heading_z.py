"""The descriptor's heading threshold on the mixed grid's robots: first-episode success per task
over the 3 seeds of a bench folder's mixed grid, 100 robots per task and seed, with
``identification.descriptor.heading_z`` (and ``stand_steps``) set as given, every other setting
the descriptor's own (benchmarks/RESULTS.md, "Identification").

    python benchmarks/descriptor_heading_z.py HEADING_Z ROBOT [--stand-steps 2] [--bench DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.pipeline.artifacts import load_seed


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("heading_z", type=float)
    ap.add_argument("robot")
    ap.add_argument("--stand-steps", type=int, default=2)
    ap.add_argument("--bench", default="/work/runs/bench_desc")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args(argv)
    cfg = with_overrides(load_config("mixed_extended"), {"identification.descriptor.heading_z": args.heading_z,
                                                         "identification.descriptor.stand_steps": args.stand_steps})
    rates = []
    for s in (0, 1, 2):
        folder = Path(args.bench) / "grids" / "mixed" / "separate" / f"seed_{s}"
        model, _, seed = load_seed(folder)
        estimator, _ = load_estimator(folder / "estimator.pt")
        res = evaluate_online(model, cfg, estimator, cfg.profile(args.robot), args.episodes, seed, carry=False,
                              **DescriptorIdentifier().modes(cfg))
        rates.append(res.first.mean(1))
    print(f"heading_z {args.heading_z} stand {args.stand_steps} {args.robot} {np.round(np.mean(rates, 0), 3)} "
          f"{float(np.mean(rates)):.3f}")


if __name__ == "__main__":
    main()
