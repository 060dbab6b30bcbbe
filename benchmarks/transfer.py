"""Transfer vs from-scratch, side by side in one run, on the new robot (paper: sensor 4).

    python benchmarks/transfer.py [--seed 0] [--budget 3000000]

1. pretrain on the grid (not counted: it is paid once, for every future robot);
2. transfer: a new hardware embedding on task 0 only, everything else frozen; env steps to
   the success target, then zero-shot success on the other tasks (500 episodes each);
3. from scratch: Stable-Baselines3 PPO (same network size, learning rate, batch and reward),
   task id in the observation, trained on all 4 tasks until each reaches the target.
Prints both env-step counts and their ratio (target: transfer <= 1/20 of from-scratch).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bullet_transfer.config import load_config
from bullet_transfer.pipeline.evaluate import run_evaluation
from bullet_transfer.pipeline.transfer import run_transfer
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.pipeline.baselines.sb3 import from_scratch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=3_000_000, help="from-scratch env-step budget")
    args = ap.parse_args()
    cfg = load_config(args.config)
    hw = cfg.transfer.hardware
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp)
        pretrain_run(cfg, run, args.seed, progress=False)
        t0 = time.perf_counter()
        tr = run_transfer(run)
        t_transfer = time.perf_counter() - t0
        ev = run_evaluation(run)
    zero_shot = ev[f"transfer_{hw}_success"]
    print(f"transfer: {tr['env_steps']:,} env steps ({t_transfer:.1f} s), solved={tr['solved']}, "
          f"success per task after transfer {[round(s, 3) for s in zero_shot]}", flush=True)
    t0 = time.perf_counter()
    fs = from_scratch(cfg, cfg.profile(hw), args.seed, args.budget,
                      progress=lambda h: print(f"  from scratch {h['env_steps']:>9,}: "
                                               f"{[round(s, 2) for s in h['success']]}", flush=True))
    t_scratch = time.perf_counter() - t0
    steps = fs["solved_at"] or fs["budget"]
    bound = "" if fs["solved_at"] else " (NOT solved within the budget: the ratio is a lower bound)"
    print(f"from scratch (SB3 PPO): {steps:,} env steps ({t_scratch:.0f} s){bound}")
    print(f"ratio from-scratch / transfer: {steps / tr['env_steps']:.1f}x (target >= 20x)")


if __name__ == "__main__":
    main()
