"""Transfer map: transfer + zero-shot over a grid of unseen sensor biases.

At every bias mu of the grid a NEW hardware embedding (and, with ``transfer.adapter:
calibration``, a reading offset) is trained on the transfer task with every pretrained network
frozen, within the transfer budget; then the other tasks run zero-shot. Writes the map of the
config's adapter to ``transfer_map/summary.json`` of the run folder (first seed) and, when that
adapter is not the paper's and ``transfer_map.compare_paper_mode`` is set, the paper mode's
map to ``transfer_map/paper.json``, and with ``transfer_map.compare_finetune`` the
fine-tune-everything baseline's map to ``transfer_map/finetune.json``, for the report's
side-by-side heatmaps.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from bullet_transfer.config import Config
from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.calibration import transfer_calibrated
from bullet_transfer.learn.checkpoint import load_estimator
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.finetune import finetune_trainer, new_row_latents, tune_until_solved
from bullet_transfer.learn.transfer import transfer
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.provenance import provenance


def _transfer_point(model: SkillModel, cfg: Config, adapter: str, prof, point_seed: int, estimator):
    """One point of the map: the model to evaluate, its (tasks, 1, z) latents, the reading
    offset and correction (calibration) and the env steps spent on the new robot."""
    n_tasks = len(cfg.pretrain.tasks)
    if adapter == "finetune":  # the fine-tune-everything baseline: every network trained
        with torch.random.fork_rng():
            torch.manual_seed(point_seed)
            tuner = finetune_trainer(cfg, point_seed, np.random.default_rng(point_seed), model, prof)
            try:
                tuned = tune_until_solved(tuner, cfg)
            finally:
                tuner.close()
        return tuned, new_row_latents(tuned, n_tasks), None, None, tuner.env_steps
    if adapter == "calibration":
        res = transfer_calibrated(model, cfg, prof, cfg.transfer.task, point_seed, estimator)
        latents = cell_latents(model, n_tasks, res.embedding.mean.detach())
        return model, latents, res.reading_offset, res.reading_correction, res.env_steps
    res = transfer(model, cfg, prof, cfg.transfer.task, seed=point_seed)
    return model, cell_latents(model, n_tasks, res.embedding.mean.detach()), None, None, res.env_steps


def transfer_map(model: SkillModel, cfg: Config, seed: int, adapter: str, estimator=None,
                 progress: bool = True) -> dict[str, Any]:
    """The map for one adapter: success on the trained task and mean zero-shot success per point."""
    tm, base = cfg.transfer_map, cfg.profile(cfg.transfer.hardware)
    axis, tasks = tm.axis(), list(cfg.pretrain.tasks)
    trained = grid_task_index(cfg, cfg.transfer.task)
    others = [i for i in range(len(tasks)) if i != trained]
    shape = (len(axis), len(axis))                      # rows: mu_y, cols: mu_x
    zero_shot, trained_success, steps = np.zeros(shape), np.zeros(shape), np.zeros(shape, dtype=int)
    pool = BatchPool(cfg)
    points = [(iy, ix) for iy in range(len(axis)) for ix in range(len(axis))]
    try:
        for k, (iy, ix) in enumerate(tqdm(points, desc=f"transfer map ({adapter})", disable=not progress,
                                          leave=False)):
            mu = (axis[ix], axis[iy])
            prof = dataclasses.replace(base, name=f"mu=({mu[0]:g},{mu[1]:g})",
                                       sensor=dataclasses.replace(base.sensor, bias=mu))
            point_seed = seeds.transfer_map_point(seed, k)
            ev_model, latents, offset, correction, env_steps = _transfer_point(model, cfg, adapter, prof,
                                                                                point_seed, estimator)
            ev = evaluate_cells(ev_model, cfg, tasks, [prof], latents, tm.episodes, seed=point_seed, pool=pool,
                                reading_offset=offset, reading_correction=correction)
            rate = ev.success_rate[:, 0]
            zero_shot[iy, ix] = rate[others].mean() if others else np.nan
            trained_success[iy, ix], steps[iy, ix] = rate[trained], env_steps
    finally:
        pool.close()
    return {"adapter": adapter, "xs": axis, "ys": axis, "success": zero_shot.tolist(),
            "trained_task_success": trained_success.tolist(), "transfer_env_steps": steps.tolist(),
            "episodes": tm.episodes, "pretrained_biases": [list(p.sensor.bias) for p in cfg.pretrain_profiles],
            "provenance": provenance(cfg, seed)}


def run_transfer_map(folder: SeedFolder | str | Path, run: RunFolder | str | Path, progress: bool = True) -> dict[str, Any]:
    """Transfer map(s) of ``folder``'s model, written under ``run``'s transfer_map/."""
    folder, run = SeedFolder.of(folder), RunFolder.of(run)
    model, cfg, seed = load_seed(folder)
    adapter = cfg.transfer.adapter
    estimator = load_estimator(folder.estimator)[0] if adapter == "calibration" else None
    summary = transfer_map(model, cfg, seed, adapter, estimator, progress)
    write_json(run.transfer_map_summary, summary)
    if adapter != "none" and cfg.transfer_map.compare_paper_mode:
        write_json(run.transfer_map_paper, transfer_map(model, cfg, seed, "none", progress=progress))
    if cfg.transfer_map.compare_finetune:
        write_json(run.transfer_map_finetune, transfer_map(model, cfg, seed, "finetune", progress=progress))
    return summary
