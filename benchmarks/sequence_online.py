"""First-episode success with the learned sequence identifier (benchmarks/sequence_identifier.py)
driving the robot, beside the ``descriptor`` identifier, on the same new robots (evaluate_online's
robots and noise stream): nothing trained on the robot, no reward, 40 env steps per episode.

    python benchmarks/sequence_online.py CONFIG RUN/seed_0 ROBOT [ROBOT ...] --model DIR [--episodes 200]
        [--derive NAME=BASE:key=val,...] [--exact bias,heading,drive] [--hybrid replace,product]
    (DIR: sequence_r2.py --save DIR, on the same seed folder; --exact: those parts given exactly;
    --hybrid: the descriptor with its drive fit's weights over the gains from the GRU's speed drive,
    replacing or multiplying its own, first episode and carried over)
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import derived_robots
from seed_grid import robots_of, seed_on_grid
from sequence_identifier import SequenceDriveFit, group_of, load, sequence_first_episode
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online
from bullet_transfer.config import load_config


def cell(x: np.ndarray) -> str:
    return f"{x.mean():.3f}"


def row(name: str, label: str, res, carried: bool) -> str:
    """A table row of evaluate_online's result: first episodes, with the carried-over ones where run."""
    tail = f" (carried {' / '.join(cell(r) for r in res.carried)})" if carried else ""
    return f"| {name} | {label} | {' / '.join(cell(r) for r in res.first)}{tail} |"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("robots", nargs="+")
    ap.add_argument("--model", required=True, help="sequence_r2.py --save DIR of this seed folder")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--no-descriptor", action="store_true")
    ap.add_argument("--trace", default="", metavar="STEPS",
                    help="comma-separated steps: print the GRU's errors after them (bias RMS, |heading|, speed drive)")
    ap.add_argument("--exact", default="", metavar="PARTS",
                    help="comma-separated parts (bias, heading, drive) the GRU is given exactly (a diagnosis)")
    ap.add_argument("--hybrid", default="", metavar="MODES",
                    help="comma-separated SequenceDriveFit modes (replace, product) run instead of the GRU alone")
    derived_robots.add_derive_argument(ap)
    args = ap.parse_args(argv)
    if set(filter(None, args.hybrid.split(","))) - {"replace", "product"}:
        sys.exit(f"--hybrid: modes are replace, product; got {args.hybrid!r}")
    exact = frozenset(filter(None, args.exact.split(",")))
    if exact - {"bias", "heading", "drive"}:
        sys.exit(f"--exact: parts are bias, heading, drive; got {args.exact!r}")
    cfg = derived_robots.with_derived(load_config(args.config), args.derive)
    model, seed, estimator = seed_on_grid(args.seed_dir, cfg, args.config)
    print(f"| robot | identifier | first episode, tasks {', '.join(map(str, cfg.pretrain.tasks))} |")
    print("|---|---|---|")
    for profile in robots_of(cfg, args.robots, args.config):
        name = profile.name
        net = load(args.model, group_of(cfg, profile), args.seed_dir)
        for mode in filter(None, args.hybrid.split(",")):
            fits: list[SequenceDriveFit] = []

            def build(batch, mode=mode):
                fits.append(SequenceDriveFit(batch, cfg, net, model.spec.position_scale, mode))
                return fits[-1]
            modes = {**DescriptorIdentifier().modes(cfg), "drive_fit": build}
            res = evaluate_online(model, cfg, estimator, profile, args.episodes, seed, carry=True, **modes)
            print(row(name, f"descriptor, GRU drive ({mode})", res, True), flush=True)
            for i, task in enumerate(cfg.pretrain.tasks):  # episodes: the warm one, then first and carried per task
                for t, own, gru in fits[0].trace[1 + 2 * i]:
                    if str(t) in args.trace.split(","):
                        print(f"  task {task} after step {t}: mean gain, heading fit {own:.3f}, GRU speed drive {gru:.3f}")
        if not args.hybrid:
            trace: list = []
            got = sequence_first_episode(model, cfg, estimator, net, profile, args.episodes, seed, exact, trace)
            label = "sequence" + (f" ({', '.join(sorted(exact))} exact)" if exact else "")
            print(f"| {name} | {label} | {' / '.join(cell(r) for r in got)} |", flush=True)
            for task, rows in zip(cfg.pretrain.tasks, trace):
                for t, bias, heading, speed in rows:
                    if str(t) in args.trace.split(","):
                        print(f"  task {task} after step {t}: bias RMS error {bias:.3f} m, |heading error| "
                              f"{heading:.3f} rad, speed drive {speed:.3f}")
        if not args.no_descriptor:  # with --hybrid carried over too, as the hybrids were
            res = evaluate_online(model, cfg, estimator, profile, args.episodes, seed, carry=bool(args.hybrid),
                                  **DescriptorIdentifier().modes(cfg))
            print(row(name, "descriptor", res, bool(args.hybrid)), flush=True)


if __name__ == "__main__":
    main()
