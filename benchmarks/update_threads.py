"""Pretraining iterations with the update's parts in threads and in one thread, in alternation.

    python benchmarks/update_threads.py [--config paper] [--rounds 3] [--iterations 10]

For ``Trainer.update_threads`` False and True in turn (A B A B), builds the config's Trainer with
one physics worker and the evaluation worker (the CLI's default on 2 cores), runs 3 warm-up
iterations, then times ``--iterations`` more. Prints the seconds per iteration, the update's and
the rollout's, the process's CPU seconds per iteration (threads included; the physics worker's
not), and whether the weights and optimizer moments equal the first variant's, bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import platform
import time

import torch

from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.sim import parallel


def state_digest(trainer: Trainer) -> str:
    h = hashlib.sha256()
    for p in trainer.model.state_dict().values():
        h.update(p.numpy().tobytes())
    for opt in (trainer.opt, trainer.emb_opt, trainer.q_opt):
        for state in opt.state_dict()["state"].values():
            for t in state.values():
                h.update(torch.as_tensor(t).numpy().tobytes())
    return h.hexdigest()[:16]


def measure(cfg, threads: bool, iterations: int) -> tuple[float, float, float, float, str]:
    trainer = Trainer(cfg, 0, seed_everything(0, 1))
    trainer.update_threads = threads
    try:
        for _ in range(3):
            trainer.iterate()
        t0, c0 = time.perf_counter(), time.process_time()
        rows = [trainer.iterate() for _ in range(iterations)]
        wall, cpu = (time.perf_counter() - t0) / iterations, (time.process_time() - c0) / iterations
        mean = lambda key: sum(r[key] for r in rows) / iterations  # noqa: E731
        return wall, mean("update_seconds"), mean("sim_seconds"), cpu, state_digest(trainer)
    finally:
        trainer.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args()
    parallel.set_physics_workers(1)
    eval_workers.set_eval_workers(1)
    eval_workers.prewarm()
    cfg = load_config(args.config)
    print(f"machine: {platform.machine()}, config {args.config}, {args.iterations} timed iterations")
    print("| round | update threads | iteration s | update s | rollout s | CPU s here | same state |")
    print("|---:|---|---:|---:|---:|---:|---|")
    first = None
    for r in range(args.rounds):
        for threads in (False, True):
            wall, update, rollout, cpu, digest = measure(cfg, threads, args.iterations)
            first = first or digest
            print(f"| {r} | {'yes' if threads else 'no'} | {wall:.3f} | {update:.3f} | {rollout:.3f} | {cpu:.3f} | "
                  f"{'yes' if digest == first else 'NO'} |", flush=True)
    parallel.shutdown()
    eval_workers.shutdown()


if __name__ == "__main__":
    main()
