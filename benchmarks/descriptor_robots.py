"""Online identification on a config's new robots, today's ``online`` against ``descriptor``,
side by side: success per task in the first episode (40 env steps on the paper grids, nothing
trained, no reward) and carried over into a second, per seed, pooled with Wilson 95 % CIs, and
the acceptance of the issue on online identification for every robot (first episode >= 0.95
pooled on every task and >= 0.9 in every seed-task cell; carried over >= 0.97 pooled).

The seed folders must be pretrained on the config's grid (a run or bench folder of it, e.g.
``bench standard``'s grids/paper/separate/seed_S for configs/paper.yaml and beyond_range.yaml,
which pretrain the same grid); the check is that the pretrained profiles match.

    python benchmarks/descriptor_robots.py configs/beyond_range.yaml DIR/seed_0 DIR/seed_1 DIR/seed_2 --episodes 500
        [--set identification.descriptor.heading_z=2]   (the CLI's --set, applied to the config)
        [--variant identification.descriptor.heading=path]  (one more descriptor column, with that
                                                             override, or several joined by ';';
                                                             repeatable)
        [--no-online] [--no-descriptor]                      (leave the online or plain descriptor column out)
        [--derive 'dn_g14=diff_new:actuator.gain=1.4' --robots dn_g14]  (a robot no config names)

Seeds run as separate invocations (one per core) are pooled from their printed lines:

    python benchmarks/descriptor_robots.py --pool LOG [LOG ...] [--episodes 500]

A finished run whose config lists the episode-measured identifiers (``identification.methods``,
e.g. ``[online, descriptor]``) gives the same table from its identification files, every new
robot and seed, nothing re-run:

    python benchmarks/descriptor_robots.py --run RUN_DIR
"""

from __future__ import annotations

import argparse
import re

import numpy as np

from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, OnlineIdentifier, evaluate_online
from bullet_transfer.core.stats import wilson_interval
from bullet_transfer.cli import parse_overrides
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.validate import Expect, read_identification
from derived_robots import add_derive_argument, with_derived


# Searched, not matched: PyBullet's C code prints URDF warnings without a newline before a line.
LINE = re.compile(r"seed (\d+) (\S+)\s+(.*?)\s+first \[(.*?)\] carried \[(.*?)\]\s*$")


def add_counts(counts: dict, name: str, method: str, first: np.ndarray, carried: np.ndarray) -> None:
    """One seed's successes per task, first and carried-over episode, into counts[robot][method]."""
    slot = counts.setdefault(name, {}).setdefault(method, ([], []))
    slot[0].append(first)
    slot[1].append(carried)


def pooled_from_logs(paths: list[str], episodes: int) -> tuple[list, dict, dict]:
    """(robots, methods, counts) from the per-seed lines of earlier invocations' output: each
    fraction times ``episodes`` is its count (exact: the lines print 3 decimals of k / 500)."""
    names: dict = {}
    methods: dict = {}
    counts: dict = {}
    seen: set = set()
    for path in paths:
        for line in open(path, encoding="utf-8"):
            m = LINE.search(line)
            if not m:
                continue
            seed, name, method, first, carried = m.groups()
            if (seed, name, method) in seen:  # logs of two pretrainings with the same seed number
                raise SystemExit(f"{path}: seed {seed}, {name}, {method} is in the logs twice")
            seen.add((seed, name, method))
            names[name], methods[method] = None, None
            add_counts(counts, name, method, *(np.rint(np.array(text.split(), dtype=float) * episodes).astype(int)
                                               for text in (first, carried)))
    return list(names), methods, counts


def counts_from_run(path: str) -> tuple[list, dict, dict, int]:
    """(robots, methods, counts, episodes per seed) from a run folder's identification files: the
    first and carried-over successes of every identifier that measured its own episodes."""
    names: dict = {}
    methods: dict = {}
    counts: dict = {}
    episodes: set = set()
    for folder in seed_folders(path):
        _, cfg, seed = load_seed(folder)
        for name in cfg.new_hardware:
            doc = read_identification(folder, name, Expect(cfg, seed))
            for m in cfg.identification.methods:
                own = doc.get(m)
                if not (isinstance(own, dict) and "first_successes" in own):
                    continue  # scored at its estimate, not in its own episodes
                names[name], methods[m] = None, None
                add_counts(counts, name, m, np.array(own["first_successes"]), np.array(own["carried_successes"]))
                episodes.add(int(own["episodes"]))
    if len(episodes) != 1:
        raise SystemExit(f"{path}: {'no identification files' if not episodes else 'seeds scored different episode counts'}")
    return list(names), methods, counts, episodes.pop()


def print_table(names, methods, counts: dict, n: int) -> None:
    """The pooled table with the acceptance (first >= 0.95 pooled and >= 0.9 per seed-task cell,
    carried over >= 0.97 pooled), rows for the (robot, method) pairs measured."""
    print("\n| robot | method | first episode, tasks 0-3 (pooled) | worst seed-task cell | carried over (pooled) | accepted |")
    print("|---|---|---|---:|---|---|")
    for name in names:
        for m in methods:
            if m not in counts.get(name, {}):
                continue
            first, carried = np.array(counts[name][m][0]), np.array(counts[name][m][1])
            seeds = len(first)
            pooled = first.sum(0) / (seeds * n)
            cis = [wilson_interval(int(k), seeds * n) for k in first.sum(0)]
            worst = float((first / n).min())
            carried_pooled = carried.sum(0) / (seeds * n)
            ok = bool(pooled.min() >= 0.95 and worst >= 0.9 and carried_pooled.min() >= 0.97)
            cells = " / ".join(f"{p:.3f} [{lo:.2f}, {hi:.2f}]" for p, (lo, hi) in zip(pooled, cis))
            print(f"| {name} | {m} ({seeds} seeds) | {cells} | {worst:.3f} | "
                  f"{' / '.join(f'{p:.3f}' for p in carried_pooled)} | {'yes' if ok else 'no'} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?")
    ap.add_argument("seed_dirs", nargs="*")
    ap.add_argument("--pool", nargs="+", metavar="LOG", help="pool the per-seed lines of these outputs instead")
    ap.add_argument("--run", metavar="RUN_DIR", help="the table of a finished run's identification files instead")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--robots", default="", help="comma-separated names (default: every new robot)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE",
                    help="one more descriptor column with these overrides ('K=V;K2=V2'), on the same robots")
    add_derive_argument(ap)
    ap.add_argument("--no-online", action="store_true", help="leave the online column out")
    ap.add_argument("--no-descriptor", action="store_true", help="leave the plain descriptor column out (variants only)")
    args = ap.parse_args(argv)
    if args.pool:
        print_table(*pooled_from_logs(args.pool, args.episodes), args.episodes)
        return
    if args.run:
        print_table(*counts_from_run(args.run))
        return
    if not args.config or not args.seed_dirs:
        ap.error("a config and at least one seed folder (or --pool LOG ...)")
    cfg = with_overrides(with_derived(load_config(args.config), args.derive), parse_overrides(args.set))
    pretrained = [p.name for p in cfg.pretrain_profiles]
    names = args.robots.split(",") if args.robots else [p.name for p in cfg.hardware if p.name not in pretrained]
    # label -> (identifier, the config it reads its settings from); the robots and seeds are the same
    methods = {} if args.no_online else {"online": (OnlineIdentifier(), cfg)}
    if not args.no_descriptor:
        methods["descriptor"] = (DescriptorIdentifier(), cfg)
    for v in args.variant:
        methods[f"descriptor, {v}"] = (DescriptorIdentifier(), with_overrides(cfg, parse_overrides(v.split(";"))))
    # counts[robot][method] = (first (seeds, tasks), carried (seeds, tasks))
    counts: dict = {}
    for d in args.seed_dirs:
        folder = SeedFolder(d)
        model, grid_cfg, seed = load_seed(folder)
        if [p.name for p in grid_cfg.pretrain_profiles] != pretrained or \
                [p.sensor for p in grid_cfg.pretrain_profiles] != [p.sensor for p in cfg.pretrain_profiles]:
            raise SystemExit(f"{d}: not pretrained on {args.config}'s grid")
        estimator, _ = load_estimator(folder.estimator)
        for name in names:
            for m, (ident, method_cfg) in methods.items():
                res = evaluate_online(model, method_cfg, estimator, cfg.profile(name), args.episodes, seed,
                                      **ident.modes(method_cfg))
                add_counts(counts, name, m, res.first.sum(1), res.carried.sum(1))
                print(f"seed {seed} {name:14s} {m:10s} first {np.round(res.first.mean(1), 3)} "
                      f"carried {np.round(res.carried.mean(1), 3)}", flush=True)
    print_table(names, methods, counts, args.episodes)


if __name__ == "__main__":
    main()
