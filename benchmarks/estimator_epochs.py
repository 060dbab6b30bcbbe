"""How many passes per round the online-identification estimator needs: fit time and quality.

    python benchmarks/estimator_epochs.py reports/paper/seed_0 --epochs 20 5 3

For each ``estimator.epochs`` value, trains the estimator of the seed folder's pretrained model
(adapt/online.train_estimator, data collection included), then scores it as the run does: the
no-shortcut test's last-step R^2 and online identification's first-episode and carried-over
success per task on every new profile (``identification.online_episodes`` fresh robots).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from bullet_transfer.adapt.online import evaluate_online, shortcut_r2, train_estimator
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.pipeline.artifacts import load_seed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seed_folder")
    ap.add_argument("--epochs", type=int, nargs="+", default=[20, 5])
    args = ap.parse_args()
    model, cfg, seed = load_seed(args.seed_folder)
    print("| estimator.epochs | train s | last NLL | R^2 (no-shortcut) | profile | first episode per task | carried over per task |")
    print("|---:|---:|---:|---:|---|---|---|")
    for epochs in args.epochs:
        c = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, epochs=epochs))
        seed_everything(seed, c.learner.torch_threads)
        t0 = time.perf_counter()
        est, history = train_estimator(model, c, seed)
        seconds = time.perf_counter() - t0
        r2 = shortcut_r2(model, c, est, c.identification.shortcut_episodes, seed)[-1]
        for hw in c.new_hardware:
            res = evaluate_online(model, c, est, c.profile(hw), c.identification.online_episodes, seed)
            print(f"| {epochs} | {seconds:.1f} | {history[-1]['nll']} | {r2} | {hw} | "
                  f"{np.round(res.first.mean(1), 3).tolist()} | {np.round(res.carried.mean(1), 3).tolist()} |", flush=True)


if __name__ == "__main__":
    main()
