"""Where a batch's PyBullet clients run: all here, the last ones in the physics worker (the old
placement), or dealt in turn (sim/parallel.place_worlds now), one pretraining iteration each.

    python benchmarks/placement.py [--config mixed] [--rounds 2]

Builds the config's Trainer for each variant in turn (A B C A B C), runs 1 warm-up and 5 timed
iterations, and prints the seconds per iteration, its rollout and update parts, the placement
and a digest of the parameters, which must be the same in every row.
"""

from __future__ import annotations

import argparse
import hashlib
import time

import numpy as np

import bullet_transfer.envs.nav_batch as nav_batch
from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.sim import parallel


def last_in_worker(n_worlds: int) -> list[int | None]:
    """The placement before the clients were dealt in turn: the last share in worker 0."""
    workers = min(parallel.physics_workers(), n_worlds - 1)
    remote = n_worlds * workers // (workers + 1) if workers > 0 else 0
    return [None] * (n_worlds - remote) + [0] * remote


VARIANTS = (("all here", parallel.place_worlds, 0), ("last in the worker", last_in_worker, 1),
            ("dealt in turn", parallel.place_worlds, 1))


def measure(cfg, placement, physics: int) -> tuple[float, float, float, list, str]:
    parallel.set_physics_workers(physics)
    nav_batch.place_worlds = placement
    trainer = Trainer(cfg, 0, seed_everything(0, 1))
    try:
        trainer.iterate()
        t0 = time.perf_counter()
        rows = [trainer.iterate() for _ in range(5)]
        per_iter = (time.perf_counter() - t0) / 5
        where = placement(len(trainer.grid.batch.worlds))
        digest = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in trainer.model.parameters())).hexdigest()
        return (per_iter, float(np.mean([r["sim_seconds"] for r in rows])),
                float(np.mean([r["update_seconds"] for r in rows])), where, digest[:12])
    finally:
        trainer.close()
        nav_batch.place_worlds = parallel.place_worlds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="mixed")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    cfg = load_config(args.config)
    print("| round | placement | iteration s | rollout s | update s | clients (None: here) | parameters |")
    print("|---:|---|---:|---:|---:|---|---|")
    try:
        for rnd in range(args.rounds):
            for label, placement, physics in VARIANTS:
                it, sim, upd, where, digest = measure(cfg, placement, physics)
                print(f"| {rnd} | {label} | {it:.3f} | {sim:.3f} | {upd:.3f} | {where} | {digest} |", flush=True)
    finally:
        parallel.set_physics_workers(0)
        parallel.shutdown()


if __name__ == "__main__":
    main()
