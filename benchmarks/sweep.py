"""Sweep benchmarks, each side by side in one run.

    python benchmarks/sweep.py speedup [--seeds 0-3]      # 1 worker vs 2 workers, paper config
    python benchmarks/sweep.py grid                        # env steps to the target: 4x4 vs 8x8

``speedup`` runs the same local sweep (pretrain, transfer, evaluate, identify, report per
seed) with 1 and with 2 workers and prints the wall times and their ratio (target >= 1.7x on
2 cores). ``grid`` pretrains the paper's 4 x 4 grid and the 8 x 8 grid (configs/grid8.yaml:
8 goals on a circle x 8 sensor biases) and prints the env steps each needed to reach the
success target (target: 8 x 8 < 4x the 4 x 4's).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.learn.pretrain import pretrain_run
from bullet_transfer.runner import parse_seeds
from bullet_transfer.sweep import run_sweep


def speedup(seeds: tuple[int, ...], episodes: int) -> None:
    # Fewer evaluation episodes than the default 500 keep the benchmark short; both sides equal.
    cfg = with_overrides(load_config("paper"), {"evaluation.episodes_per_cell": episodes})
    walls = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = run_sweep(cfg, seeds, Path(tmp) / "sweep", backend="local", workers=workers, progress=False)
            walls[workers] = time.perf_counter() - t0
            assert res.ok, res.failed
        print(f"{len(seeds)} seeds, {workers} worker(s): {walls[workers]:.1f} s", flush=True)
    print(f"speed-up 2 workers vs 1: {walls[1] / walls[2]:.2f}x (target >= 1.7x)")


def grid(seed: int) -> None:
    steps = {}
    for name in ("paper", "grid8"):
        cfg = load_config(name)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            last = pretrain_run(cfg, Path(tmp), seed, progress=False)
            wall = time.perf_counter() - t0
        steps[name] = last["env_steps"]
        print(f"{name}: {len(cfg.pretrain.tasks)}x{len(cfg.pretrain.hardware)} grid, {last['env_steps']:,} training "
              f"env steps (+{last.get('eval_env_steps', 0):,} in stopping-rule evaluations), {wall:.0f} s, "
              f"solved={last.get('solved', False)}, screen min {last.get('eval_success_min')}, "
              f"confirmed min {last.get('eval_confirmed_min', '-')} over {last.get('eval_confirmed_cells', 0)} cells",
              flush=True)
    print(f"8x8 / 4x4 env steps: {steps['grid8'] / steps['paper']:.2f}x (target < 4x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", choices=["speedup", "grid"])
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes per cell (speedup)")
    args = ap.parse_args()
    if args.which == "speedup":
        speedup(parse_seeds(args.seeds), args.episodes)
    else:
        grid(parse_seeds(args.seeds)[0])


if __name__ == "__main__":
    main()
