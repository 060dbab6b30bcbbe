"""Paper-config pretraining benchmark: env steps, wall time, and where the time goes.

    python benchmarks/pretrain.py [--seeds 0-2] [--config paper]

For each seed it pretrains until every cell reaches the target (or the 3M env-step budget),
evaluates the final policy on 500 episodes per cell, and prints env steps, wall time, the
share of time in simulation (PyBullet stepping + policy inference in the rollout) vs in the
update (PPO, embeddings, inference network, evaluations), the worst cell on 500 episodes, and
whether the embeddings separate (distance between means > sum of their stds, every pair).
"""

from __future__ import annotations

import argparse
import csv
import platform
import tempfile
import time
from pathlib import Path


from bullet_transfer.analysis.aggregate import separation_margins
from bullet_transfer.config import load_config
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.checkpoint import load_model
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.run.runner import parse_seeds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args()
    cfg = load_config(args.config)
    print(f"machine: {platform.processor() or platform.machine()}, torch threads {cfg.learner.torch_threads}")
    print("| seed | env steps | wall s | sim share | update share | worst cell (500 ep) | "
          "task sep. margin | sensor sep. margin |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for seed in parse_seeds(args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            last = pretrain_run(cfg, Path(tmp), seed, progress=False)
            wall = time.perf_counter() - t0
            rows = list(csv.DictReader(open(Path(tmp) / "metrics.csv")))
            sim = sum(float(r["sim_seconds"]) for r in rows)
            model, _ = load_model(Path(tmp) / "checkpoint.pt")
        res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), list(cfg.pretrain_profiles),
                             cell_latents(model, len(cfg.pretrain.tasks)), args.episodes, seed=10_000 + seed)
        margins = separation_margins(model)
        t_sep, h_sep = margins["task"], margins["hw"]
        print(f"| {seed} | {last['env_steps']:,} | {wall:.1f} | {sim / wall:.0%} | {1 - sim / wall:.0%} | "
              f"{res.success_rate.min():.3f} | {t_sep:.2f} | {h_sep:.2f} |", flush=True)


if __name__ == "__main__":
    main()
