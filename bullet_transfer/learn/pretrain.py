"""A pretraining run on disk: metrics.csv and checkpoint.pt in the run folder, resumable."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tqdm import tqdm

from bullet_transfer.config import Config
from bullet_transfer.io import OutputError, prepare_output_dir, read_csv, write_csv
from bullet_transfer.learn.checkpoint import CheckpointError, load_payload, save_checkpoint
from bullet_transfer.learn.ppo import Trainer, train
from bullet_transfer.provenance import provenance
from bullet_transfer.seeding import seed_everything

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"


def pretrain_run(cfg: Config, out: Path, seed: int, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Pretrain until solved or out of budget; returns the last metrics row.

    With ``resume`` an existing checkpoint in ``out`` is continued (same config hash required)
    and metrics rows after its iteration are dropped, so a run killed at any point and resumed
    ends with the metrics of an uninterrupted run.
    """
    prepare_output_dir(out)
    rng = seed_everything(seed, cfg.learner.torch_threads)
    trainer = Trainer(cfg, seed, rng)
    rows: list[dict[str, Any]] = []
    ckpt = out / CHECKPOINT
    if not resume and ckpt.exists():
        raise OutputError(f"{out} already holds a pretraining checkpoint; pass --resume to continue it, "
                          f"or choose another --out (nothing was overwritten)")
    if resume and ckpt.exists():
        payload = load_payload(ckpt)
        if payload.get("provenance", {}).get("config_hash") != cfg.hash() or payload.get("seed") != seed:
            raise CheckpointError(f"{ckpt}: was written for another config or seed; refusing to resume "
                                  f"(use another --out, or the same config and --seed)")
        if payload.get("finished"):
            return payload["last_row"]
        trainer.load_state(payload)
        if (out / METRICS).exists():
            rows = [_parse(r) for r in read_csv(out / METRICS) if int(r["iteration"]) <= trainer.iteration]
    meta = provenance(cfg, seed)
    bar = tqdm(total=cfg.learner.max_env_steps, initial=trainer.env_steps, unit="step", unit_scale=True,
               disable=not progress, desc=f"pretrain {cfg.name} seed {seed}", dynamic_ncols=True)

    def on_iteration(row: dict[str, Any], tr: Trainer) -> None:
        rows.append(row)
        # Metrics first, then the checkpoint: a checkpoint never points past the metrics file.
        write_csv(out / METRICS, rows)
        save_checkpoint(ckpt, tr.model, {**tr.state(), "seed": seed, "provenance": meta,
                                         "config": cfg.to_dict(), "finished": False, "last_row": row})
        bar.update(tr.env_steps - bar.n)
        worst = row.get("eval_success_min")
        bar.set_postfix(it=tr.iteration, success=f"{row['train_success_mean']:.2f}",
                        worst_eval="-" if worst is None else f"{worst:.2f}")

    try:
        last = train(trainer, on_iteration) if trainer.env_steps < cfg.learner.max_env_steps else rows[-1]
        save_checkpoint(ckpt, trainer.model, {**trainer.state(), "seed": seed, "provenance": meta,
                                              "config": cfg.to_dict(), "finished": True, "last_row": last})
    finally:
        bar.close()
        trainer.close()
    return last


def _parse(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in row.items():
        if v == "":
            continue
        try:
            out[k] = json.loads(v.lower()) if v in ("True", "False") else (int(v) if v.lstrip("-").isdigit() else float(v))
        except ValueError:
            out[k] = v
    return out
