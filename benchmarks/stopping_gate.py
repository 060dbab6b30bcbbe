"""Where pretraining would stop for each stopping-rule gate (learner.eval_min_train_success).

    python benchmarks/stopping_gate.py --config paper --seeds 0-4 --gates 0.8 0.85 0.9

Trains each seed as ``pretrain`` does, and from a training success of min(gates) on runs the
stopping rule's screen (learn/stopping.stopping_check, the run's own seeds) at every
``eval_every``-th iteration without stopping, until a screen passes at a training success of
max(gates) or above. Screens use their own episodes and generators, so the training is the
same as with any gate; for each gate the script then reads off the iteration where that gate's
run stops, its screens and their env steps, and a cost estimate: iterations x --iteration-s +
screen env steps x --screen-s-per-step (measure both with benchmarks/iteration.py).
"""

from __future__ import annotations

import argparse

from bullet_transfer.config import load_config
from bullet_transfer.core import seeds
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.learn.stopping import stopping_check
from bullet_transfer.run.runner import parse_seeds


def screens(cfg, seed: int, low: float, high: float) -> list[dict]:
    trainer = Trainer(cfg, seed, seeds.seed_everything(seed, cfg.learner.torch_threads))
    out: list[dict] = []
    try:
        while trainer.env_steps < cfg.learner.max_env_steps:
            row = trainer.iterate()
            if trainer.iteration % cfg.learner.eval_every or row["train_success_mean"] < low:
                continue
            before = trainer.eval_env_steps
            res = stopping_check(trainer, seed=seeds.stopping_screen(seed, trainer.iteration))
            out.append({"iteration": trainer.iteration, "train": row["train_success_mean"],
                        "solved": bool(res["solved"]), "eval_steps": trainer.eval_env_steps - before})
            if res["solved"] and row["train_success_mean"] >= high:
                break
    finally:
        trainer.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--gates", type=float, nargs="+", default=[0.8, 0.85, 0.9])
    ap.add_argument("--iteration-s", type=float, default=0.37)
    ap.add_argument("--screen-s-per-step", type=float, default=1.3 / 64000)
    args = ap.parse_args()
    cfg = load_config(args.config)
    runs = {s: screens(cfg, s, min(args.gates), max(args.gates)) for s in parse_seeds(args.seeds)}
    print("| gate | seed | stops at iteration | screens | screen env steps | estimated s |")
    print("|---:|---:|---:|---:|---:|---:|")
    for gate in args.gates:
        total = 0.0
        for s, found in runs.items():
            used = [x for x in found if x["train"] >= gate]
            stop = next((x for x in used if x["solved"]), None)
            if stop is None:
                print(f"| {gate} | {s} | not within the screens run | | | |")
                continue
            used = [x for x in used if x["iteration"] <= stop["iteration"]]
            steps = sum(x["eval_steps"] for x in used)
            cost = stop["iteration"] * args.iteration_s + steps * args.screen_s_per_step
            total += cost
            print(f"| {gate} | {s} | {stop['iteration']} | {len(used)} | {steps:,} | {cost:.1f} |")
        print(f"| {gate} | all | | | | **{total:.1f}** |")


if __name__ == "__main__":
    main()
