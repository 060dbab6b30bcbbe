"""Pretraining iterations with and without policy lag, in alternation, on the CLI's workers.

    python benchmarks/policy_lag.py [--config paper] [--rounds 2] [--iterations 8]

For ``learner.policy_lag`` 0 and 1 in turn (A B A B), builds the config's Trainer with one
physics worker and the evaluation worker (the CLI's default on 2 cores), runs 3 warm-up
iterations (the helper builds its batch on the first lagged one), then times ``--iterations``
more. Prints the seconds per iteration, the update's, the rollout's (measured where it ran: the
helper with lag) and how long each lagged iteration waited for its rollout.
"""

from __future__ import annotations

import time

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.ppo import Trainer
from trainer_timing import cli_workers, iteration_arguments, mean, timed_iterations


def measure(cfg, iterations: int) -> tuple[float, float, float, float]:
    trainer = Trainer(cfg, 0, seed_everything(0, 1))
    waits: list[float] = []
    if trainer.lag is not None:
        take = trainer.lag.take

        def timed_take(model):
            t0 = time.perf_counter()
            try:
                return take(model)
            finally:
                waits.append(time.perf_counter() - t0)

        trainer.lag.take = timed_take
    try:
        per_iter, _, rows = timed_iterations(trainer, iterations, timing_starts=waits.clear)
        return per_iter, mean(rows, "update_seconds"), mean(rows, "sim_seconds"), sum(waits) / iterations if waits else 0.0
    finally:
        trainer.close()


def main() -> None:
    args = iteration_arguments(__doc__, rounds=2, iterations=8)
    print("| round | policy_lag | iteration s | update s | rollout s | waited for the rollout s |")
    print("|---:|---:|---:|---:|---:|---:|")
    with cli_workers():
        for rnd in range(args.rounds):
            for lag in (0, 1):
                cfg = with_overrides(load_config(args.config), {"learner.policy_lag": lag})
                it, upd, ro, wait = measure(cfg, args.iterations)
                print(f"| {rnd} | {lag} | {it:.3f} | {upd:.3f} | {ro:.3f} | {wait:.3f} |", flush=True)


if __name__ == "__main__":
    main()
