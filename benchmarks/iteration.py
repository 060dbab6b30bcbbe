"""One pretraining iteration and one stopping-rule screen, with and without simulation workers.

    python benchmarks/iteration.py [--config paper] [--rounds 2]

Builds the config's Trainer, warms it up (one iteration, one screen), then times 4 iterations
(the rollout's share: ``sim_seconds``) and 3 screens (every cell, ``eval_episodes`` each), for
(physics workers, evaluation workers) = (0, 0), (1, 0), (1, 1) in turn, ``--rounds`` times, and
the update alone with 1 and 2 torch threads. Every variant must give the same parameters.
"""

from __future__ import annotations

import argparse
import hashlib
import time

import numpy as np
import torch

from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.sim import parallel


def measure(cfg, physics: int, evaluation: int, threads: int = 1) -> tuple[float, float, float, float, str]:
    parallel.set_physics_workers(physics)
    eval_workers.set_eval_workers(evaluation)
    eval_workers.prewarm()
    trainer = Trainer(cfg, 0, seed_everything(0, 1))
    try:
        trainer.iterate()
        trainer.evaluate(cfg.learner.eval_episodes, 1)
        torch.set_num_threads(threads)
        t0 = time.perf_counter()
        rows = [trainer.iterate() for _ in range(4)]
        per_iter = (time.perf_counter() - t0) / 4
        torch.set_num_threads(1)
        screens = []
        for k in range(3):
            t0 = time.perf_counter()
            trainer.evaluate(cfg.learner.eval_episodes, 123 + k)
            screens.append(time.perf_counter() - t0)
        digest = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in trainer.model.parameters())).hexdigest()
        return (per_iter, float(np.mean([r["sim_seconds"] for r in rows])),
                float(np.mean([r["update_seconds"] for r in rows])), float(np.mean(screens)), digest[:12])
    finally:
        trainer.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    cfg = load_config(args.config)
    print("| physics workers | evaluation worker | torch threads (update) | iteration s | rollout s | update s | screen s | parameters |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    for _ in range(args.rounds):
        for physics, evaluation, threads in ((0, 0, 1), (1, 0, 1), (1, 1, 1), (1, 1, 2)):
            it, sim, upd, screen, digest = measure(cfg, physics, evaluation, threads)
            print(f"| {physics} | {evaluation} | {threads} | {it:.3f} | {sim:.3f} | {upd:.3f} | {screen:.2f} | {digest} |",
                  flush=True)


if __name__ == "__main__":
    main()
