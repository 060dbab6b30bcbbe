"""Stage: pretraining on the grid, into a seed folder (metrics.csv, checkpoint.pt), resumable."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from bullet_transfer.config import Config
from bullet_transfer.core.io import OutputError, prepare_output_dir, read_csv, write_csv
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.checkpoint import CheckpointError, load_payload, save_checkpoint
from bullet_transfer.learn.ppo import Callback, Trainer, train
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.tensorboard import TensorBoardWriter, require_tensorboard


class _MetricsAndCheckpoint:
    """Callback: after every iteration append the metrics row, then save the checkpoint (in
    that order: a checkpoint never points past the metrics file), and move the progress bar."""

    def __init__(self, folder: SeedFolder, cfg: Config, seed: int, rows: list[dict[str, Any]], bar: tqdm):
        self.folder, self.cfg, self.seed, self.rows, self.bar = folder, cfg, seed, rows, bar
        self.meta = provenance(cfg, seed, stage="pretrain")

    def save(self, trainer: Trainer, row: dict[str, Any], finished: bool) -> None:
        save_checkpoint(self.folder.checkpoint, trainer.model,
                        {**trainer.state(), "seed": self.seed, "provenance": self.meta,
                         "config": self.cfg.to_dict(), "finished": finished, "last_row": row})

    def __call__(self, row: dict[str, Any], trainer: Trainer) -> bool:
        self.rows.append(row)
        write_csv(self.folder.metrics, self.rows)
        self.save(trainer, row, finished=False)
        self.bar.update(trainer.env_steps - self.bar.n)
        worst = row.get("eval_success_min")
        self.bar.set_postfix(it=trainer.iteration, success=f"{row['train_success_mean']:.2f}",
                             worst_eval="-" if worst is None else f"{worst:.2f}")
        return False


def pretrain_run(cfg: Config, out: str | Path, seed: int, resume: bool = False, progress: bool = True,
                 tensorboard: bool = False, callbacks: Sequence[Callback] = ()) -> dict[str, Any]:
    """Pretrain until solved or out of budget; returns the last metrics row.

    With ``resume`` an existing checkpoint in ``out`` is continued (same config hash required)
    and metrics rows after its iteration are dropped, so a run killed at any point and resumed
    ends with the metrics of an uninterrupted run. With ``tensorboard`` the rows also go to
    TensorBoard event files in ``tensorboard/`` (pipeline/tensorboard.py). ``callbacks`` see
    every row after it is written (e.g. a worker's progress line); they change no number.
    """
    if tensorboard:
        require_tensorboard()
    folder = SeedFolder(out)
    prepare_output_dir(folder.path)
    rng = seed_everything(seed, cfg.learner.torch_threads)
    trainer = Trainer(cfg, seed, rng)
    rows: list[dict[str, Any]] = []
    ckpt = folder.checkpoint
    if not resume and ckpt.exists():
        raise OutputError(f"{folder.path} already holds a pretraining checkpoint; pass --resume to continue it, "
                          f"or choose another --out (nothing was overwritten)")
    if resume and ckpt.exists():
        payload = load_payload(ckpt)
        if payload.get("provenance", {}).get("config_hash") != cfg.hash() or payload.get("seed") != seed:
            raise CheckpointError(f"{ckpt}: was written for another config or seed; refusing to resume "
                                  f"(use another --out, or the same config and --seed)")
        if payload.get("finished"):
            return payload["last_row"]
        trainer.load_state(payload)
        if folder.metrics.exists():
            rows = [_parse(r) for r in read_csv(folder.metrics) if int(r["iteration"]) <= trainer.iteration]
    bar = tqdm(total=cfg.learner.max_env_steps, initial=trainer.env_steps, unit="step", unit_scale=True,
               disable=not progress, desc=f"pretrain {cfg.name} seed {seed}", dynamic_ncols=True)
    writer = _MetricsAndCheckpoint(folder, cfg, seed, rows, bar)
    # TensorBoard first: a kill between the two leaves events past the checkpoint, which the
    # resumed writer purges; never a checkpoint past the events.
    board = TensorBoardWriter(folder.tensorboard, resumed_at=trainer.env_steps) if tensorboard else None
    try:
        last = (train(trainer, [*([board] if board else []), writer, *callbacks])
                if trainer.env_steps < cfg.learner.max_env_steps else rows[-1])
        writer.save(trainer, last, finished=True)
    finally:
        bar.close()
        trainer.close()
        if board is not None:
            board.close()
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
