"""Husky and the actuator variants of configs/husky.yaml, transferred from a mixed-grid pretraining.

    python benchmarks/husky_transfer.py SEED_FOLDER [--robots husky,diff_weak,diff_slow] [--episodes 500]

SEED_FOLDER holds a checkpoint.pt of a pretraining whose grid is configs/husky.yaml's (the
mixed_extended grid; e.g. ``bullet-transfer pretrain configs/mixed_extended.yaml --out DIR``).
For each robot: the paper's transfer (a new p_rho on the checkpoint config's transfer task,
everything else frozen, its ``transfer.min_iterations``), then every task evaluated with the
transferred latent, ``--episodes`` per task. Prints success per task and the transfer's env steps.
The checkpoint's own config is used as written (a pretraining by an older version of the package
also loads), the robots are taken from configs/husky.yaml.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bullet_transfer.config import config_from_dict, load_config
from bullet_transfer.core import seeds
from bullet_transfer.learn.checkpoint import load_model
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.adapt.paper import transfer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seed_folder")
    ap.add_argument("--robots", default="husky,diff_weak,diff_slow")
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args()
    model, payload = load_model(Path(args.seed_folder) / "checkpoint.pt")
    cfg, seed = config_from_dict(payload["config"]), int(payload["seed"])
    robots = load_config(Path(__file__).resolve().parents[1] / "configs" / "husky.yaml")
    tasks = list(cfg.pretrain.tasks)
    print(f"| robot | {' | '.join(f'task {t}' for t in tasks)} | transfer env steps |")
    print(f"|---|{'---|' * len(tasks)}---:|")
    out = {}
    for name in args.robots.split(","):
        profile = robots.profile(name)
        res = transfer(model, cfg, profile, cfg.transfer.task, seed=seed)
        ev = evaluate_cells(model, cfg, tasks, [profile], cell_latents(model, len(tasks), res.embedding.mean.detach()),
                            args.episodes, seed=seeds.new_hardware_eval(seed))
        rates = [round(float(x), 3) for x in ev.success_rate[:, 0]]
        out[name] = {"success": rates, "env_steps": res.env_steps}
        print(f"| {name} | {' | '.join(f'{r:.3f}' for r in rates)} | {res.env_steps:,} |", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
