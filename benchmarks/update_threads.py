"""Pretraining iterations with the update's parts in threads and in one thread, in alternation.

    python benchmarks/update_threads.py [--config paper] [--rounds 3] [--iterations 10]

For ``Trainer.update_threads`` False and True in turn (A B A B), builds the config's Trainer with
one physics worker and the evaluation worker (the CLI's default on 2 cores), runs 3 warm-up
iterations, then times ``--iterations`` more. Prints the seconds per iteration, the update's and
the rollout's, the process's CPU seconds per iteration (threads included; the physics worker's
not), and whether the weights and optimizer moments equal the first variant's, bit for bit.
"""

from __future__ import annotations

import hashlib
import platform

import torch

from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.ppo import Trainer
from trainer_timing import cli_workers, iteration_arguments, mean, timed_iterations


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
        wall, cpu, rows = timed_iterations(trainer, iterations)
        return wall, mean(rows, "update_seconds"), mean(rows, "sim_seconds"), cpu, state_digest(trainer)
    finally:
        trainer.close()


def main() -> None:
    args = iteration_arguments(__doc__, rounds=3, iterations=10)
    cfg = load_config(args.config)
    print(f"machine: {platform.machine()}, config {args.config}, {args.iterations} timed iterations")
    print("| round | update threads | iteration s | update s | rollout s | CPU s here | same state |")
    print("|---:|---|---:|---:|---:|---:|---|")
    first = None
    with cli_workers():
        for r in range(args.rounds):
            for threads in (False, True):
                wall, update, rollout, cpu, digest = measure(cfg, threads, args.iterations)
                first = first or digest
                print(f"| {r} | {'yes' if threads else 'no'} | {wall:.3f} | {update:.3f} | {rollout:.3f} | {cpu:.3f} | "
                      f"{'yes' if digest == first else 'NO'} |", flush=True)


if __name__ == "__main__":
    main()
