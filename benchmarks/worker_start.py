"""How long a worker pool takes to give its first results: spawned workers against the fork server's.

    python benchmarks/worker_start.py --rounds 2

Each variant runs in a fresh process that makes ``--pools`` pools one after another (as a test
session or a run with several stages does), each of ``--workers`` workers set up as core/processes.py
sets them up, and sends every worker one job that imports what a seed's job imports
(bullet_transfer.run.runner). It prints the seconds from making each pool to its last result. The
first fork-server pool includes starting the server (its torch import); later ones reuse it. The
variants run in alternation (A B A B), since this machine's speed drifts.
"""

from __future__ import annotations

import argparse
import multiprocessing
import platform
import subprocess
import sys
import time


def _job(_: int) -> int:
    import bullet_transfer.run.runner  # noqa: F401 - the import a seed's job does

    return 1


def _pools(method: str, pools: int, workers: int) -> None:
    from bullet_transfer.core import processes

    if method == "spawn":
        processes.WORKERS = multiprocessing.get_context("spawn")
    seconds = []
    for _ in range(pools):
        start = time.perf_counter()
        with processes.worker_threads(1), processes.process_pool(workers, 1) as pool:
            list(pool.map(_job, range(workers)))
        seconds.append(time.perf_counter() - start)
    print(method, " ".join(f"{s:.2f}" for s in seconds), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--pools", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variant", choices=("spawn", "forkserver"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.variant:
        _pools(args.variant, args.pools, args.workers)
        return
    print(f"machine: {platform.machine()}, {multiprocessing.cpu_count()} CPUs; pools of {args.workers} "
          f"workers, seconds to each pool's results:", flush=True)
    for _ in range(args.rounds):
        for method in ("spawn", "forkserver"):
            subprocess.run([sys.executable, __file__, "--variant", method, "--pools", str(args.pools),
                            "--workers", str(args.workers)], check=True, stderr=subprocess.DEVNULL)


if __name__ == "__main__":
    main()
