"""Transfer map: transfer + zero-shot over a grid of unseen sensor biases.

At every bias mu of the grid a NEW hardware embedding is trained on the transfer task (all
pretrained networks frozen, the transfer budget), then the other tasks run zero-shot. Saves
success per point to ``transfer_map/summary.json`` of the run folder (first seed).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.transfer import transfer
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.provenance import provenance


def run_transfer_map(folder: SeedFolder | str | Path, run: RunFolder | str | Path, progress: bool = True) -> dict[str, Any]:
    """Transfer map of ``folder``'s model, written to ``run``'s transfer_map/summary.json."""
    folder, run = SeedFolder.of(folder), RunFolder.of(run)
    model, cfg, seed = load_seed(folder)
    tm, base = cfg.transfer_map, cfg.profile(cfg.transfer.hardware)
    axis = tm.axis()
    tasks = list(cfg.pretrain.tasks)
    trained = grid_task_index(cfg, cfg.transfer.task)
    others = [i for i in range(len(tasks)) if i != trained]
    shape = (len(axis), len(axis))                      # rows: mu_y, cols: mu_x
    zero_shot, trained_success, steps = np.zeros(shape), np.zeros(shape), np.zeros(shape, dtype=int)
    pool = BatchPool(cfg)
    points = [(iy, ix) for iy in range(len(axis)) for ix in range(len(axis))]
    try:
        for k, (iy, ix) in enumerate(tqdm(points, desc="transfer map", disable=not progress, leave=False)):
            mu = (axis[ix], axis[iy])
            prof = dataclasses.replace(base, name=f"mu=({mu[0]:g},{mu[1]:g})",
                                       sensor=dataclasses.replace(base.sensor, bias=mu))
            res = transfer(model, cfg, prof, cfg.transfer.task, seed=seeds.transfer_map_point(seed, k))
            ev = evaluate_cells(model, cfg, tasks, [prof], cell_latents(model, len(tasks), res.embedding.mean.detach()),
                                tm.episodes, seed=seeds.transfer_map_point(seed, k), pool=pool)
            rate = ev.success_rate[:, 0]
            zero_shot[iy, ix] = rate[others].mean() if others else np.nan
            trained_success[iy, ix], steps[iy, ix] = rate[trained], res.env_steps
    finally:
        pool.close()
    summary = {"xs": axis, "ys": axis, "success": zero_shot.tolist(), "trained_task_success": trained_success.tolist(),
               "transfer_env_steps": steps.tolist(), "episodes": tm.episodes,
               "pretrained_biases": [list(p.sensor.bias) for p in cfg.pretrain_profiles],
               "provenance": provenance(cfg, seed)}
    write_json(run.transfer_map_summary, summary)
    return summary
